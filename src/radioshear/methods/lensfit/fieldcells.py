r"""The fast visibility path: lensfit's cells of a pointing built once, models summed in.

lensfit only ever sees visibilities averaged into its cells (:mod:`.cells`).  In a shear
field every galaxy sits at the phase centre of the same pointing, so the cell layout, the
weights, centroids and moments of the samples in each cell are the same for all of them:
:class:`FieldCells` computes them once per pointing.  Per galaxy it then needs

the model's cell means
    The exact cell mean of a pixel image's visibilities is
    ``V̄_c = Σ_i w_i V(k_i) / W_c``, ``V(k) = Σ_x I(x) e^{-2πi k·x}`` (``x = (l, m)``).
    With ``k_i = k̄_c + δ_i`` and ``e^{-2πi δ·x} = Σ_n (-2πi δ·x)^n / n!``,

    .. math::
        \bar V_c = \sum_{n=0}^{p} \frac{(-2πi)^n}{n!} \sum_{a+b=n} \binom{n}{a}
                   μ^{(c)}_{ab}\, G_{ab}(\bar k_c),\qquad
        G_{ab}(k) = \sum_x I(x)\, l^a m^b e^{-2πi k·x},

    ``μ_ab`` the weighted central moments ``⟨δu^a δv^b⟩`` of the cell's samples (``μ_1 =
    0`` at the centroid).  ``G_ab`` at the ~5,000 centroids is one type-2 NUFFT of the image
    times a monomial (ducc0).  The series is truncated after order ``order`` (default
    :data:`DEFAULT_ORDER` = 4).  Against the exact reduction of the predicted
    visibilities, the χ² of the truncation error was at most 3e-7 (order 2), 6e-8 (3)
    and 4e-9 (4) for six galaxies of the default population at SNR 110-185 (8 h track);
    relative to SNR², 2e-10, 8e-11 and 2.5e-12 for an extreme one (hlr 1.2″, |g| = 0.6).
    An estimate moves by at most ``sqrt(χ²)`` of its σ: ≤ 2.4e-4 σ at order 4 for that
    galaxy at SNR 150.  ``tests/test_lensfit_fieldcells.py`` checks the bounds and the
    noise-free estimates against the full path; ``benchmarks/bench_fastpath.py`` measures
    the estimates on a population sample.
the noise per cell
    The weighted mean of Gaussian noise is Gaussian with variance ``1 / W_c`` on each of Re
    and Im, independent between cells: drawn exactly, one complex number per cell, instead
    of 1,853,376.  The within-cell scatter ``Σ_i w_i |n_i - n̄_c|²`` (a diagnostic, in
    ``chi2_per_dof``) is a χ² with ``2 (N - N_cells)`` degrees of freedom: one draw.
the SNR
    ``Σ_i w_i |V_i|² = Σ_c W_c (|V̄_c|² + ⟨|V - V̄_c|²⟩_c)``; the within-cell power is
    left out, so the fast path's SNR is low by 1.6-2.1e-5 of itself (measured).

What the full path does differently: nothing in the data model (the same rendered image,
the same cells, the same noise law), but the noise is a different random draw, so
estimates agree with the full path statistically, and noise-free ones to the truncation.
A source fitted off centre is re-gridded as in the full path (the monomials taken about
the new centre, the cell noise rotated by the centroid's phase); the w-term of that
rotation (< 1e-6 rad for offsets below 1″) is left out.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from math import comb, factorial

import numba
import numpy as np

from ...constants import SPEED_OF_LIGHT
from ...errors import ConfigError
from .cells import Cells, reduce_with_layout
from .kernels import _levels, _locate
from .params import DEFAULT_PARAMS, LensfitParams

log = logging.getLogger(__name__)

__all__ = ["FieldCells", "CellNoise", "ORDER", "DEFAULT_ORDER", "MOMENT_TERMS"]

#: Highest order of the within-cell expansion that :class:`FieldCells` can use.
ORDER = 4
#: The order used unless told otherwise (module docstring: the χ² the truncation leaves).
DEFAULT_ORDER = 4
#: ``(a, b)`` of the central moments ``⟨δu^a δv^b⟩`` stored, orders 2 to :data:`ORDER`.
MOMENT_TERMS = tuple((a, n - a) for n in range(2, ORDER + 1) for a in range(n, -1, -1))
#: ducc0 NUFFT accuracy of the ``G_ab`` (relative L2).
NUFFT_EPSILON = 1e-8


@dataclasses.dataclass(frozen=True)
class CellNoise:
    """One noise realisation of a pointing's cells (:meth:`FieldCells.draw_noise`).

    Attributes
    ----------
    values : ndarray, shape (ncell,), complex128, Jy
        The weighted mean of the visibility noise in each cell.
    scatter : float
        ``Σ_i w_i |n_i - n̄_c|²`` over all samples (dimensionless).
    """

    values: np.ndarray
    scatter: float


@numba.njit(cache=True, nogil=True)
def _moments(uvw_m, freq_hz, sigma, du0, eps, nlev, n0, n1, cell_of, cu, cv, out):
    """Accumulate ``Σ w δu^a δv^b`` (:data:`MOMENT_TERMS` order) per cell into ``out``.

    The samples are placed as :func:`~.kernels.grid_half_plane` places them (the same
    validity test on σ and uv, the same levels and fold); ``δ`` is the offset from the
    cell's centroid ``(cu, cv)``.  Returns the number of samples used.
    """
    _, inv, offs, ns = _levels(du0, nlev, n0, n1)
    thr0 = du0 / eps
    n_used = 0
    for c in range(freq_hz.shape[0]):
        f = freq_hz[c] / SPEED_OF_LIGHT
        for i in range(uvw_m.shape[0]):
            s = sigma[i, c]
            u = uvw_m[i, 0] * f
            v = uvw_m[i, 1] * f
            if not (s > 0.0 and s < np.inf and u - u == 0.0 and v - v == 0.0):
                continue
            k, fold, _lev, _iu, _iv = _locate(u, v, thr0, nlev, inv, offs, ns)
            if k < 0:
                continue
            j = cell_of[k]
            if fold:
                u = -u
                v = -v
            w = 1.0 / (s * s)
            x = u - cu[j]
            y = v - cv[j]
            x2, y2 = x * x, y * y
            o = out[j]
            o[0] += w * x2
            o[1] += w * x * y
            o[2] += w * y2
            o[3] += w * x2 * x
            o[4] += w * x2 * y
            o[5] += w * x * y2
            o[6] += w * y2 * y
            o[7] += w * x2 * x2
            o[8] += w * x2 * x * y
            o[9] += w * x2 * y2
            o[10] += w * x * y2 * y
            o[11] += w * y2 * y2
            n_used += 1
    return n_used


def _monomial(lc, mc, a, b) -> np.ndarray:
    """``l^a m^b`` on the image grid (``l`` along columns, ``m`` along rows)."""
    return mc[:, None] ** b * lc[None, :] ** a


class FieldCells:
    """lensfit's cells of one pointing, for sources at (or near) its phase centre.

    Parameters
    ----------
    uvw_m : ndarray, shape (nrow, 3), float64, metres
    freq_hz : ndarray, shape (nchan,)
    sigma : ndarray, shape (nrow,) or (nrow, nchan), Jy
        Noise on each of Re and Im (inf: flagged).
    du, k_min : float
        The method's cell side and refinement limit, wavelengths
        (:meth:`~radioshear.methods.lensfit.LensFit.reduce`).
    pixel_scale_rad : float
        Pixel scale of the sky models, radians (also the model's pixel window).
    image_size : int
        Side N of the sky models, pixels (phase centre at ``[N//2, N//2]``).
    order : {0, 2, 3, 4}
        Highest order of the within-cell expansion (module docstring).
    params : LensfitParams

    Attributes
    ----------
    template : Cells
        The cells with zero data: centroids, covariances, weights, pixel window, aliases.
    moments : ndarray, shape (ncell, len(MOMENT_TERMS)), float64
        Weighted central moments ``⟨δu^a δv^b⟩``, wavelengths^(a+b).
    """

    def __init__(self, uvw_m, freq_hz, sigma, *, du: float, k_min: float,
                 pixel_scale_rad: float, image_size: int, order: int = DEFAULT_ORDER,
                 params: LensfitParams = DEFAULT_PARAMS):
        import types

        if order not in (0, 2, 3, 4):
            raise ConfigError("order", order, "0, 2, 3 or 4 (the within-cell expansion)")
        self.order = int(order)

        if not (isinstance(image_size, int) and image_size >= 2):
            raise ConfigError("image_size", image_size, "an integer >= 2")
        if not (math.isfinite(pixel_scale_rad) and pixel_scale_rad > 0):
            raise ConfigError("pixel_scale_rad", pixel_scale_rad, "a positive pixel scale")
        uvw = np.ascontiguousarray(uvw_m, dtype=np.float64)
        freq = np.ascontiguousarray(freq_hz, dtype=np.float64)
        sig = np.asarray(sigma, dtype=np.float64)
        sig = np.broadcast_to(sig[:, None] if sig.ndim == 1 else sig,
                              (uvw.shape[0], freq.size))
        zeros = np.zeros((uvw.shape[0], freq.size), np.complex128)
        vis = types.SimpleNamespace(uvw_m=uvw, freq_hz=freq, vis=zeros, sigma=sig)
        self.template, layout = reduce_with_layout(
            vis, du=du, pixel_rad=pixel_scale_rad, k_min=k_min, params=params)
        del zeros, vis
        t = self.template
        mom = np.zeros((t.n_cells, len(MOMENT_TERMS)))
        n = _moments(uvw, freq, sig, layout.du0, layout.eps, layout.nlev, layout.n0,
                     layout.n1, layout.dense_to_cell(), t.u, t.v, mom)
        if n != t.n_used:  # the two passes must place the same samples
            raise RuntimeError(f"FieldCells: moments of {n} samples, cells of {t.n_used}")
        self.moments = mom / t.w[:, None]
        self.pixel_scale_rad = float(pixel_scale_rad)
        self.image_size = int(image_size)
        off = (np.arange(image_size) - image_size // 2) * pixel_scale_rad
        self._l, self._m = -off, off  # l = -x (x West along the column index), m = y
        self._plan = None
        # the centred monomials, once per pointing (re-grids compute their own)
        self._centred = {t: _monomial(self._l, self._m, *t) for t in MOMENT_TERMS}

    @property
    def n_cells(self) -> int:
        return self.template.n_cells

    def _nufft(self):
        import ducc0

        if self._plan is None:
            t = self.template
            d = self.pixel_scale_rad
            # V(u, v) = Σ I exp(-2πi(-u x + v y)): axis 0 is y (coefficient v Δ), axis 1 is
            # x (coefficient -u Δ), offsets from the pixel N//2 (ducc0's centred order);
            # every centroid twice, at +k and -k, to take two real images per transform
            coord = np.stack([t.v * d, -t.u * d], axis=1)
            self._plan = ducc0.nufft.plan(nu2u=False, coord=np.concatenate([coord, -coord]),
                                          grid_shape=(self.image_size,) * 2,
                                          epsilon=NUFFT_EPSILON, nthreads=1,
                                          periodicity=1.0)
        return self._plan

    def transforms(self, image: np.ndarray, terms, *, l0: float = 0.0, m0: float = 0.0):
        """``G_ab(k̄_c)`` of ``image`` for each ``(a, b)`` in ``terms`` (monomials of
        ``(l - l0, m - m0)``; with an offset the phase of ``(l0, m0)`` is removed, as the
        full path's phase rotation does).

        Two real images ``A, B`` go through one NUFFT as ``A + iB``, evaluated at ``±k̄``:
        ``F_A(k) = (Z(k) + Z(-k)*) / 2``, ``F_B(k) = (Z(k) - Z(-k)*) / 2i`` (~2/3 of the
        time of two transforms).

        Returns
        -------
        dict of (a, b) -> ndarray, shape (ncell,), complex128
        """
        img = np.asarray(image, dtype=np.float64)
        if img.shape != (self.image_size,) * 2:
            raise ConfigError("image", img.shape, f"shape ({self.image_size}, "
                              f"{self.image_size}) (the pointing's sky-model grid)")
        plan = self._nufft()
        n = self.n_cells
        lc, mc = self._l - l0, self._m - m0

        def weighted(t):  # img · l^a m^b
            if not any(t):
                return img
            mono = self._centred.get(t) if not (l0 or m0) else None
            return img * (_monomial(lc, mc, *t) if mono is None else mono)

        terms = list(terms)
        out = {}
        for i in range(0, len(terms), 2):
            pair = terms[i:i + 2]
            grid = np.empty(img.shape, np.complex128)
            grid.real = weighted(pair[0])
            grid.imag = weighted(pair[1]) if len(pair) == 2 else 0.0
            z = plan.u2nu(grid=grid, forward=True, verbosity=0)
            zp, zm = z[:n], z[n:].conj()
            out[pair[0]] = 0.5 * (zp + zm)
            if len(pair) == 2:
                out[pair[1]] = -0.5j * (zp - zm)
        if l0 or m0:
            t = self.template
            ph = np.exp(2j * np.pi * (t.u * l0 + t.v * m0))
            out = {k: v * ph for k, v in out.items()}
        return out

    def model(self, image: np.ndarray, *, l0: float = 0.0, m0: float = 0.0) -> np.ndarray:
        """The cell means of ``image``'s visibilities (module docstring).

        Parameters
        ----------
        image : ndarray, shape (N, N), float64, Jy/pixel
        l0, m0 : float
            Direction cosines the samples are phase-rotated to (0: the phase centre).

        Returns
        -------
        ndarray, shape (ncell,), complex128, Jy
        """
        terms = [t for t in MOMENT_TERMS if sum(t) <= self.order]
        g = self.transforms(image, [(0, 0)] + terms, l0=l0, m0=m0)
        mean = g[(0, 0)].copy()
        for j, (a, b) in enumerate(MOMENT_TERMS):
            n = a + b
            if n <= self.order:
                coef = (-2j * np.pi) ** n / factorial(n) * comb(n, a)
                mean += coef * self.moments[:, j] * g[(a, b)]
        return mean

    def draw_noise(self, rng: np.random.Generator) -> CellNoise:
        """One exact noise realisation of the cells: ``2 ncell`` normals and one χ²."""
        t = self.template
        z = rng.standard_normal((2, t.n_cells))
        sd = 1.0 / np.sqrt(t.w)
        dof = 2 * (t.n_used - t.n_cells)
        scatter = float(rng.chisquare(dof)) if dof > 0 else 0.0
        return CellNoise(values=(z[0] + 1j * z[1]) * sd, scatter=scatter)

    def cells(self, image: np.ndarray, noise: CellNoise | None, *, l0: float = 0.0,
              m0: float = 0.0) -> tuple[Cells, float]:
        """The :class:`Cells` of ``image`` plus ``noise`` (None: noise-free) and the
        model's visibility SNR ``sqrt(Σ|V|²/σ²)`` (``sqrt(Σ_c W_c |V̄_c|²)``: it leaves
        out the within-cell power, ~1e-8 of the total)."""
        mean = self.model(image, l0=l0, m0=m0)
        t = self.template
        snr = math.sqrt(float(np.sum(t.w * (mean.real**2 + mean.imag**2))))
        data, scatter = mean, 0.0
        if noise is not None:
            nv = noise.values
            if l0 or m0:
                nv = nv * np.exp(2j * np.pi * (t.u * l0 + t.v * m0))
            data = mean + nv
            scatter = noise.scatter
        cells = dataclasses.replace(t, data=np.ascontiguousarray(data), scatter=scatter,
                                    l0=float(l0), m0=float(m0))
        return cells, snr


class CellPath:
    """lensfit on one pointing's fast visibility path (:meth:`LensFit.fast_pointing`).

    Parameters
    ----------
    method : LensFit
    cells : FieldCells
    extras : bool
        Passed to :meth:`LensFit.fit_cells`.
    """

    def __init__(self, method, cells: FieldCells, *, extras: bool = False):
        self.method, self.field_cells, self.extras = method, cells, bool(extras)

    def draw_noise(self, rng: np.random.Generator) -> CellNoise:
        """One noise realisation of the pointing's cells."""
        return self.field_cells.draw_noise(rng)

    def measure(self, image: np.ndarray, noise: CellNoise | None):
        """Measure one sky model plus ``noise``; never raises for a bad fit.

        Returns
        -------
        result : ShapeResult
            ``seconds`` covers the model's cells and the fit.
        snr : float
            The model's visibility SNR (:meth:`FieldCells.cells`).
        """
        from ...errors import Flag
        from ..base import ShapeMethod, ShapeResult

        t0 = time.perf_counter()
        fc = self.field_cells
        cells, snr = fc.cells(image, noise)
        try:
            res = self.method.fit_cells(
                cells, t_grid=time.perf_counter() - t0, extras=self.extras,
                regrid=lambda l0, m0: fc.cells(image, noise, l0=l0, m0=m0)[0]).result
        except Exception as exc:  # noqa: BLE001 - a failed fit is a flagged row
            log.debug("lensfit fast path: fit failed: %s", exc)
            return ShapeResult.failed(Flag.MEASUREMENT_FAILED,
                                      seconds=time.perf_counter() - t0), snr
        return ShapeMethod._finish(res, time.perf_counter() - t0), snr
