r"""Model visibilities: ducc0 degridding of a pixel image, and analytic exponential discs.

Convention (:mod:`radioshear.conventions`):
``V(u, v) = Σ_pix I exp(-2πi (u l + v m + w (n - 1)))``, u, v, w in wavelengths.
"""

from __future__ import annotations

import numpy as np

from ..constants import ARCSEC_TO_RAD, SPEED_OF_LIGHT
from ..conventions import shear_matrix, to_ducc

__all__ = ["predict_image", "predict_exponential"]


def predict_image(image: np.ndarray, uvw_m: np.ndarray, freq_hz: np.ndarray, *,
                  pixel_scale_rad: float, epsilon: float, wgridding: bool = False,
                  nthreads: int = 1) -> np.ndarray:
    """Visibilities of a pixel image (each pixel a delta function at its centre) via ducc0.

    ducc0's own convention is ``exp(-2πi(u l_d + v m - w(n-1)))`` over its ``[i_l, i_m]``
    array; ``flip_u`` (x = -l) and ``flip_w`` give radioshear's
    ``exp(-2πi(u l + v m + w(n-1)))``; ``divide_by_n=False`` keeps pixels as fluxes.

    Parameters
    ----------
    image : ndarray, shape (ny, nx), float64, Jy / pixel
        Phase centre at pixel ``[ny // 2, nx // 2]``; +x West, +y North.
    uvw_m : ndarray, shape (nrow, 3), float64, metres
    freq_hz : ndarray, shape (nchan,)
    pixel_scale_rad : float
    epsilon : float
        ducc0 accuracy (relative L2 error of the result).

    Returns
    -------
    ndarray, shape (nrow, nchan), complex128, Jy
    """
    import ducc0.wgridder.experimental as wg

    return wg.dirty2vis(uvw=np.ascontiguousarray(uvw_m), freq=np.asarray(freq_hz, float),
                        dirty=to_ducc(image), pixsize_x=pixel_scale_rad,
                        pixsize_y=pixel_scale_rad, epsilon=epsilon,
                        do_wgridding=wgridding, flip_u=True, flip_w=True,
                        divide_by_n=False, nthreads=nthreads)


def predict_exponential(uvw_m: np.ndarray, freq_hz: np.ndarray, *, flux_jy: float,
                        scale_arcsec: float, g1: float = 0.0, g2: float = 0.0,
                        offset_arcsec=(0.0, 0.0)) -> np.ndarray:
    r"""Analytic visibilities of a sheared exponential disc (Sérsic n = 1).

    .. math::
        V(\mathbf k) = I_0 \frac{e^{-2πi(u l_0 + v m_0)}}{(1 + (2π α)^2 |S \mathbf k|^2)^{3/2}}

    with ``k = (k_x, k_y) = (-u, v)`` in radioshear's (West, North) frame and ``S`` the
    GalSim shear matrix of ``g`` (:func:`radioshear.conventions.shear_matrix`): the
    Fourier transform of ``I(S⁻¹ x)`` is ``F(Sᵀ k)`` and S is symmetric.  RadioLensfit2
    writes the same with ``Ã⁻ᵀ`` in its (l, m) frame, where its ``e`` is ``(g1, −g2)``
    and ``Ã = sqrt(1 − |g|²) S⁻¹`` (:mod:`radioshear.conventions`).

    Parameters
    ----------
    scale_arcsec : float
        Exponential scale length α (half-light radius / 1.678).
    offset_arcsec : (float, float)
        Centre offset (x West, y North) from the phase centre, arcsec.

    Returns
    -------
    ndarray, shape (nrow, nchan), complex128, Jy
    """
    freq_hz = np.asarray(freq_hz, float)
    S = shear_matrix(g1, g2)
    alpha = scale_arcsec * ARCSEC_TO_RAD
    x0, y0 = offset_arcsec[0] * ARCSEC_TO_RAD, offset_arcsec[1] * ARCSEC_TO_RAD
    out = np.empty((uvw_m.shape[0], len(freq_hz)), complex)
    for c, f in enumerate(freq_hz):
        u = uvw_m[:, 0] * (f / SPEED_OF_LIGHT)
        v = uvw_m[:, 1] * (f / SPEED_OF_LIGHT)
        kx, ky = -u, v
        sx = S[0, 0] * kx + S[0, 1] * ky
        sy = S[1, 0] * kx + S[1, 1] * ky
        amp = flux_jy / (1.0 + (2 * np.pi * alpha) ** 2 * (sx * sx + sy * sy)) ** 1.5
        # l0 = -x0, m0 = y0
        out[:, c] = amp * np.exp(-2j * np.pi * (-u * x0 + v * y0))
    return out
