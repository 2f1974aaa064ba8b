"""Dirty images and PSFs from visibilities (ducc0), normalised to Jy/beam and peak 1."""

from __future__ import annotations

import numpy as np

from ..conventions import from_ducc
from .weighting import per_visibility

__all__ = ["grid_image", "dirty_image", "psf_image", "noise_rms"]


def grid_image(vis, uvw_m, freq_hz, weights, *, npix, pixel_scale_rad, epsilon,
               wgridding=False, nthreads=1) -> np.ndarray:
    """``Re Σ_i w_i V_i exp(+2πi(u l + v m))`` on an ``npix``² grid (not normalised).

    Parameters
    ----------
    vis : ndarray, shape (nrow, nchan), complex128
    uvw_m : ndarray, shape (nrow, 3), metres
    freq_hz : ndarray, shape (nchan,)
    weights : ndarray, shape (nrow, nchan), float64

    Returns
    -------
    ndarray, shape (npix, npix), float64, ``[iy, ix]`` (radioshear's layout)
    """
    import ducc0.wgridder.experimental as wg

    out = wg.vis2dirty(uvw=np.ascontiguousarray(uvw_m), freq=np.asarray(freq_hz, float),
                       vis=np.ascontiguousarray(vis, dtype=np.complex128),
                       wgt=np.ascontiguousarray(weights, dtype=np.float64),
                       npix_x=npix, npix_y=npix, pixsize_x=pixel_scale_rad,
                       pixsize_y=pixel_scale_rad, epsilon=epsilon, do_wgridding=wgridding,
                       flip_u=True, flip_w=True, divide_by_n=False, nthreads=nthreads)
    return from_ducc(out)


def dirty_image(vis, uvw_m, freq_hz, weights, *, npix, pixel_scale_rad, epsilon,
                wgridding=False, nthreads=1) -> np.ndarray:
    """Dirty image in Jy/beam: the weighted sum divided by ``Σ w`` (the PSF's peak)."""
    img = grid_image(vis, uvw_m, freq_hz, weights, npix=npix, pixel_scale_rad=pixel_scale_rad,
                     epsilon=epsilon, wgridding=wgridding, nthreads=nthreads)
    return img / weights.sum()


def psf_image(uvw_m, freq_hz, weights, *, npix, pixel_scale_rad, epsilon, wgridding=False,
              nthreads=1) -> np.ndarray:
    """PSF made with ``weights``, peak 1 at pixel ``[npix//2, npix//2]``."""
    ones = np.ones(weights.shape, np.complex128)
    return dirty_image(ones, uvw_m, freq_hz, weights, npix=npix,
                       pixel_scale_rad=pixel_scale_rad, epsilon=epsilon, wgridding=wgridding,
                       nthreads=nthreads)


def noise_rms(weights, sigma) -> float:
    """Exact RMS of the dirty-image noise, Jy/beam: ``sqrt(Σ w² σ²) / Σ w``.

    ``sigma`` is the noise on each of Re and Im, broadcastable to ``weights``.  The dirty
    noise at a pixel is ``Re Σ w ε e^{iφ} / Σ w`` with ``Var Re(ε e^{iφ}) = σ²``.
    """
    s2 = per_visibility(sigma, weights.shape) ** 2
    return float(np.sqrt(np.einsum("rc,rc,rc->", weights, weights, s2)) / weights.sum())
