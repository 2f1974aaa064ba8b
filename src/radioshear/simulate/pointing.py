r"""One pointing of the array, built once, observing sky models.

A :class:`Pointing` holds what every source observed in it shares: the instrument's uv
coverage at the pointing's declination, the noise σ of every row, and the
:class:`~radioshear.imaging.PointingImager` (imaging weights, 2N PSF, natural-weight lag
PSF, exact noise RMS, one NUFFT plan).  :meth:`Pointing.observe` turns one sky model
(Jy/pixel, N×N, phase centre at pixel ``[N//2, N//2]``) plus one noise realisation into an
:class:`~radioshear.observation.Observation`.

Paths
-----
``"visibility"``: predict the model's visibilities, add the noise, image them.  ``"fast"``:
the noise is imaged alone (or is an N×N noise tile already) and the noiseless part is the
model convolved with the 2N PSF (:class:`~radioshear.imaging.PSFOperator`) -- the same
image to the gridder's accuracy, without degridding.  The visibility SNR
``sqrt(Σ|V|²/σ²)`` of the noiseless model is exact on both paths (``exact_snr`` below).

Sky models with many sources, a primary beam or sources off the phase centre are the
same call with a different model (and, later, a different predict); the pointing, its
imager and its noise do not change.
"""

from __future__ import annotations

import numpy as np

from ..config import ImagingConfig, TelescopeConfig
from ..errors import ConfigError
from ..imaging import PointingImager
from ..observation import Observation, Visibilities, draw_noise
from ..telescope import instrument

__all__ = ["Pointing", "PATHS", "SNR_RULES", "check_path"]

PATHS = ("fast", "visibility")
#: How :meth:`Pointing.observe` computes the exact SNR: ``"direct"`` (single sources)
#: sums ``|V|²/σ²`` over the model visibilities when they were predicted and otherwise
#: uses the lag sum (:meth:`PSFOperator.snr`); ``"fourier"`` (shear fields, training sets)
#: always uses Parseval on the convolution's transform (:meth:`PSFOperator.A_and_snr`).
#: The same number in different float orders, kept so that stored data keep their bits.
SNR_RULES = ("direct", "fourier")


def check_path(path: str, imaging: ImagingConfig) -> None:
    """Raise :class:`ConfigError` unless ``path`` is one of :data:`PATHS` and fits
    ``imaging`` (the fast path needs ``wgridding = False``)."""
    if path not in PATHS:
        raise ConfigError("path", path, f"one of {PATHS}")
    if imaging.wgridding and path == "fast":
        raise ConfigError("imaging.wgridding", True,
                          "False with the fast path (PSF convolution is exact only without "
                          "the w-term); use path='visibility'")


class Pointing:
    """One pointing: uv coverage, noise σ and imager, shared by all its sources.

    Parameters
    ----------
    telescope : TelescopeConfig
    imaging : ImagingConfig
    dec_rad, ra_rad : float
        Phase centre, radians.

    Attributes
    ----------
    coverage : UVCoverage
    sigma : ndarray, shape (nrow,), float64, Jy
        Noise on each of Re and Im of every row.
    imager : PointingImager
    """

    def __init__(self, telescope: TelescopeConfig, imaging: ImagingConfig, *, dec_rad: float,
                 ra_rad: float = 0.0):
        inst = instrument(telescope)
        self.telescope, self.imaging = telescope, imaging
        self.dec_rad, self.ra_rad = float(dec_rad), float(ra_rad)
        self.coverage = inst.coverage(dec_rad)
        self.freq_hz = inst.freq_hz
        self.sigma = inst.sigma_rows()
        self.imager = PointingImager(self.coverage.uvw_m, self.freq_hz, self.sigma, imaging)

    @property
    def psf(self) -> np.ndarray:
        """PSF, (2N, 2N), peak 1 at ``[N, N]``."""
        return self.imager.psf

    @property
    def noise_rms(self) -> float:
        """Exact dirty-image noise RMS, Jy/beam."""
        return self.imager.noise_rms

    def draw_noise(self, rng: np.random.Generator) -> np.ndarray:
        """Visibility noise of the pointing, (nrow, nchan) complex128
        (:func:`~radioshear.observation.draw_noise`)."""
        return draw_noise(rng, self.sigma, len(self.freq_hz))

    def visibilities(self, model_vis: np.ndarray, noise: np.ndarray) -> Visibilities:
        """The :class:`Visibilities` record of model + noise on this pointing."""
        cov = self.coverage
        return Visibilities(uvw_m=cov.uvw_m, freq_hz=self.freq_hz, vis=model_vis + noise,
                            sigma=self.sigma, weight=self.imager.weights, ant1=cov.ant1,
                            ant2=cov.ant2, time_s=cov.time_s, model=model_vis)

    def observe(self, model: np.ndarray, noise: np.ndarray, *, path: str = "fast",
                keep_visibilities: bool = False, exact_snr: str = "direct",
                source_id: int = 0, catalogue: dict | None = None
                ) -> tuple[Observation, float]:
        """Observe a sky model with one noise realisation.

        Parameters
        ----------
        model : ndarray, shape (N, N), float64, Jy/pixel
        noise : ndarray
            Visibility noise (nrow, nchan) complex128 (:meth:`draw_noise`), or, on the fast
            path without visibilities, an (N, N) dirty noise image (a noise tile).
        path : {"fast", "visibility"}
        keep_visibilities : bool
            Attach the :class:`Visibilities` (model and noise) to the observation.
        exact_snr : {"direct", "fourier"}
            :data:`SNR_RULES`.
        source_id : int
        catalogue : dict, optional

        Returns
        -------
        observation : Observation
        snr : float
            Visibility SNR ``sqrt(Σ|V|²/σ²)`` of the noiseless model, exact.
        """
        check_path(path, self.imaging)
        if exact_snr not in SNR_RULES:
            raise ConfigError("exact_snr", exact_snr, f"one of {SNR_RULES}")
        im = self.imager
        tile = noise.ndim == 2 and not np.iscomplexobj(noise)
        if tile and (path != "fast" or keep_visibilities):
            raise ConfigError("noise", "an (N, N) noise image",
                              "visibility noise with path='visibility' or keep_visibilities")
        snr = None
        if exact_snr == "fourier":
            dirty, snr = im.operator.A_and_snr(model)
        model_vis = None
        if path == "visibility" or keep_visibilities:
            model_vis = im.predict(model)
        if path == "visibility":
            dirty = im.dirty(model_vis + noise)
        else:
            if exact_snr == "direct":
                dirty = im.operator.A(model)
            dirty = dirty + (noise if tile else im.dirty(noise))
        if snr is None:
            if model_vis is not None:
                mv = model_vis.view(np.float64).reshape(*model_vis.shape, 2)
                natural = np.broadcast_to((1.0 / self.sigma**2)[:, None], model_vis.shape)
                snr = float(np.sqrt(np.einsum("rci,rci,rc->", mv, mv, natural)))
            else:
                snr = im.operator.snr(model)
        vis = self.visibilities(model_vis, noise) if keep_visibilities else None
        obs = Observation(source_id=source_id, dirty=dirty, psf=im.psf,
                          pixel_scale_arcsec=self.imaging.pixel_scale_arcsec,
                          ra_rad=self.ra_rad, dec_rad=self.dec_rad, noise_rms=im.noise_rms,
                          true_image=model, visibilities=vis, catalogue=catalogue)
        return obs, snr
