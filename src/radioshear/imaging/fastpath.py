r"""The fast image path: exact dirty images by PSF convolution, exact noise by tiling.

Noiseless part
--------------
For visibilities predicted from a pixel image M (each pixel a delta at its centre) and
imaged without the w-term,

.. math::
    D(x) = \frac{1}{Σw} \mathrm{Re} Σ_i w_i \sum_y M(y) e^{2πi k_i·(x - y)}
         = \sum_y M(y) P(x - y),

where P is the PSF.  The lags ``x - y`` of an N×N image span ``[-(N-1), N-1]``², so the PSF
evaluated on a 2N×2N grid and one zero-padded 2N FFT convolution give D *exactly* (to the
gridder's ε), for the cost of two real FFTs instead of degridding and gridding every
visibility (:class:`~radioshear.imaging.psf_operator.PSFOperator`).

Noise
-----
The dirty-image noise ``n(x) = Re Σ_i w_i ε_i e^{2πi k_i·x} / Σw`` is a stationary Gaussian
field with covariance ``C(Δ) = Σ_i w_i² σ_i² cos(2π k_i·Δ) / (Σw)²`` -- the PSF made with
weights ``w²σ²`` -- whose spectrum is a set of discrete uv points.  Circulant embedding of
C on a periodic grid gives negative eigenvalues, so radioshear does not approximate it:
:class:`NoiseTiler` images *actual* visibility noise onto one large L×L image with ducc0
(an exact realisation of the field, because every L×L sub-window of the sky plane is
sampled at the same pixel lags) and cuts many N×N tiles from it.  Each tile is exactly
distributed as the visibility path's noise image; tiles from one large image are jointly
Gaussian with cross-covariance ``C(Δ)`` at lags of at least the tile pitch, which
:func:`tile_correlation` reports (for the reference array and R = -0.5 it is below 1 % of
C(0) beyond 20 pixels, see ``docs/simulator.md``).  Large images for different fields use
different visibility noise, so fields are exactly independent.
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError

__all__ = ["NoiseTiler", "tile_correlation"]


class NoiseTiler:
    """Exact dirty-noise tiles for one pointing, cut from large noise images.

    Parameters
    ----------
    uvw_m, freq_hz, weights, sigma
        The pointing's uv coverage, its imaging weights ``(nrow, nchan)`` and the noise σ
        on Re and Im, ``(nrow,)`` or ``(nrow, nchan)``.
    tile : int
        Tile side N.
    pixel_scale_rad, epsilon : float
    big : int
        Side L of each large noise image (a multiple of ``pitch``).
    gap : int
        Pixels left between tiles; the pitch is ``tile + gap``.
    """

    def __init__(self, uvw_m, freq_hz, weights, sigma, *, tile, pixel_scale_rad,
                 epsilon=1e-5, big=3072, gap=32, nthreads=1):
        import ducc0.nufft

        from ..constants import SPEED_OF_LIGHT
        from ..observation.noise import per_visibility

        freq_hz = np.asarray(freq_hz, float)
        self.tile, self.gap = int(tile), int(gap)
        self.pitch = self.tile + self.gap
        self.per_side = big // self.pitch
        if self.per_side < 1:
            raise ConfigError("big", big, f"at least tile + gap = {self.pitch}")
        self.big = big + (big % 2)
        wsum = float(weights.sum())
        # single precision is ample for noise (ε = 1e-5 of its RMS); amplitudes w σ / Σw
        self._amp = (np.asarray(weights) * per_visibility(sigma, weights.shape) / wsum) \
            .astype(np.float32).reshape(-1)
        scale = 2.0 * np.pi * pixel_scale_rad * freq_hz / SPEED_OF_LIGHT
        coord = np.empty((uvw_m.shape[0], len(freq_hz), 2), np.float32)
        coord[..., 0] = uvw_m[:, 1:2] * scale
        coord[..., 1] = uvw_m[:, 0:1] * -scale
        self._plan = ducc0.nufft.plan(nu2u=True, coord=coord.reshape(-1, 2),
                                      grid_shape=(self.big, self.big), epsilon=epsilon,
                                      nthreads=nthreads)

    @property
    def tiles_per_image(self) -> int:
        return self.per_side**2

    def noise_image(self, rng: np.random.Generator) -> np.ndarray:
        """One exact L×L dirty noise image (Jy/beam) from fresh visibility noise.

        The noise is drawn as ``N(0,1)[nvis] + i N(0,1)[nvis]`` (float32, real block first)
        and scaled by ``w σ / Σw``; the image is ``Re Σ ... e^{iφ}``, phase centre at
        ``[L//2, L//2]``.
        """
        n = self._amp.shape[0]
        eps = np.empty(n, np.complex64)
        eps.real = rng.standard_normal(n, dtype=np.float32)
        eps.imag = rng.standard_normal(n, dtype=np.float32)
        eps *= self._amp
        return self._plan.nu2u(forward=False, points=eps).real.astype(np.float64)

    def tiles(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """``count`` noise tiles, shape (count, N, N), from as many large images as needed."""
        out = np.empty((count, self.tile, self.tile))
        k = 0
        while k < count:
            big = self.noise_image(rng)
            for j in range(self.per_side):
                for i in range(self.per_side):
                    if k == count:
                        break
                    y0, x0 = j * self.pitch, i * self.pitch
                    out[k] = big[y0:y0 + self.tile, x0:x0 + self.tile]
                    k += 1
        return out


def tile_correlation(noise_psf: np.ndarray, tile: int, pitch: int) -> float:
    """Largest |correlation| between any pixel of one tile and any pixel of its neighbour.

    Parameters
    ----------
    noise_psf : ndarray, shape (M, M), M >= 2 * (tile + pitch)
        The noise covariance ``C(Δ)`` up to a factor (the PSF made with weights w²σ²),
        lag 0 at ``[M//2, M//2]``.
    tile, pitch : int

    Returns
    -------
    float
        ``max |C(Δ)| / C(0)`` over the lags between pixels of two tiles side by side
        (``Δx ∈ [pitch-tile+1, pitch+tile-1]``, any Δy in ``[-(tile-1), tile-1]``) or
        diagonal; a bound on how far tiles from one large image are from independent.
    """
    c = noise_psf / noise_psf[noise_psf.shape[0] // 2, noise_psf.shape[1] // 2]
    m = c.shape[0] // 2
    lo, hi = pitch - tile + 1, pitch + tile - 1
    side = np.abs(c[m - tile + 1:m + tile, m + lo:m + hi + 1]).max()
    diag = np.abs(c[m + lo:m + hi + 1, m + lo:m + hi + 1]).max()
    return float(max(side, diag))
