"""Writing a Measurement Set v2 (module docstring of :mod:`radioshear.io.ms`)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
from casacore import tables as ct

from ...config import TelescopeConfig
from ...errors import DataError, MeasurementSetError, OutputError
from ...observation.record import Observation
from ...telescope import load_layout
from ..atomic import atomic_dir
from .epoch import CORRELATIONS, STOKES, TELESCOPE_NAME, track_middle_mjd_s

__all__ = ["write_ms"]


def _sigma_per_channel(sigma: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """σ of a (nrow,) or (nrow, nchan) array as a (nrow, nchan) float64 array."""
    sigma = np.asarray(sigma, dtype=np.float64)
    return np.broadcast_to(sigma[:, None] if sigma.ndim == 1 else sigma, shape)


def _put_subtables(tmp: str, obs: Observation, telescope: TelescopeConfig, times: np.ndarray,
                   nchan: int, ncorr: int) -> None:
    """Fill every subtable of the new MS at ``tmp`` (module docstring: what is written)."""
    layout = load_layout(telescope.layout)
    interval = float(telescope.integration_s)
    t0, t1 = float(times.min()) - 0.5 * interval, float(times.max()) + 0.5 * interval
    _put_antennas(tmp, layout, t0, t1)
    _put_spectral(tmp, obs.visibilities.freq_hz, telescope, nchan, ncorr)
    _put_field_and_observation(tmp, obs, t0, t1)
    _put_history(tmp, obs, 0.5 * (t0 + t1))


def _put_antennas(tmp: str, layout, t0: float, t1: float) -> None:
    """ANTENNA (ITRF positions, names, dishes) and FEED (two linear receptors per dish)."""
    n_ant = layout.n_dishes
    t_mid = 0.5 * (t0 + t1)

    with ct.table(f"{tmp}/ANTENNA", readonly=False, ack=False) as t:
        t.addrows(n_ant)
        t.putcol("NAME", list(layout.names))
        t.putcol("STATION", list(layout.names))
        t.putcol("TYPE", ["GROUND-BASED"] * n_ant)
        t.putcol("MOUNT", ["ALT-AZ"] * n_ant)
        t.putcol("POSITION", layout.itrf_m())
        t.putcol("OFFSET", np.zeros((n_ant, 3)))
        t.putcol("DISH_DIAMETER", np.asarray(layout.diameter_m, dtype=np.float64))
        t.putcol("FLAG_ROW", np.zeros(n_ant, bool))

    with ct.table(f"{tmp}/FEED", readonly=False, ack=False) as t:
        t.addrows(n_ant)
        t.putcol("ANTENNA_ID", np.arange(n_ant, dtype=np.int32))
        t.putcol("FEED_ID", np.zeros(n_ant, np.int32))
        t.putcol("SPECTRAL_WINDOW_ID", np.full(n_ant, -1, np.int32))
        t.putcol("TIME", np.full(n_ant, t_mid))
        t.putcol("INTERVAL", np.full(n_ant, t1 - t0))
        t.putcol("NUM_RECEPTORS", np.full(n_ant, 2, np.int32))
        t.putcol("BEAM_ID", np.full(n_ant, -1, np.int32))
        t.putcol("BEAM_OFFSET", np.zeros((n_ant, 2, 2)))
        t.putcol("POLARIZATION_TYPE", np.array([["X", "Y"]] * n_ant))
        t.putcol("POL_RESPONSE", np.tile(np.eye(2, dtype=np.complex64), (n_ant, 1, 1)))
        t.putcol("POSITION", np.zeros((n_ant, 3)))
        t.putcol("RECEPTOR_ANGLE", np.tile([0.0, 0.5 * np.pi], (n_ant, 1)))


def _put_spectral(tmp: str, freq_hz, telescope: TelescopeConfig, nchan: int,
                  ncorr: int) -> None:
    """SPECTRAL_WINDOW (the channels), POLARIZATION (Stokes I) and DATA_DESCRIPTION."""
    freq = np.asarray(freq_hz, dtype=np.float64)
    width = np.full(nchan, float(telescope.channel_width_hz))
    with ct.table(f"{tmp}/SPECTRAL_WINDOW", readonly=False, ack=False) as t:
        t.addrows(1)
        t.putcol("NAME", ["radioshear"])
        t.putcol("NUM_CHAN", np.array([nchan], np.int32))
        t.putcol("CHAN_FREQ", freq[None, :])
        t.putcol("CHAN_WIDTH", width[None, :])
        t.putcol("EFFECTIVE_BW", width[None, :])
        t.putcol("RESOLUTION", width[None, :])
        t.putcol("REF_FREQUENCY", np.array([float(np.mean(freq))]))
        t.putcol("TOTAL_BANDWIDTH", np.array([float(width.sum())]))
        t.putcol("MEAS_FREQ_REF", np.array([5], np.int32))  # TOPO
        t.putcol("NET_SIDEBAND", np.array([1], np.int32))
        t.putcol("IF_CONV_CHAIN", np.array([0], np.int32))
        t.putcol("FREQ_GROUP", np.array([0], np.int32))
        t.putcol("FREQ_GROUP_NAME", [""])
        t.putcol("FLAG_ROW", np.array([False]))

    codes = np.array([[STOKES[c] for c in CORRELATIONS]], np.int32)
    with ct.table(f"{tmp}/POLARIZATION", readonly=False, ack=False) as t:
        t.addrows(1)
        t.putcol("NUM_CORR", np.array([ncorr], np.int32))
        t.putcol("CORR_TYPE", codes)
        t.putcol("CORR_PRODUCT", np.zeros((1, ncorr, 2), np.int32))
        t.putcol("FLAG_ROW", np.array([False]))

    with ct.table(f"{tmp}/DATA_DESCRIPTION", readonly=False, ack=False) as t:
        t.addrows(1)
        t.putcol("SPECTRAL_WINDOW_ID", np.array([0], np.int32))
        t.putcol("POLARIZATION_ID", np.array([0], np.int32))
        t.putcol("FLAG_ROW", np.array([False]))


def _put_field_and_observation(tmp: str, obs: Observation, t0: float, t1: float) -> None:
    """FIELD (the phase centre, J2000) and OBSERVATION (telescope, time range)."""
    t_mid = 0.5 * (t0 + t1)
    direction = np.array([[[float(obs.ra_rad) % (2.0 * np.pi), float(obs.dec_rad)]]])
    with ct.table(f"{tmp}/FIELD", readonly=False, ack=False) as t:
        t.addrows(1)
        t.putcol("NAME", [f"radioshear-{obs.source_id}"])
        t.putcol("CODE", [""])
        t.putcol("TIME", np.array([t_mid]))
        t.putcol("NUM_POLY", np.array([0], np.int32))
        for col in ("DELAY_DIR", "PHASE_DIR", "REFERENCE_DIR"):
            t.putcol(col, direction)
        t.putcol("SOURCE_ID", np.array([-1], np.int32))
        t.putcol("FLAG_ROW", np.array([False]))

    with ct.table(f"{tmp}/OBSERVATION", readonly=False, ack=False) as t:
        t.addrows(1)
        t.putcol("TELESCOPE_NAME", [TELESCOPE_NAME])
        t.putcol("TIME_RANGE", np.array([[t0, t1]]))
        t.putcol("OBSERVER", ["radioshear"])
        t.putcol("PROJECT", ["radioshear simulation"])
        t.putcol("SCHEDULE_TYPE", [""])
        t.putcol("RELEASE_DATE", np.array([t0]))
        t.putcol("FLAG_ROW", np.array([False]))
        t.putcell("LOG", 0, np.array(["radioshear simulation"]))
        t.putcell("SCHEDULE", 0, np.array([""]))


def _put_history(tmp: str, obs: Observation, t_mid: float) -> None:
    """PROCESSOR and HISTORY: one row each."""
    with ct.table(f"{tmp}/PROCESSOR", readonly=False, ack=False) as t:
        t.addrows(1)
        t.putcol("TYPE", ["CORRELATOR"])
        t.putcol("SUB_TYPE", ["radioshear"])
        t.putcol("TYPE_ID", np.array([-1], np.int32))
        t.putcol("MODE_ID", np.array([-1], np.int32))
        t.putcol("FLAG_ROW", np.array([False]))

    with ct.table(f"{tmp}/HISTORY", readonly=False, ack=False) as t:
        t.addrows(1)
        t.putcol("TIME", np.array([t_mid]))
        t.putcol("OBSERVATION_ID", np.array([0], np.int32))
        t.putcol("MESSAGE", [f"radioshear simulation of source {obs.source_id}, Stokes I"])
        t.putcol("PRIORITY", ["NORMAL"])
        t.putcol("ORIGIN", ["radioshear.io.ms.write_ms"])
        t.putcol("OBJECT_ID", np.array([0], np.int32))
        t.putcol("APPLICATION", ["radioshear"])
        t.putcell("CLI_COMMAND", 0, np.array([""]))
        t.putcell("APP_PARAMS", 0, np.array([""]))


def _main_tabdesc(nchan: int, ncorr: int) -> dict:
    """MAIN columns that differ from ``default_ms``: fixed shapes, DATA and the spectra."""
    def col(name, value, shape, valuetype, comment):  # options 5 = Direct | FixedShape
        return ct.makearrcoldesc(name, value, shape=shape, valuetype=valuetype, options=5,
                                 comment=comment)

    per_vis, per_corr = [nchan, ncorr], [ncorr]
    return ct.maketabdesc([
        col("DATA", 0j, per_vis, "complex", "The data column"),
        col("FLAG", False, per_vis, "boolean",
            "The data flags, array of bools with same shape as data"),
        col("WEIGHT", 0.0, per_corr, "float", "Weight for each polarization spectrum"),
        col("SIGMA", 0.0, per_corr, "float",
            "Estimated rms noise for channel with unity bandpass response"),
        col("WEIGHT_SPECTRUM", 0.0, per_vis, "float", "Weight for each data point"),
        col("SIGMA_SPECTRUM", 0.0, per_vis, "float", "Estimated rms noise for each data point"),
    ])


def _put_main(ms, obs: Observation, telescope: TelescopeConfig, times: np.ndarray,
              sigma_full: np.ndarray) -> None:
    vis = obs.visibilities
    nrow, nchan = vis.vis.shape
    ncorr = len(CORRELATIONS)
    ms.addrows(nrow)
    interval = np.full(nrow, float(telescope.integration_s))
    zeros = np.zeros(nrow, np.int32)
    ms.putcol("UVW", np.ascontiguousarray(vis.uvw_m, dtype=np.float64))
    ms.putcol("ANTENNA1", np.asarray(vis.ant1, np.int32))
    ms.putcol("ANTENNA2", np.asarray(vis.ant2, np.int32))
    ms.putcol("TIME", times)
    ms.putcol("TIME_CENTROID", times)
    ms.putcol("INTERVAL", interval)
    ms.putcol("EXPOSURE", interval)
    for name in ("ARRAY_ID", "DATA_DESC_ID", "FEED1", "FEED2", "FIELD_ID", "OBSERVATION_ID",
                 "PROCESSOR_ID"):
        ms.putcol(name, zeros)
    ms.putcol("STATE_ID", np.full(nrow, -1, np.int32))
    ms.putcol("SCAN_NUMBER", np.ones(nrow, np.int32))
    ms.putcol("FLAG_ROW", np.zeros(nrow, bool))

    def per_corr(a, dtype):  # repeat along a new last (correlation) axis
        return np.repeat(np.asarray(a)[..., None], ncorr, axis=-1).astype(dtype)

    # radioshear's V is the complex conjugate of the MS's DATA (module docstring)
    ms.putcol("DATA", per_corr(np.conj(vis.vis), np.complex64))
    ms.putcol("FLAG", np.zeros((nrow, nchan, ncorr), bool))
    ms.putcol("SIGMA_SPECTRUM", per_corr(sigma_full, np.float32))
    ms.putcol("WEIGHT_SPECTRUM", per_corr(1.0 / sigma_full**2, np.float32))
    row_weight = np.mean(1.0 / sigma_full**2, axis=1)
    ms.putcol("WEIGHT", per_corr(row_weight, np.float32))
    ms.putcol("SIGMA", per_corr(1.0 / np.sqrt(row_weight), np.float32))


def _check_obs(obs: Observation, telescope: TelescopeConfig, path: Path) -> None:
    vis = obs.visibilities
    if vis is None:
        raise DataError(f"cannot write {path}: the observation of source {obs.source_id} "
                        "has no visibilities (simulate it with keep_visibilities=True)")
    nrow, nchan = vis.vis.shape
    if vis.uvw_m.shape != (nrow, 3) or vis.time_s.shape != (nrow,):
        raise DataError(f"cannot write {path}: uvw_m {vis.uvw_m.shape} / time_s "
                        f"{vis.time_s.shape} do not match vis {vis.vis.shape}")
    if nchan != telescope.n_channels or len(vis.freq_hz) != nchan:
        raise DataError(f"cannot write {path}: the visibilities have {nchan} channel(s), the "
                        f"telescope configuration {telescope.n_channels}")
    if nrow == 0:
        raise DataError(f"cannot write {path}: no visibilities")
    n_ant = load_layout(telescope.layout).n_dishes
    ants = np.concatenate([np.asarray(vis.ant1), np.asarray(vis.ant2)])
    if ants.min() < 0 or ants.max() >= n_ant:
        raise DataError(f"cannot write {path}: antenna indices outside the {n_ant} dishes of "
                        f"layout {telescope.layout!r}")


def write_ms(path, obs: Observation, *, telescope: TelescopeConfig,
             overwrite: bool = False) -> Path:
    """Write an observation's visibilities as a Measurement Set v2 (Stokes I).

    The MS is built in ``PATH.partial`` beside it and moved into place at the end
    (:func:`radioshear.io.atomic.atomic_dir`), so a failed or interrupted write never
    leaves something at ``path`` that looks complete, and the temporary is removed on every
    exit path; one left by a killed run (also the hidden ``.NAME.tmp-*`` of older
    versions) is removed by the next call.  Before casacore starts, the parent directory
    must be writable and hold the MS's estimated size (casacore aborts the process when
    the disk fills).

    Parameters
    ----------
    path : str or Path
        The MS directory to create (conventionally ``*.ms``).
    obs : Observation
        With :attr:`~Observation.visibilities`: ``uvw_m`` (nrow, 3) m, ``vis``
        (nrow, nchan) Jy, ``sigma`` (nrow,) or (nrow, nchan) Jy, ``time_s`` (nrow,) s from
        the middle of the track, ``ant1/ant2`` indices into the layout.
    telescope : TelescopeConfig
        The configuration the observation was simulated with: layout (antenna table),
        integration time, channel width and the hour angle of the track.
    overwrite : bool
        Replace an existing ``path``.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    MeasurementSetError
        ``path`` exists and ``overwrite`` is False, ``path`` is a directory that is not a
        casacore table (never replaced), or casacore could not write the MS.
    OutputError
        The parent directory is read-only, denied or short of space, or the disk fills
        (one line naming ``path``).
    DataError
        ``obs`` has no visibilities, they do not match ``telescope``, or σ is not finite
        and positive.
    """
    path = Path(path)
    if (path.exists() or path.is_symlink()) and not overwrite:
        raise MeasurementSetError(f"{path}: already exists (pass overwrite=True to replace "
                                  "it)")
    if path.is_dir() and not path.is_symlink() and not (path / "table.dat").is_file():
        raise MeasurementSetError(f"{path}: exists and is not a Measurement Set (no table.dat); "
                                  "refusing to replace it")
    _check_obs(obs, telescope, path)
    if not path.parent.is_dir():
        raise MeasurementSetError(f"{path}: parent directory {path.parent} does not exist")
    vis = obs.visibilities
    nrow, nchan = vis.vis.shape
    ncorr = len(CORRELATIONS)
    sigma_full = _sigma_per_channel(vis.sigma, (nrow, nchan))
    if not np.all(np.isfinite(sigma_full) & (sigma_full > 0)):
        raise DataError(f"cannot write {path}: sigma must be finite and positive")
    t_mid = track_middle_mjd_s(obs.ra_rad, obs.dec_rad, telescope)
    times = t_mid + np.asarray(vis.time_s, np.float64)

    _remove_stale_temporaries(path)
    _check_room(path, nrow, nchan, ncorr)
    with atomic_dir(path, overwrite=overwrite) as tmp:
        try:
            with ct.default_ms(str(tmp), _main_tabdesc(nchan, ncorr)) as ms:
                _put_main(ms, obs, telescope, times, sigma_full)
            _put_subtables(str(tmp), obs, telescope, times, nchan, ncorr)
        except RuntimeError as exc:  # casacore reports its errors as RuntimeError
            text = str(exc)
            if any(s in text for s in ("No space", "Permission denied", "Read-only",
                                       "Disk quota")):
                raise OutputError(f"{path}: cannot write ({text.splitlines()[0]})") from None
            raise MeasurementSetError(f"{path}: casacore could not write the Measurement Set "
                                      f"({exc})") from None
    return path


#: Bytes per visibility and correlation (DATA complex64, FLAG, SIGMA_ and WEIGHT_SPECTRUM
#: float32), per row (UVW, times, ids, WEIGHT/SIGMA, casacore's bookkeeping) and for the
#: subtables and table files of a Measurement Set: :func:`_check_room`'s estimate.
_BYTES_PER_VIS, _BYTES_PER_ROW, _BYTES_FIXED = 17, 160, 4 << 20


def _check_room(path: Path, nrow: int, nchan: int, ncorr: int) -> None:
    """Refuse, before casacore starts, a write that cannot succeed: casacore aborts the
    process (no Python exception) when the disk fills under it."""
    parent = path.parent
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{path}: cannot write (directory {parent} is read-only or "
                          "permission denied)")
    need = nrow * (nchan * ncorr * _BYTES_PER_VIS + _BYTES_PER_ROW) + _BYTES_FIXED
    try:
        free = shutil.disk_usage(parent).free
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    if free < need:
        raise OutputError(f"{path}: not enough free space (the Measurement Set needs about "
                          f"{need / 1e6:.1f} MB, {free / 1e6:.1f} MB free in {parent})")


def _remove_stale_temporaries(path: Path) -> None:
    """Remove the hidden temporaries ``.NAME.tmp-XXXXXXXX`` / ``.NAME.old-XXXXXXXX`` that a
    killed run of an older ``write_ms`` left beside ``path`` (:func:`atomic_dir` cleans up
    its own ``NAME.partial``)."""
    for pattern in (f".{path.name}.tmp-*", f".{path.name}.old-*"):
        for p in path.parent.glob(pattern):
            if len(p.name) == len(path.name) + 14 and p.is_dir() and not p.is_symlink():
                try:
                    shutil.rmtree(p)
                except OSError as exc:
                    raise OutputError(f"{p}: cannot remove a stale temporary Measurement Set "
                                      f"({exc.strerror or exc})") from None
