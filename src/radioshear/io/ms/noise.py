r"""Where :func:`~radioshear.io.ms.read_ms` takes each visibility's σ from.

``"column"`` (default)
    ``SIGMA_SPECTRUM``/``SIGMA`` (``WEIGHT_SPECTRUM``/``WEIGHT`` for other data columns),
    each falling back on the other: what the MS says.
``"radiometer"``
    The radiometer equation with radioshear's simulator convention (the reference's): the
    Stokes-I σ on each of Re and Im is ``SEFD / (η sqrt(2 τ Δν))`` with the reference
    SEFD (``A_eff/T_sys`` = 10.1 m²/K for every dish,
    :func:`~radioshear.telescope.radiometer.sefd_jy`), η = 0.98, τ the row's ``EXPOSURE``
    (``INTERVAL`` without it) and Δν the channel's ``CHAN_WIDTH``.  For a Measurement Set
    of SKA-Mid (or MeerKAT) data at 1.4 GHz whose noise column is missing or zero
    (RadioLensfit2's simulator writes SIGMA = 0).
``"scatter"``
    From the data: per channel and correlation, ``1.4826 × MAD`` of the real and
    imaginary parts of the unflagged visibilities, one σ for all rows.  Right when every
    visibility is noise-dominated (a field of µJy galaxies against ~0.5 mJy per
    visibility: the sky adds ``Σ|V|²/(2Nσ²)`` to σ², < 1e-3 for the fields of issue 14); a
    bright source biases it high.
"""

from __future__ import annotations

import numpy as np

from ...errors import MeasurementSetError

__all__ = ["SIGMA_SOURCES", "radiometer_sigma", "scatter_sigma"]

SIGMA_SOURCES = ("column", "radiometer", "scatter")
#: MAD of a unit normal: σ = MAD_TO_SIGMA × MAD.
MAD_TO_SIGMA = 1.482602218505602


def radiometer_sigma(diameter_m, ant1, ant2, exposure_s, chan_width_hz, ncorr: int,
                     path) -> np.ndarray:
    """σ per visibility and correlation, shape (nrow, nchan, ncorr), from the radiometer
    equation (module docstring), such that the Stokes-I combination of the reader gives
    the simulator's Stokes-I σ.

    Parameters
    ----------
    diameter_m : ndarray, shape (nant,)
        ANTENNA ``DISH_DIAMETER``, metres (only the count matters for the reference SEFD).
    ant1, ant2 : ndarray, shape (nrow,)
    exposure_s : ndarray, shape (nrow,)
    chan_width_hz : ndarray, shape (nchan,)
    ncorr : int
        Correlations per visibility (1: Stokes I itself; 2 or 4: I = (a + b)/2).
    path : Path
        For the error messages.
    """
    from ...telescope.radiometer import baseline_sigma_jy, sefd_jy

    exposure = np.asarray(exposure_s, float)
    width = np.abs(np.asarray(chan_width_hz, float))
    if not (np.all(np.isfinite(width)) and np.all(width > 0)):
        raise MeasurementSetError(f"{path}: SPECTRAL_WINDOW column CHAN_WIDTH is not positive "
                                  "and finite (sigma='radiometer' needs each channel's width)")
    if not (np.all(np.isfinite(exposure)) and np.all(exposure > 0)):
        raise MeasurementSetError(f"{path}: MAIN column EXPOSURE/INTERVAL is not positive and "
                                  "finite on every row (sigma='radiometer' needs each "
                                  "integration time)")
    sefd = sefd_jy(np.asarray(diameter_m, float), model="reference")
    # sqrt(SEFD_i SEFD_j) / (η sqrt(2)) per baseline, then / sqrt(τ Δν) per visibility
    unit = baseline_sigma_jy(sefd, ant1, ant2, integration_s=1.0, bandwidth_hz=1.0)
    stokes_i = unit[:, None] / np.sqrt(exposure[:, None] * width[None, :])
    per_corr = stokes_i if ncorr == 1 else np.sqrt(2.0) * stokes_i  # I = (a + b) / 2
    return np.repeat(per_corr[:, :, None], ncorr, axis=2)


def scatter_sigma(data: np.ndarray, flag: np.ndarray, path) -> np.ndarray:
    """σ per channel and correlation from the unflagged data's robust scatter, broadcast
    to ``data.shape`` (nrow, nchan, ncorr)."""
    nrow, nchan, ncorr = data.shape
    out = np.empty((nchan, ncorr))
    for c in range(nchan):
        for k in range(ncorr):
            good = ~flag[:, c, k] & np.isfinite(data[:, c, k])
            if np.count_nonzero(good) < 10:
                raise MeasurementSetError(
                    f"{path}: sigma='scatter' needs at least 10 unflagged visibilities per "
                    f"channel and correlation (channel {c}, correlation {k} has "
                    f"{int(np.count_nonzero(good))})")
            x = np.concatenate([data[good, c, k].real, data[good, c, k].imag])
            out[c, k] = MAD_TO_SIGMA * float(np.median(np.abs(x - np.median(x))))
    if not np.all(out > 0):
        raise MeasurementSetError(f"{path}: sigma='scatter' found data with no scatter "
                                  "(constant visibilities)")
    return np.broadcast_to(out[None], data.shape).copy()
