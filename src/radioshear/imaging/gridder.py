r"""One pointing, one NUFFT plan: every image and prediction of a source from one sort.

ducc0's cost per call of ``vis2dirty``/``dirty2vis`` on 1.85M visibilities is dominated by
sorting the points (about 0.2 s), not by the kernel.  :class:`PointingGridder` builds one
``ducc0.nufft.plan`` per pointing on a ``(2N+2)``-pixel lag grid and reuses it for the dirty
image, the PSF on 2N×2N, the natural-weight PSF needed for the exact visibility SNR, and the
prediction of model visibilities (a zero-padded model gives the same visibilities as the
N×N one).  Results equal ``ducc0.wgridder`` (no w-term) to the requested ε; the tests
check both against a brute-force DFT.

Two real, even images share one complex transform: for real weights ``a`` and ``b``,
``T = Σ (a + i b) e^{iφ}`` gives ``P_a(x) = [Re T(x) + Re T(-x)] / 2`` and
``P_b(x) = [Im T(x) + Im T(-x)] / 2``, because ``Σ a sin φ`` is odd in x.

Coordinates: pixel ``(iy, ix)`` of an image sits at ``l = -x θ``, ``m = y θ``
(:mod:`radioshear.conventions`), so the phase ``2π(u l + v m)`` is
``coord · (ky, kx)`` with ``coord = (2π v θ, -2π u θ)``.
"""

from __future__ import annotations

import numpy as np

from ..constants import SPEED_OF_LIGHT

__all__ = ["PointingGridder"]


class PointingGridder:
    """Images and predictions for one uv coverage, sharing one ducc0 NUFFT plan.

    Parameters
    ----------
    uvw_m : ndarray, shape (nrow, 3), metres
    freq_hz : ndarray, shape (nchan,)
    n : int
        Image side N; lag images are 2N×2N, the plan grid (2N+2)².
    pixel_scale_rad : float
    epsilon : float
        ducc0 accuracy.
    nthreads : int
    """

    def __init__(self, uvw_m, freq_hz, *, n, pixel_scale_rad, epsilon, nthreads=1):
        import ducc0.nufft

        freq_hz = np.asarray(freq_hz, float)
        self.n, self.nrow, self.nchan = int(n), uvw_m.shape[0], len(freq_hz)
        self.m = 2 * self.n + 2  # plan grid: lags -(N+1) .. N
        scale = 2.0 * np.pi * pixel_scale_rad * freq_hz / SPEED_OF_LIGHT
        coord = np.empty((self.nrow, self.nchan, 2))
        coord[..., 0] = uvw_m[:, 1:2] * scale
        coord[..., 1] = uvw_m[:, 0:1] * -scale
        self._plan = ducc0.nufft.plan(nu2u=True, coord=coord.reshape(-1, 2),
                                      grid_shape=(self.m, self.m), epsilon=epsilon,
                                      nthreads=nthreads)

    # -- helpers ------------------------------------------------------------------------
    def _grid(self, values) -> np.ndarray:
        pts = np.ascontiguousarray(np.asarray(values, np.complex128).reshape(-1))
        return self._plan.nu2u(forward=False, points=pts)

    def _crop(self, img, size) -> np.ndarray:
        c = self.m // 2  # lag 0
        return np.ascontiguousarray(img[c - size // 2:c + size // 2, c - size // 2:c + size // 2])

    def _even_part(self, img) -> np.ndarray:
        # img[j] at lag j - m/2; lag -d sits at index m - j (mod m): reflect through lag 0
        refl = np.roll(img[::-1, ::-1], 1, axis=(0, 1))
        return 0.5 * (img + refl)

    # -- public -------------------------------------------------------------------------
    def image(self, vis, weights, *, size=None) -> np.ndarray:
        """``Re Σ w V e^{iφ}`` (not normalised), shape (size, size), default N."""
        img = self._grid(np.asarray(weights) * np.asarray(vis)).real
        return self._crop(img, self.n if size is None else size)

    def psf_pair(self, weights_a, weights_b) -> tuple[np.ndarray, np.ndarray]:
        """Unnormalised PSFs of two real weightings on the 2N×2N lag grid (peak at [N, N])."""
        t = self._grid(np.asarray(weights_a) + 1j * np.asarray(weights_b))
        a = self._even_part(t.real)
        b = self._even_part(t.imag)
        return self._crop(a, 2 * self.n), self._crop(b, 2 * self.n)

    def predict(self, model) -> np.ndarray:
        """Visibilities ``Σ M e^{-iφ}`` of an N×N model, shape (nrow, nchan), complex128."""
        model = np.asarray(model)
        g = np.zeros((self.m, self.m), np.complex128)
        c, h = self.m // 2, self.n // 2
        g[c - h:c + h, c - h:c + h] = model
        return self._plan.u2nu(forward=True, grid=g).reshape(self.nrow, self.nchan)
