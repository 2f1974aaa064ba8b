r"""Imaging weights: natural, uniform and Briggs (robust), as CASA and WSClean define them.

The natural weight of a visibility is :math:`w_i = 1/σ_i^2`.  The weight density
:math:`W_k = Σ_{i∈k} w_i` is gridded on the uv grid of the image (cell
:math:`Δu = 1 / (N θ_{pix})`), each visibility counted at ``(u, v)`` and at its
Hermitian mirror ``(-u, -v)``; cells are taken modulo N (the image's periodic uv grid, so a
baseline beyond the Nyquist radius lands where the pixel-sampled DFT aliases it).  Then

.. math::
    w^{B}_i = \frac{w_i}{1 + W_{k(i)} f^2}, \qquad
    f^2 = \frac{(5 \cdot 10^{-R})^2}{Σ_k W_k^2 / Σ_i w_i}

(Briggs 1995, eq. 3.13; the formula of CASA ``weighting='briggs'`` and WSClean
``-weight briggs R``).  Cells are assigned by rounding to the nearest multiple of Δu on the
N-cell image grid.  WSClean instead uses ``floor`` on its padded grid, which changes which
visibilities share a cell: with ``-weighting-rank-filter 0`` its R = -0.5 dirty image
differs from radioshear's by 6-9 % of the peak on a 1 h track, and agrees to 5e-5 when
its cell rule is reproduced (``tests/test_ms.py``).  R = +2 is close to natural, R = -2
close to uniform (:math:`w_i / W_{k(i)}`).
"""

from __future__ import annotations

import numpy as np

from ..constants import BRIGGS_FIVE, SPEED_OF_LIGHT
from ..observation.noise import per_visibility

__all__ = ["imaging_weights", "grid_density", "per_visibility"]


def _cells(uvw_m, freq_hz, n, pixel_scale_rad):
    du = 1.0 / (n * pixel_scale_rad)
    scale = np.asarray(freq_hz, float)[None, :] / SPEED_OF_LIGHT / du
    iu = np.rint(uvw_m[:, 0:1] * scale).astype(np.int64)
    iv = np.rint(uvw_m[:, 1:2] * scale).astype(np.int64)
    return iu, iv


def grid_density(uvw_m, freq_hz, natural, *, n, pixel_scale_rad):
    """Weight density on the image's uv grid.

    Returns
    -------
    density : ndarray, shape (n * n,), float64
        :math:`W_k`, flattened ``[iv, iu]`` modulo n.
    idx : ndarray, shape (nrow, nchan), int64
        The cell of each visibility.
    """
    iu, iv = _cells(uvw_m, freq_hz, n, pixel_scale_rad)
    iu %= n
    iv %= n
    idx = iv * n + iu
    w = np.broadcast_to(natural, idx.shape).ravel()
    half = np.bincount(idx.ravel(), weights=w, minlength=n * n).reshape(n, n)
    # the Hermitian mirror (-u, -v) of cell (iv, iu) is ((-iv) % n, (-iu) % n)
    density = (half + np.roll(half[::-1, ::-1], 1, axis=(0, 1))).ravel()
    return density, idx


def imaging_weights(uvw_m: np.ndarray, freq_hz: np.ndarray, sigma: np.ndarray, *,
                    weighting: str, robust: float, n: int, pixel_scale_rad: float) -> np.ndarray:
    """Imaging weight of each visibility.

    Parameters
    ----------
    uvw_m : ndarray, shape (nrow, 3), metres
    freq_hz : ndarray, shape (nchan,)
    sigma : ndarray, shape (nrow,) or (nrow, nchan), Jy
        Noise on each of Re and Im.
    weighting : {"natural", "uniform", "briggs"}
    robust : float
        Briggs R (used for ``"briggs"``).
    n, pixel_scale_rad : int, float
        The image grid that defines the uv cells.

    Returns
    -------
    ndarray, shape (nrow, nchan), float64
    """
    natural = 1.0 / per_visibility(sigma, (uvw_m.shape[0], len(freq_hz))) ** 2
    if weighting == "natural":
        return np.array(natural, dtype=float)
    density, idx = grid_density(uvw_m, freq_hz, natural, n=n, pixel_scale_rad=pixel_scale_rad)
    wk = density[idx]
    if weighting == "uniform":
        return natural / wk
    # Briggs: sum_k W_k^2 / sum_i w_i over the mirrored set (both sums doubled alike)
    f2 = (BRIGGS_FIVE * 10.0 ** (-robust)) ** 2 / (np.dot(density, density)
                                                    / (2.0 * natural.sum()))
    return natural / (1.0 + wk * f2)
