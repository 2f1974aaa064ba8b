"""``moments``: PSF-corrected adaptive moments (GalSim HSM) on the dirty image.

The simplest honest reference: the dirty image and the dirty PSF (both cut to the central
``stamp`` pixels, where the galaxies are) go to ``galsim.hsm.EstimateShear`` with
REGAUSS (default) or KSB.  REGAUSS returns a distortion χ, converted to g; KSB a shear g.
The weight is ``1 / (σ_shape² + σ_e²)`` with HSM's own error σ_e (from the pixel noise).
"""

from __future__ import annotations

import math

import numpy as np

from ..conventions import chi_to_g
from ..errors import ConfigError, Flag
from .base import ShapeMethod, ShapeResult
from .registry import register

__all__ = ["MomentsMethod", "hsm_shape"]

#: Intrinsic shape noise per component used in weights (reduced shear, this population).
SHAPE_NOISE = 0.2


def _stamp(img, size):
    c = img.shape[0] // 2
    h = size // 2
    return np.ascontiguousarray(img[c - h:c + h, c - h:c + h])


def hsm_shape(image, psf, *, pixel_scale, estimator="REGAUSS", sky_var=0.0):
    """PSF-corrected shape of ``image`` with GalSim HSM.

    Returns
    -------
    e1, e2, err, sigma_arcsec : float
        Measured ellipticity (a reduced shear g, :mod:`radioshear.conventions`), its
        per-component error (NaN if unknown), the observed moments σ (arcsec).

    Raises
    ------
    galsim.GalSimHSMError
        HSM did not converge.
    """
    import galsim

    gi = galsim.Image(np.asarray(image, np.float64), scale=pixel_scale)
    pi = galsim.Image(np.asarray(psf, np.float64), scale=pixel_scale)
    r = galsim.hsm.EstimateShear(gi, pi, shear_est=estimator, sky_var=float(sky_var),
                                 strict=True)
    if estimator in ("REGAUSS", "LINEAR", "BJ"):
        e1, e2 = chi_to_g(r.corrected_e1, r.corrected_e2)
        err = 0.5 * r.corrected_shape_err if r.corrected_shape_err > 0 else math.nan
    else:  # KSB returns g
        e1, e2 = r.corrected_g1, r.corrected_g2
        err = r.corrected_shape_err if r.corrected_shape_err > 0 else math.nan
    return float(e1), float(e2), float(err), float(r.moments_sigma * pixel_scale)


@register("moments")
class MomentsMethod(ShapeMethod):
    """HSM moments on the dirty image with the dirty PSF.

    Parameters
    ----------
    estimator : {"REGAUSS", "KSB"}
    stamp : int
        Side of the central cut-out measured, pixels (galaxies fit in 64).
    """

    def __init__(self, *, estimator: str = "REGAUSS", stamp: int = 64):
        if estimator not in ("REGAUSS", "KSB"):
            raise ConfigError("moments.estimator", estimator, "REGAUSS or KSB")
        if not isinstance(stamp, int) or stamp < 16 or stamp % 2:
            raise ConfigError("moments.stamp", stamp, "an even integer >= 16")
        self.options = {"estimator": estimator, "stamp": stamp}

    def _measure(self, obs) -> ShapeResult:
        import galsim

        size = min(self.options["stamp"], obs.image_size)
        img = _stamp(obs.dirty, size)
        if img.max() < 3.0 * obs.noise_rms:
            return ShapeResult.failed(Flag.NO_SIGNAL)
        try:
            e1, e2, err, sigma = hsm_shape(img, _stamp(obs.psf_n, size),
                                           pixel_scale=obs.pixel_scale_arcsec,
                                           estimator=self.options["estimator"],
                                           sky_var=obs.noise_rms**2)
        except galsim.GalSimError:
            return ShapeResult.failed(Flag.MEASUREMENT_FAILED)
        w = 1.0 / (SHAPE_NOISE**2 + (err if math.isfinite(err) else 0.0) ** 2)
        return ShapeResult(e1=e1, e2=e2, e1_err=err, e2_err=err, weight=w,
                           extra={"sigma_arcsec": sigma})
