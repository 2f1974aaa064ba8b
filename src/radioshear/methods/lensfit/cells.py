"""Data reduction: visibilities to nested half-plane uv cells (RadioLensfit's faceting).

All samples are phase-rotated to the source, folded to the half plane and averaged into
cells whose side shrinks towards the origin; per cell the weighted mean, its variance, the
centroid and the covariance of the samples about it (``docs/methods.md``, lensfit).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ...constants import SPEED_OF_LIGHT
from ...errors import ConfigError
from .params import DEFAULT_PARAMS, LensfitParams

__all__ = ["Cells", "CellLayout", "cell_centres", "reduce_visibilities", "reduce_with_layout",
           "pixel_window", "shear_quadratic_form"]



@dataclasses.dataclass(frozen=True, eq=False)
class Cells:
    """Visibilities reduced to a half-plane uv grid (:func:`reduce_visibilities`).

    Attributes
    ----------
    u, v : ndarray, shape (ncell,)
        Weighted centroids of the samples in each cell, wavelengths (``v ≥ 0``).
    cuu, cuv, cvv : ndarray, shape (ncell,)
        Weighted covariance of the samples about the centroid, wavelengths².
    w : ndarray, shape (ncell,)
        ``Σ 1/σ²``, Jy⁻²: the cell mean has variance ``1/w`` on each of Re and Im.
    data : ndarray, shape (ncell,), complex128
        Weighted mean visibility (phase-rotated to ``(l0, m0)``), Jy.
    pw : ndarray, shape (ncell,)
        Pixel-window factor of the model (ones without one).
    du : float
        Cell side, wavelengths.
    aptr : ndarray, shape (ncell + 1,), int64
        Alias terms of cell k are ``aptr[k]:aptr[k+1]`` of ``au, av, apw``: the model
        repeated at the centroid shifted by a multiple of ``1/Δ`` (the pixel grid's
        aliases), times its pixel window there.
    au, av, apw : ndarray, shape (nalias,)
    scatter : float
        ``Σ_samples w |d - d̄_cell|²``: the constant that makes the cell χ² the raw one.
    l0, m0 : float
        Direction cosines the samples were rotated to.
    n_used, n_flagged, n_nonfinite : int
        Samples gridded, skipped as flagged (σ = inf or ≤ 0), skipped as non-finite.
    """

    u: np.ndarray
    v: np.ndarray
    cuu: np.ndarray
    cuv: np.ndarray
    cvv: np.ndarray
    w: np.ndarray
    data: np.ndarray
    pw: np.ndarray
    du: float
    aptr: np.ndarray
    au: np.ndarray
    av: np.ndarray
    apw: np.ndarray
    scatter: float
    l0: float
    m0: float
    n_used: int
    n_flagged: int
    n_nonfinite: int

    @property
    def n_cells(self) -> int:
        return self.u.shape[0]

    def arrays(self):
        """``(u, v, cuu, cuv, cvv, pw, w)`` contiguous float64, for the kernels."""
        return self.u, self.v, self.cuu, self.cuv, self.cvv, self.pw, self.w

    def alias_arrays(self):
        """``(aptr, au, av, apw)`` for the kernels."""
        return self.aptr, self.au, self.av, self.apw

    def rotated(self, x_rad: float, y_rad: float) -> np.ndarray:
        """Cell data with the phase of a source at ``(x, y)`` (West, North) removed."""
        psi = 2.0 * np.pi * (self.u * x_rad - self.v * y_rad)
        return self.data * np.exp(-1j * psi)

    def subset(self, cells: np.ndarray, aliases: np.ndarray) -> Cells:
        """A copy with the cells and alias entries where the masks are True.

        Parameters
        ----------
        cells : ndarray, shape (ncell,), bool
        aliases : ndarray, shape (nalias,), bool
            Entries of dropped cells are dropped whatever their mask says.
        """
        owner = np.repeat(np.arange(self.n_cells), np.diff(self.aptr))
        aliases = aliases & cells[owner]
        aptr = np.zeros(int(cells.sum()) + 1, np.int64)
        aptr[1:] = np.cumsum(np.bincount(owner[aliases], minlength=self.n_cells)[cells])
        c = np.ascontiguousarray
        return dataclasses.replace(
            self, u=c(self.u[cells]), v=c(self.v[cells]), cuu=c(self.cuu[cells]),
            cuv=c(self.cuv[cells]), cvv=c(self.cvv[cells]), w=c(self.w[cells]),
            data=c(self.data[cells]), pw=c(self.pw[cells]), aptr=aptr,
            au=c(self.au[aliases]), av=c(self.av[aliases]), apw=c(self.apw[aliases]))

    def pruned(self, params, ln_alpha_min: float, budget: float) -> Cells:
        """Drop the cells and alias terms that carry least signal of a source near ``params``.

        Terms ``I0 P f(k)`` (at ``ln_alpha_min``, the smallest scale length -- the widest
        model in k -- that will be evaluated, and the ML g) are dropped, smallest first,
        while the dropped ``Σ W (I0 term)²`` -- the χ² they could change -- stays below
        ``budget`` (cells and aliases share it).  A dropped cell takes its alias terms.
        """
        a, b, c = shear_quadratic_form(params[2], params[3])
        t = (2 * np.pi * math.exp(ln_alpha_min)) ** 2
        owner = np.repeat(np.arange(self.n_cells), np.diff(self.aptr))
        main = params[0] * self.pw / (1.0 + t * (a * self.u**2 + b * self.v**2
                                                 + c * self.u * self.v)) ** 1.5
        alias = params[0] * self.apw / (1.0 + t * (a * self.au**2 + b * self.av**2
                                                   + c * self.au * self.av)) ** 1.5
        # a cell's own term and the total of its aliases bound what dropping it changes
        tot = np.abs(main) + np.bincount(owner, np.abs(alias), minlength=self.n_cells)
        chi = np.concatenate([self.w * tot**2, self.w[owner] * alias**2])
        order = np.argsort(chi)
        drop = np.zeros(chi.size, bool)
        drop[order[np.cumsum(chi[order]) < budget]] = True
        return self.subset(~drop[:self.n_cells], ~drop[self.n_cells:])


def shear_quadratic_form(g1, g2):
    """Coefficients of ``|S(g) k|² = a u² + b v² + c u v`` (``S`` GalSim's shear matrix).

    Parameters
    ----------
    g1, g2 : float or ndarray
        Reduced shear, ``|g| < 1``.

    Returns
    -------
    a, b, c : float or ndarray
        ``((1 + g1)² + g2²) / (1 - |g|²)``, ``((1 - g1)² + g2²) / (1 - |g|²)``,
        ``-4 g2 / (1 - |g|²)`` (:mod:`~radioshear.methods.lensfit.kernels`).
    """
    n = 1.0 - g1 * g1 - g2 * g2
    return ((1 + g1) ** 2 + g2 * g2) / n, ((1 - g1) ** 2 + g2 * g2) / n, -4.0 * g2 / n


def pixel_window(u, v, pixel_rad, *, params: LensfitParams = DEFAULT_PARAMS):
    """Per-cell factor ``P`` and alias terms ``(aptr, au, av, apw)`` of the model.

    A pixel image's visibilities are ``Σ_n F(k + n/Δ) P(k + n/Δ)``, ``P(u, v) =
    sinc(u Δ) sinc(v Δ)``.  Kept are the main term and, where ``|u| Δ`` exceeds
    ``params.alias_min_udelta``, the pair ``n = (±1, 0)``
    (near the origin the two nearly cancel: both or neither), likewise ``(0, ±1)`` for
    ``|v| Δ``, and ``(±1, ±1)`` where both do.  For an hlr = 0.2″ exponential on the 8 h
    track this leaves χ² = 3e-4 against the full alias sum (1.8e-2 without aliases).

    Parameters
    ----------
    u, v : ndarray, shape (ncell,)
        Cell centroids, wavelengths.
    pixel_rad : float or None
        Pixel scale Δ, radians (None: no window, ones and no aliases).
    params : LensfitParams

    Returns
    -------
    pw : ndarray, shape (ncell,)
    aptr : ndarray, shape (ncell + 1,), int64
    au, av, apw : ndarray, shape (nalias,)
        As :class:`Cells`.
    """
    n = u.shape[0]
    if pixel_rad is None:
        return np.ones_like(u), np.zeros(n + 1, np.int64), np.zeros(0), np.zeros(0), \
            np.zeros(0)
    pw = np.sinc(u * pixel_rad) * np.sinc(v * pixel_rad)
    bu = np.abs(u * pixel_rad) > params.alias_min_udelta
    bv = np.abs(v * pixel_rad) > params.alias_min_udelta
    shifts = [(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1) if i or j]
    use = np.stack([(bu if i else True) & (bv if j else True) for i, j in shifts], 1)
    aptr = np.zeros(n + 1, np.int64)
    aptr[1:] = np.cumsum(use.sum(axis=1))
    k, e = np.nonzero(use)
    sh = np.array(shifts, float)
    au = u[k] + sh[e, 0] / pixel_rad
    av = v[k] + sh[e, 1] / pixel_rad
    apw = np.sinc(au * pixel_rad) * np.sinc(av * pixel_rad)
    return pw, aptr, au, av, apw


@dataclasses.dataclass(frozen=True)
class CellLayout:
    """Where :func:`reduce_visibilities` put its cells: the dense nested grid's shape
    (``du0, eps, nlev, n0, n1``, as :func:`~.kernels.grid_half_plane`) and ``index``, the
    dense index of every cell (shape (ncell,), int64, in the order of :class:`Cells`)."""

    du0: float
    eps: float
    nlev: int
    n0: int
    n1: int
    index: np.ndarray

    @property
    def dense_size(self) -> int:
        """Rows of the dense grid (every level)."""
        return (self.n0 + 1) * (2 * self.n0 + 1) \
            + (self.nlev - 1) * (self.n1 + 1) * (2 * self.n1 + 1)

    def dense_to_cell(self) -> np.ndarray:
        """Shape (dense_size,), int64: the cell of each dense row, -1 where none."""
        out = np.full(self.dense_size, -1, np.int64)
        out[self.index] = np.arange(self.index.size)
        return out


def cell_centres(idx: np.ndarray, du: float, n0: int, n1: int):
    """Centres ``(iu du_j, iv du_j)`` (wavelengths) of the cells at dense indices ``idx``
    of the nested grid (:func:`~.kernels.grid_half_plane`'s layout: level 0 of half-width
    ``n0``, then levels of half-width ``n1``, each ``[iv, iu + n]`` row-major).

    Returns
    -------
    cu, cv : ndarray, shape idx.shape, float64
    """
    size0 = (n0 + 1) * (2 * n0 + 1)
    size1 = (n1 + 1) * (2 * n1 + 1)
    lev = np.where(idx < size0, 0, 1 + (idx - size0) // size1)
    local = np.where(idx < size0, idx, (idx - size0) % size1)
    n = np.where(lev == 0, n0, n1)
    iv = local // (2 * n + 1)
    iu = local % (2 * n + 1) - n
    dul = du / 2.0**lev
    return iu * dul, iv * dul


def reduce_visibilities(vis, *, du: float, l0: float = 0.0, m0: float = 0.0,
                        pixel_rad: float | None = None, k_min: float = 1e3,
                        params: LensfitParams = DEFAULT_PARAMS) -> Cells:
    """Average visibilities into nested half-plane uv cells.

    Per cell: the inverse-variance weighted mean ``d̄``, its variance ``1 / Σ σ⁻²`` on
    each of Re and Im, the weighted centroid ``k̄`` and the weighted covariance ``C`` of
    the samples about it.  Cells are ``du`` on long baselines and nested nearer the origin
    (side ``≤ params.nest_eps |k|_∞``, :func:`~.kernels.grid_half_plane`).

    Parameters
    ----------
    vis : Visibilities
        ``uvw_m`` (nrow, 3) m, ``freq_hz`` (nchan,), ``vis`` (nrow, nchan) Jy, ``sigma``
        (nrow,) or (nrow, nchan) Jy on each of Re and Im (inf: flagged).
    du : float
        Cell side on long baselines (``1 / facet``), wavelengths.
    l0, m0 : float
        Direction cosines (l East, m North) to phase-rotate to before gridding.
    pixel_rad : float or None
        Pixel scale of the pixel window of the model (None: no window).
    k_min : float
        The refinement stops at cells of side ``nest_eps k_min``, wavelengths.
    params : LensfitParams
        ``nest_eps`` and, with a pixel window, ``alias_min_udelta``.

    Returns
    -------
    Cells
    """
    return reduce_with_layout(vis, du=du, l0=l0, m0=m0, pixel_rad=pixel_rad, k_min=k_min,
                              params=params)[0]


def reduce_with_layout(vis, *, du: float, l0: float = 0.0, m0: float = 0.0,
                       pixel_rad: float | None = None, k_min: float = 1e3,
                       params: LensfitParams = DEFAULT_PARAMS) -> tuple[Cells, CellLayout]:
    """:func:`reduce_visibilities`, and the :class:`CellLayout` of its cells."""
    from .kernels import grid_half_plane, max_abs_uv

    if not (np.isfinite(du) and du > 0):
        raise ConfigError("lensfit.facet_arcsec", du, "a positive cell size")
    uvw = np.ascontiguousarray(vis.uvw_m, dtype=np.float64)
    freq = np.ascontiguousarray(vis.freq_hz, dtype=np.float64)
    data = np.asarray(vis.vis)
    if data.ndim == 1:
        data = data[:, None]
    if data.dtype != np.complex128:
        data = data.astype(np.complex128)
    sigma = np.asarray(vis.sigma, dtype=np.float64)
    sigma = np.broadcast_to(sigma[:, None] if sigma.ndim == 1 else sigma, data.shape)
    eps = params.nest_eps
    kmax = max_abs_uv(uvw) * float(np.max(freq)) / SPEED_OF_LIGHT if freq.size else 0.0
    n0 = int(math.ceil(kmax / du)) + 1
    n1 = int(math.ceil(2.0 / eps)) + 1
    nlev = 1 + max(int(math.ceil(math.log2(du / (eps * k_min)))), 0)
    size0 = (n0 + 1) * (2 * n0 + 1)
    size1 = (n1 + 1) * (2 * n1 + 1)
    acc = np.zeros((size0 + (nlev - 1) * size1, 9))
    rotate = bool(l0 != 0.0 or m0 != 0.0)
    nm1 = math.sqrt(max(1.0 - l0 * l0 - m0 * m0, 0.0)) - 1.0
    n_used, n_flag, n_bad, _n_out = grid_half_plane(
        uvw, freq, data, sigma, float(du), float(eps), nlev, n0, n1, float(l0), float(m0),
        nm1, rotate, acc)
    idx = np.flatnonzero(acc[:, 0] > 0)
    a = acc[idx].T
    cu, cv = cell_centres(idx, du, n0, n1)
    w = a[0]
    mu = a[4] / w
    mv = a[5] / w
    u = cu + mu
    v = cv + mv
    cuu = np.maximum(a[6] / w - mu * mu, 0.0)
    cvv = np.maximum(a[7] / w - mv * mv, 0.0)
    cuv = a[8] / w - mu * mv
    d = (a[1] + 1j * a[2]) / w
    scatter = float(np.sum(a[3] - w * (d.real**2 + d.imag**2)))
    c = np.ascontiguousarray
    pw, aptr, au, av, apw = pixel_window(u, v, pixel_rad, params=params)
    cells = Cells(u=c(u), v=c(v), cuu=c(cuu), cuv=c(cuv), cvv=c(cvv), w=c(w), data=c(d),
                  pw=c(pw), du=float(du), aptr=aptr, au=c(au), av=c(av), apw=c(apw),
                  scatter=scatter, l0=float(l0), m0=float(m0), n_used=int(n_used),
                  n_flagged=int(n_flag), n_nonfinite=int(n_bad))
    return cells, CellLayout(du0=float(du), eps=float(eps), nlev=int(nlev), n0=int(n0),
                             n1=int(n1), index=idx.astype(np.int64))
