r"""One imaging step: visibilities → imaging weights, dirty image, PSF, exact noise RMS.

Every dirty image in radioshear is made here -- by the simulator, the shear fields, the
training sets and for a Measurement Set (:func:`image_visibilities`):

1. imaging weights ``w`` from σ (natural, uniform or Briggs, :func:`imaging_weights`),
   0 where a visibility is flagged;
2. the 2N×2N PSF ``P = Re Σ w e^{iφ} / Σw`` (peak 1 at ``[N, N]``) and, on the same
   transform, the unnormalised natural-weight lag PSF ``Q`` (weights ``1/σ²``), which
   gives exact visibility SNRs (:class:`~radioshear.imaging.psf_operator.PSFOperator`);
3. the dirty image ``D = Re Σ w V e^{iφ} / Σw`` (Jy/beam) and the exact noise RMS
   ``sqrt(Σ w²σ²) / Σw``.

:class:`PointingImager` does steps 1-2 once per uv coverage (before any data exist: what
a simulation needs) with one NUFFT plan (:class:`~radioshear.imaging.gridder.
PointingGridder`), then images and predicts any number of visibility sets on it;
:func:`image_visibilities` is the one call from a
:class:`~radioshear.observation.Visibilities` record to an :class:`ImagedPointing`.
``ImagingConfig.wgridding`` switches to ducc0's wgridder with the w-term (no lag PSF ``Q``
and no fast path then).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..config import ImagingConfig
from ..errors import DataError
from ..observation.noise import per_visibility
from ..observation.record import Observation, Visibilities
from .dirty import grid_image, noise_rms, psf_image
from .weighting import imaging_weights

__all__ = ["PointingImager", "ImagedPointing", "image_visibilities"]


class PointingImager:
    """Imaging weights, PSF, noise RMS and one NUFFT plan for one uv coverage.

    Parameters
    ----------
    uvw_m : ndarray, shape (nrow, 3), float64, metres
    freq_hz : ndarray, shape (nchan,), float64
    sigma : ndarray, shape (nrow,) or (nrow, nchan), float64, Jy
        Noise on each of Re and Im (inf where flagged).
    cfg : ImagingConfig
        Image size, pixel scale, weighting, gridder accuracy, w-term.
    flag : ndarray, shape (nrow, nchan), bool, optional
        Unusable visibilities: imaging weight 0, no noise.
    nthreads : int

    Attributes
    ----------
    weights : ndarray, shape (nrow, nchan), float64
        Imaging weights.
    wsum : float
        ``Σ w`` (the unnormalised PSF's peak).
    psf : ndarray, shape (2N, 2N), float64
        PSF, peak 1 at ``[N, N]``.
    lag_natural : ndarray, shape (2N, 2N), float64, or None
        Unnormalised natural-weight lag PSF ``Q`` (``1/σ²`` weights); None with w-gridding.
    noise_rms : float
        Exact RMS of the dirty-image noise, Jy/beam.
    """

    def __init__(self, uvw_m, freq_hz, sigma, cfg: ImagingConfig, *, flag=None,
                 nthreads: int = 1):
        from .gridder import PointingGridder

        self.cfg, self.nthreads = cfg, int(nthreads)
        self.uvw_m = np.asarray(uvw_m, float)
        self.freq_hz = np.asarray(freq_hz, float)
        self.n = n = cfg.image_size
        shape = (self.uvw_m.shape[0], len(self.freq_hz))
        self.flag, self.sigma = flag, sigma
        if flag is None:
            self.weights = imaging_weights(self.uvw_m, self.freq_hz, sigma,
                                           weighting=cfg.weighting, robust=cfg.robust, n=n,
                                           pixel_scale_rad=cfg.pixel_scale_rad)
        else:
            s_full = per_visibility(sigma, shape)
            with np.errstate(divide="ignore", invalid="ignore"):  # σ = inf where flagged
                w = imaging_weights(self.uvw_m, self.freq_hz, s_full, weighting=cfg.weighting,
                                    robust=cfg.robust, n=n, pixel_scale_rad=cfg.pixel_scale_rad)
            self.weights = np.where(flag | ~np.isfinite(w), 0.0, w)
        self.wsum = float(self.weights.sum())
        if not self.wsum > 0:
            raise DataError("every visibility has imaging weight 0 (all flagged?)")
        self.noise_rms = noise_rms(self.weights, sigma if flag is None
                                   else np.where(flag, 0.0, s_full))
        self.gridder = None
        self.lag_natural = None
        if cfg.wgridding:  # slow, exact w-term path through ducc0.wgridder
            self.psf = psf_image(self.uvw_m, self.freq_hz, self.weights, npix=2 * n,
                                 **self._grid_kw())
        else:
            natural = 1.0 / per_visibility(sigma, shape) ** 2
            self.gridder = PointingGridder(self.uvw_m, self.freq_hz, n=n,
                                           pixel_scale_rad=cfg.pixel_scale_rad,
                                           epsilon=cfg.epsilon, nthreads=self.nthreads)
            psf_w, self.lag_natural = self.gridder.psf_pair(self.weights, natural)
            self.psf = psf_w / self.wsum
        self._operator = None

    def _grid_kw(self) -> dict:
        return dict(pixel_scale_rad=self.cfg.pixel_scale_rad, epsilon=self.cfg.epsilon,
                    wgridding=True, nthreads=self.nthreads)

    @property
    def operator(self):
        """The :class:`~radioshear.imaging.psf_operator.PSFOperator` of :attr:`psf` (with
        :attr:`lag_natural` for exact SNRs), made on first use."""
        if self._operator is None:
            from .psf_operator import PSFOperator

            self._operator = PSFOperator(self.psf, lag_natural=self.lag_natural)
        return self._operator

    def dirty(self, vis) -> np.ndarray:
        """Dirty image (Jy/beam), shape (N, N), of visibilities ``vis`` (nrow, nchan), Jy."""
        if self.gridder is None:
            return grid_image(vis, self.uvw_m, self.freq_hz, self.weights, npix=self.n,
                              **self._grid_kw()) / self.wsum
        return self.gridder.image(vis, self.weights) / self.wsum

    def predict(self, model) -> np.ndarray:
        """Visibilities (nrow, nchan) complex128, Jy, of an N×N model (Jy/pixel)."""
        if self.gridder is None:
            from ..observation.predict import predict_image

            return predict_image(model, self.uvw_m, self.freq_hz, **self._grid_kw())
        return self.gridder.predict(model)

    def noise_tiler(self, *, big: int, gap: int):
        """A :class:`~radioshear.imaging.NoiseTiler` of N×N noise tiles for this coverage."""
        from .fastpath import NoiseTiler

        sigma = self.sigma if self.flag is None else \
            np.where(self.flag, 0.0, per_visibility(self.sigma, self.weights.shape))
        return NoiseTiler(self.uvw_m, self.freq_hz, self.weights, sigma, tile=self.n,
                          pixel_scale_rad=self.cfg.pixel_scale_rad, big=big, gap=gap,
                          nthreads=self.nthreads)

    def image(self, vis) -> ImagedPointing:
        """Image visibilities ``vis`` (nrow, nchan) on this coverage."""
        return ImagedPointing(dirty=self.dirty(vis), imager=self)


@dataclasses.dataclass(frozen=True, eq=False, kw_only=True)
class ImagedPointing:
    """A dirty image and what was made with it.

    Attributes
    ----------
    dirty : ndarray, shape (N, N), float64, Jy/beam
    imager : PointingImager
        The coverage's imager: images and predicts more visibility sets on the same plan.
    """

    dirty: np.ndarray
    imager: PointingImager

    @property
    def psf(self) -> np.ndarray:
        """PSF, shape (2N, 2N), peak 1 at ``[N, N]``."""
        return self.imager.psf

    @property
    def noise_rms(self) -> float:
        """Exact dirty-image noise RMS, Jy/beam."""
        return self.imager.noise_rms

    @property
    def weights(self) -> np.ndarray:
        """Imaging weights, shape (nrow, nchan), float64."""
        return self.imager.weights

    @property
    def wsum(self) -> float:
        return self.imager.wsum

    @property
    def lag_natural(self) -> np.ndarray | None:
        """Unnormalised natural-weight lag PSF (2N, 2N), None with w-gridding."""
        return self.imager.lag_natural

    def observation(self, *, visibilities: Visibilities | None = None, source_id: int = 0,
                    ra_rad: float = 0.0, dec_rad: float = 0.0,
                    true_image: np.ndarray | None = None,
                    catalogue: dict | None = None) -> Observation:
        """The :class:`~radioshear.observation.Observation` of this image; a given
        ``visibilities`` record gets these imaging weights."""
        if visibilities is not None and visibilities.weight is not self.weights:
            visibilities = dataclasses.replace(visibilities, weight=self.weights)
        return Observation(source_id=source_id, dirty=self.dirty, psf=self.psf,
                           pixel_scale_arcsec=self.imager.cfg.pixel_scale_arcsec,
                           ra_rad=ra_rad, dec_rad=dec_rad, noise_rms=self.noise_rms,
                           true_image=true_image, visibilities=visibilities,
                           catalogue=catalogue)


def image_visibilities(vis: Visibilities, cfg: ImagingConfig, *,
                       nthreads: int = 1) -> ImagedPointing:
    """Image a visibility record: weights, dirty image, 2N PSF, exact noise RMS.

    Parameters
    ----------
    vis : Visibilities
        ``uvw_m``, ``freq_hz``, ``vis`` (Jy), ``sigma`` and, optionally, ``flag``
        (flagged visibilities get weight 0); ``vis.weight`` is ignored (recomputed from
        ``cfg``).
    cfg : ImagingConfig
    nthreads : int

    Returns
    -------
    ImagedPointing
        ``.observation(visibilities=vis, ...)`` gives the
        :class:`~radioshear.observation.Observation` every shape method reads.
    """
    if vis.vis.shape != (vis.uvw_m.shape[0], len(vis.freq_hz)):
        raise DataError(f"vis has shape {vis.vis.shape}, expected (nrow, nchan) = "
                        f"({vis.uvw_m.shape[0]}, {len(vis.freq_hz)})")
    imager = PointingImager(vis.uvw_m, vis.freq_hz, vis.sigma, cfg, flag=vis.flag,
                            nthreads=nthreads)
    return imager.image(vis.vis)
