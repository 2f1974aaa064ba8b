"""Render galaxies with GalSim on the image grid."""

from __future__ import annotations

import numpy as np

from .catalogue import Galaxy

__all__ = ["galsim_profile", "render_galaxy"]


def galsim_profile(gal: Galaxy, *, shear: tuple[float, float] | None = None):
    """The GalSim object of ``gal``: Sérsic, intrinsic shape, then (optionally) a shear.

    ``shear = (γ1, γ2)`` is applied after the intrinsic ellipticity, as the reduced-shear
    composition GalSim implements (the lensing order: source shape, then lensing).
    """
    import galsim

    prof = galsim.Sersic(n=gal.sersic_n, half_light_radius=gal.hlr_arcsec, flux=gal.flux_jy)
    prof = prof.shear(g1=gal.g1, g2=gal.g2)
    if shear is not None:
        prof = prof.shear(g1=shear[0], g2=shear[1])
    return prof


def render_galaxy(gal: Galaxy, *, image_size: int, pixel_scale_arcsec: float,
                  shear: tuple[float, float] | None = None, offset_pix=(0.0, 0.0)) -> np.ndarray:
    """Draw ``gal`` on an ``image_size``² grid, centred on the phase-centre pixel.

    The profile is integrated over pixels (GalSim ``method="auto"``) and the image rescaled
    so that its pixel sum equals the flux exactly (the reference's normalisation).  Where
    GalSim's FFT would exceed its ``maximum_fft_size`` (GalSim warns; 2 of 10,240 galaxy
    images of the default population in one shear run, up to 2.2 GB each), the pixel
    integral is done in real space (``method="real_space"``, ~1 s, within 2e-4 of the
    FFT's image for the extreme galaxies tried), so a worker's memory stays bounded.

    Returns
    -------
    ndarray, shape (image_size, image_size), float64, Jy / pixel, ``[iy, ix]``
    """
    import warnings

    import galsim

    img = galsim.ImageD(image_size, image_size, scale=pixel_scale_arcsec)
    centre = img.center  # PositionI at index N//2 (0-based): the phase centre
    pos = galsim.PositionD(centre.x + offset_pix[0], centre.y + offset_pix[1])
    prof = galsim_profile(gal, shear=shear)
    with warnings.catch_warnings():
        # GalSim warns, before it allocates anything, when the FFT would exceed its
        # maximum_fft_size (8192: > 1.5 GB); such a galaxy (a small, very elliptical one)
        # is integrated over the pixels in real space instead
        warnings.simplefilter("error", galsim.GalSimFFTSizeWarning)
        try:
            prof.drawImage(image=img, method="auto", center=pos)
        except galsim.GalSimFFTSizeWarning:
            img.setZero()
            prof.drawImage(image=img, method="real_space", center=pos)
    arr = img.array
    total = arr.sum()
    if total > 0:
        arr *= gal.flux_jy / total
    return arr
