"""The per-source observation record every shape method receives."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import DataError
from .noise import per_visibility

__all__ = ["Visibilities", "Observation"]


@dataclasses.dataclass(frozen=True, eq=False, kw_only=True)
class Visibilities:
    """Calibrated Stokes-I visibilities of one pointing.

    Attributes
    ----------
    uvw_m : ndarray, shape (nrow, 3), float64, metres
    freq_hz : ndarray, shape (nchan,), float64
    vis : ndarray, shape (nrow, nchan), complex128, Jy
    sigma : ndarray, shape (nrow,) or (nrow, nchan), float64, Jy
        Noise standard deviation on each of Re and Im.
    weight : ndarray or None, shape (nrow, nchan), float64
        Imaging weights used for the dirty image and PSF; None before imaging (a
        Measurement Set as read, :func:`radioshear.io.ms.read_ms`).
    ant1, ant2 : ndarray, shape (nrow,), int32
    time_s : ndarray, shape (nrow,), float64
        Seconds from the middle of the track.
    model : ndarray or None, shape (nrow, nchan), complex128
        Noiseless model visibilities, when the simulator made them.
    flag : ndarray or None, shape (nrow, nchan), bool
        True where a visibility is unusable (flagged in a Measurement Set: its ``vis`` is 0
        and its ``sigma`` inf); None when nothing is flagged (simulations).
    """

    uvw_m: np.ndarray
    freq_hz: np.ndarray
    vis: np.ndarray
    sigma: np.ndarray
    weight: np.ndarray | None = None
    ant1: np.ndarray
    ant2: np.ndarray
    time_s: np.ndarray
    model: np.ndarray | None = None
    flag: np.ndarray | None = None

    @property
    def nrow(self) -> int:
        return self.uvw_m.shape[0]

    @property
    def n_visibilities(self) -> int:
        return self.vis.size

    def snr(self) -> float:
        """Visibility SNR ``sqrt(Σ |v|² / σ²)`` of the noiseless model (needs ``model``)."""
        if self.model is None:
            raise DataError("snr() needs the noiseless model visibilities (simulate with "
                            "keep_visibilities=True)")

        s = per_visibility(self.sigma, self.model.shape)
        return float(np.sqrt(np.sum(np.abs(self.model) ** 2 / s**2)))


@dataclasses.dataclass(frozen=True, eq=False)
class Observation:
    """One source's observation: images and (optionally) visibilities.

    Attributes
    ----------
    source_id : int
    dirty : ndarray, shape (N, N), float64, Jy/beam
    psf : ndarray, shape (2N, 2N), float64
        PSF with the same weights, peak 1 at ``[N, N]``; :attr:`psf_n` is its central N×N.
    pixel_scale_arcsec : float
    ra_rad, dec_rad : float
        Phase centre.
    noise_rms : float
        Exact RMS of the dirty-image noise, Jy/beam.
    true_image : ndarray or None, shape (N, N), Jy/pixel
    visibilities : Visibilities or None
    catalogue : dict or None
        The source's catalogue row, when known (simulations).
    """

    source_id: int
    dirty: np.ndarray
    psf: np.ndarray
    pixel_scale_arcsec: float
    ra_rad: float
    dec_rad: float
    noise_rms: float
    true_image: np.ndarray | None = None
    visibilities: Visibilities | None = None
    catalogue: dict | None = None

    @property
    def image_size(self) -> int:
        return self.dirty.shape[0]

    @property
    def psf_n(self) -> np.ndarray:
        """The PSF cropped to the image size, peak at ``[N//2, N//2]``."""
        n = self.image_size
        return self.psf[n // 2:n // 2 + n, n // 2:n // 2 + n]
