"""A field's visibilities prepared once for lensfit: samples sorted by cell, the residual.

:class:`FieldSamples` assigns every usable sample of a pointing to lensfit's nested
half-plane cells (the rule of :func:`~.cells.reduce_visibilities`), orders the cells by
the distance of their centre from the uv origin, sorts the samples by cell and sums the
cells' geometry once.  A source's facet is then one sequential pass over a prefix of the
samples (:meth:`FieldSamples.cells`) and the field's residual -- data minus every current
source model -- is changed one model at a time (:meth:`FieldSamples.swap`), each model on
the prefix that holds its signal.

The prefixes (:meth:`FieldSamples.signal_cells`): an exponential's visibilities fall as
``|k|^-3``, so the outer cells carry almost none of a source's signal.  A model's prefix
is the fewest inner cells whose complement holds ``Σ W (I0 f̄(k))² ≤`` :data:`CELL_BUDGET`
(χ² units) at its scale length divided by a margin; what is left out changes the
likelihood surface by less than that, as the posterior's pruning
(:meth:`~.cells.Cells.pruned`).  For 50 RadioLensfit2-like sources (scale lengths
1.2-3.1″) the prefixes hold 20-55 % of the cells and 85-95 % of the samples.

Memory: 33 bytes per usable sample (1.85M: 61 MB), plus 12 of work space; no copy per
source.  The residual is single precision (as a Measurement Set's DATA; its rounding is
1e-7 of the noise of a visibility), uvw fixed-point (:mod:`~.field_facets`),
the sums double.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ...constants import ARCSEC_TO_RAD, SPEED_OF_LIGHT
from ...errors import ConfigError, DataError
from .cells import Cells, cell_centres, pixel_window, shear_quadratic_form

__all__ = ["SourceModel", "FieldSamples", "CELL_BUDGET"]

#: χ² a model may leave outside its cells (:meth:`FieldSamples.signal_cells`): the
#: posterior's ``prune_chi2_budget`` default (1e-3), against a source's ``Σ W f̄²`` = SNR²
#: (≥ 100 for a source worth fitting): a Fisher information lost below 1e-5.
CELL_BUDGET = 1e-3


@dataclasses.dataclass(frozen=True)
class SourceModel:
    """An exponential source model in the field (:func:`~.kernels.predict_rows`'s model).

    Attributes
    ----------
    flux_jy : float
    ln_alpha : float
        ``ln(α / rad)``, α the exponential scale length.
    g1, g2 : float
        Reduced shear (:mod:`radioshear.conventions`).
    l_rad, m_rad : float
        Direction cosines of its centre (l East, m North).
    """

    flux_jy: float
    ln_alpha: float
    g1: float
    g2: float
    l_rad: float
    m_rad: float

    @classmethod
    def round(cls, flux_jy: float, scale_arcsec: float, l_rad: float, m_rad: float):
        """A round model of flux ``flux_jy`` and scale length ``scale_arcsec``."""
        return cls(float(flux_jy), math.log(scale_arcsec * ARCSEC_TO_RAD), 0.0, 0.0,
                   float(l_rad), float(m_rad))

    def coefficients(self) -> np.ndarray:
        """``(flux, t = (2π α)², a, b, c)`` of the kernels, shape (5,)."""
        a, b, c = shear_quadratic_form(self.g1, self.g2)
        return np.array([self.flux_jy, (2.0 * math.pi * math.exp(self.ln_alpha)) ** 2,
                         a, b, c])

    def direction(self) -> np.ndarray:
        """``(l, m, n - 1)``, shape (3,)."""
        return np.array([self.l_rad, self.m_rad, _nm1(self.l_rad, self.m_rad)])


def _nm1(l_rad: float, m_rad: float) -> float:
    return math.sqrt(max(1.0 - l_rad * l_rad - m_rad * m_rad, 0.0)) - 1.0


_NO_MODEL = np.zeros(5)


@dataclasses.dataclass(eq=False)
class FieldSamples:
    """The usable samples of a pointing, sorted by lensfit cell (:meth:`build`).

    Attributes
    ----------
    ptr : ndarray, shape (ncell + 1,), int64
        Samples of cell k are ``ptr[k]:ptr[k+1]``; cells by distance from the uv origin.
    resid : ndarray, shape (nsamp,), complex64, Jy
        Data minus every model swapped in so far.
    wt : ndarray, shape (nsamp,), float32
        ``1/σ²``, Jy⁻².
    iuvw : ndarray, shape (3, nsamp), int32
        Raw uvw in steps of ``q`` (:mod:`~.field_facets`).
    q : ndarray, shape (3,), float64
        Wavelengths per step of u, v, w.
    fold : ndarray, shape (nsamp,), bool
    freq_hz : ndarray, shape (nchan,)
    template : Cells
        The cells' geometry (data zero).
    pixel_rad : float
        Pixel window of the models (0: none).
    tmp : ndarray or None, shape (3, nsamp), float32
        Work space of :meth:`cells` (allocated on first use).
    """

    ptr: np.ndarray
    resid: np.ndarray
    wt: np.ndarray
    iuvw: np.ndarray
    q: np.ndarray
    fold: np.ndarray
    freq_hz: np.ndarray
    template: Cells
    pixel_rad: float
    tmp: np.ndarray | None = None
    _counts: dict = dataclasses.field(default_factory=dict, repr=False)

    @property
    def n_samples(self) -> int:
        return self.resid.shape[0]

    @property
    def n_cells(self) -> int:
        return self.ptr.size - 1

    @classmethod
    def build(cls, vis, method, pixel_rad: float | None = None) -> FieldSamples:
        """Sort the usable samples of ``vis`` into ``method``'s cells.

        Parameters
        ----------
        vis : Visibilities
            ``uvw_m`` (nrow, 3) m, ``freq_hz`` (nchan,), ``vis`` (nrow,) or (nrow, nchan)
            Jy, ``sigma`` (nrow,) or (nrow, nchan) Jy (inf: flagged).
        method : LensFit
            Its cell size ``du``, ``k_min`` and ``params.nest_eps``.
        pixel_rad : float or None
            Pixel window of the models (None: none).

        Raises
        ------
        DataError
            The arrays do not match, or no sample is usable.
        """
        from .field_kernels import counting_order, gather_samples, max_abs_finite

        uvw, freq, data, sigma = _arrays(vis)
        cell, fold, counts, grid = _assign(uvw, freq, data, sigma, method)
        du, n0, n1 = grid
        per_dense = np.bincount(cell[cell >= 0], minlength=1)
        idx = np.flatnonzero(per_dense)  # the dense indices of the occupied cells
        if idx.size == 0:
            raise DataError(f"fit_field: none of the {cell.size} visibilities is usable "
                            f"({counts[0]} flagged, {counts[1]} not finite)")
        cu, cv = cell_centres(idx, du, n0, n1)
        rank = np.argsort(np.hypot(cu, cv), kind="stable")  # inner cells first
        idx = idx[rank]
        new_id = np.full(per_dense.size, -1, np.int64)
        new_id[idx] = np.arange(idx.size)
        key = np.where(cell >= 0, new_id[np.maximum(cell, 0)], -1)
        del cell
        pos, ptr = counting_order(key, idx.size)
        del key
        q = _fixed_steps(max_abs_finite(uvw), freq)
        n = int(ptr[-1])
        u, v, wt = np.empty(n), np.empty(n), np.empty(n)
        iuvw, resid = np.empty((3, n), np.int32), np.empty(n, np.complex64)
        fold_s = np.empty(n, np.bool_)
        gather_samples(pos, uvw, freq / SPEED_OF_LIGHT, data, sigma, fold, q, u, v, wt,
                       iuvw, resid, fold_s)
        del pos
        template = _geometry(idx, ptr, wt, u, v, fold_s, grid, pixel_rad, method)
        template = dataclasses.replace(template, n_used=int(n), n_flagged=int(counts[0]),
                                       n_nonfinite=int(counts[1]))
        return cls(ptr=ptr, resid=resid, wt=wt.astype(np.float32), iuvw=iuvw, q=q,
                   fold=fold_s, freq_hz=freq, template=template,
                   pixel_rad=0.0 if pixel_rad is None else float(pixel_rad))

    def signal_cells(self, model: SourceModel | None, alpha_margin: float = 1.0) -> int:
        """Cells that hold ``model``'s signal: the fewest inner cells whose complement has
        ``Σ W (I0 pw f̄(k))² ≤`` :data:`CELL_BUDGET`, ``f̄`` at the scale length divided
        by ``alpha_margin`` (≥ 1; cell centroids, alias terms included).  All cells for
        None or a model that is not finite."""
        if model is None:
            return self.n_cells
        key = (model.flux_jy, model.ln_alpha, model.g1, model.g2, float(alpha_margin))
        if not math.isfinite(sum(key)):
            return self.n_cells
        hit = self._counts.get(key)
        if hit is None:
            hit = _signal_cells(self.template, model, alpha_margin)
            if len(self._counts) > 4096:
                self._counts.clear()
            self._counts[key] = hit
        return hit

    def cells(self, l0: float, m0: float, own: SourceModel | None,
              n_cell: int | None = None) -> Cells:
        """The facet of a source at ``(l0, m0)``: residual plus ``own`` (its model), reduced
        on the first ``n_cell`` cells (None: all).

        Equal to :func:`~.cells.reduce_visibilities` of the residual with ``own`` added,
        phase-rotated to ``(l0, m0)`` (to rounding), on those cells.  ``scatter`` is the
        within-cell scatter of those cells plus ``Σ w |resid|²`` of the samples left out
        (their χ² without a model), so ``χ² + scatter`` stays the raw χ² of every sample.
        """
        from .field_facets import grid_sorted, rotate_samples, sum_cells
        from .field_kernels import energy_tail

        k = self.n_cells if n_cell is None else int(min(max(n_cell, 1), self.n_cells))
        n = int(self.ptr[k])
        facet = np.array([l0, m0, _nm1(l0, m0)])
        own_c, own_dir, n_own = _NO_MODEL, None, 0
        if own is not None:
            own_c = own.coefficients()
            rel = own.direction() - facet
            own_dir = None if not np.any(rel) else rel * self.q
            n_own = int(self.ptr[self.signal_cells(own)])
        facet = facet * self.q
        out = np.empty((k, 3))
        if self.pixel_rad == 0.0:  # vectorised kernels
            if self.tmp is None:
                self.tmp = np.empty((3, self.n_samples), np.float32)
            rotate_samples(self.resid, self.wt, self.iuvw, self.q, self.fold, facet,
                           own_c, own_dir, n_own, n, self.tmp)
            sum_cells(self.ptr, k, self.tmp, out)
        else:
            grid_sorted(self.ptr, k, self.resid, self.wt, self.iuvw, self.q, self.fold,
                        facet, own_c, np.zeros(3) if own_dir is None else own_dir, n_own,
                        self.pixel_rad, out)
        tpl = _prefix(self.template, k)
        w = tpl.w
        d = (out[:, 0] + 1j * out[:, 1]) / w
        scatter = float(np.sum(out[:, 2] - w * (d.real**2 + d.imag**2)))
        if n < self.n_samples:
            scatter += energy_tail(self.resid, self.wt, n)
        return dataclasses.replace(tpl, data=d, scatter=scatter, l0=float(l0), m0=float(m0))

    def swap(self, old: SourceModel | None, new: SourceModel | None) -> None:
        """``resid += old - new`` (either may be None), each on its :meth:`signal_cells`."""
        self.add([m for m in (old, new) if m is not None],
                 [1.0 if m is old else -1.0 for m in (old, new) if m is not None])

    def add(self, models, signs) -> None:
        """``resid += Σ sign_j models_j``, each on its :meth:`signal_cells`, in one pass."""
        from .field_facets import add_models, swap_model

        if not models:
            return
        coef = np.array([m.coefficients() for m in models])
        coef[:, 0] *= np.asarray(signs, float)
        dirs = np.array([m.direction() for m in models]) * self.q
        counts = np.array([self.ptr[self.signal_cells(m)] for m in models], np.int64)
        if self.pixel_rad == 0.0:
            add_models(self.resid, self.iuvw, self.q, coef, dirs, counts)
        else:
            swap_model(self.resid, self.iuvw, self.q, coef, dirs, counts, self.pixel_rad)


#: Steps of the fixed-point uvw per largest |coordinate|: 2^30 (a factor 2 from int32's).
_FIXED_STEPS = 2.0**30


def _fixed_steps(largest_m, freq) -> np.ndarray:
    """``q`` (3,): wavelengths per step of the fixed-point u, v, w -- the largest finite
    ``|coordinate|`` (``largest_m``, metres, per axis) at the highest frequency over
    :data:`_FIXED_STEPS`."""
    big = np.asarray(largest_m, float) * float(np.max(freq)) / SPEED_OF_LIGHT
    big = np.where(np.isfinite(big) & (big > 0), big, 1.0)
    return big / _FIXED_STEPS


def _prefix(c: Cells, k: int) -> Cells:
    """The first ``k`` cells of ``c`` (views), with their alias terms."""
    if k == c.n_cells:
        return c
    na = int(c.aptr[k])
    return dataclasses.replace(c, u=c.u[:k], v=c.v[:k], cuu=c.cuu[:k], cuv=c.cuv[:k],
                               cvv=c.cvv[:k], w=c.w[:k], data=c.data[:k], pw=c.pw[:k],
                               aptr=c.aptr[:k + 1], au=c.au[:na], av=c.av[:na],
                               apw=c.apw[:na])


def _signal_cells(c: Cells, model: SourceModel, alpha_margin: float) -> int:
    """:meth:`FieldSamples.signal_cells` on the template ``c``."""
    from .field_kernels import signal_count

    a, b, cc = shear_quadratic_form(model.g1, model.g2)
    t = (2.0 * math.pi * math.exp(model.ln_alpha) / max(alpha_margin, 1.0)) ** 2
    return signal_count(c.u, c.v, c.w, c.pw, c.aptr, c.au, c.av, c.apw, model.flux_jy, t,
                        a, b, cc, CELL_BUDGET)


def _arrays(vis):
    """``uvw (nrow, 3), freq (nchan,), data (nrow, nchan), σ (nrow, nchan)``: complex64 and
    float32 kept as they are (a Measurement Set's precision), anything else as complex128
    and float64."""
    uvw = np.ascontiguousarray(vis.uvw_m, dtype=np.float64)
    freq = np.ascontiguousarray(vis.freq_hz, dtype=np.float64).reshape(-1)
    data = np.asarray(vis.vis)
    data = np.ascontiguousarray(data[:, None] if data.ndim == 1 else data,
                                np.complex64 if data.dtype == np.complex64 else np.complex128)
    sigma = np.asarray(vis.sigma)
    sigma = sigma.astype(np.float32 if sigma.dtype == np.float32 else np.float64, copy=False)
    sigma = sigma[:, None] if sigma.ndim == 1 else sigma
    if uvw.ndim != 2 or uvw.shape[1] != 3 or data.shape != (uvw.shape[0], freq.size) \
            or sigma.shape[0] != uvw.shape[0] or sigma.shape[1] not in (1, freq.size):
        raise DataError(f"fit_field: visibilities of shape {data.shape}, uvw {uvw.shape}, "
                        f"sigma {sigma.shape} and {freq.size} channel(s) do not match")
    return uvw, freq, data, np.ascontiguousarray(np.broadcast_to(sigma, data.shape))


def _assign(uvw, freq, data, sigma, method):
    """Dense cell index and fold per sample, (n_flagged, n_nonfinite), the grid's sizes."""
    from .field_kernels import assign_cells
    from .kernels import max_abs_uv

    du, eps = float(method.du), float(method.params.nest_eps)
    if not (np.isfinite(du) and du > 0):
        raise ConfigError("lensfit.facet_arcsec", du, "a positive cell size")
    kmax = max_abs_uv(uvw) * float(np.max(freq)) / SPEED_OF_LIGHT if freq.size else 0.0
    n0 = int(math.ceil(kmax / du)) + 1
    n1 = int(math.ceil(2.0 / eps)) + 1
    nlev = 1 + max(int(math.ceil(math.log2(du / (eps * method.k_min)))), 0)
    cell = np.empty(data.size, np.int64)
    fold = np.empty(data.size, np.bool_)
    n_flag, n_bad, _n_out = assign_cells(uvw, freq, data, sigma, du, eps, nlev, n0, n1,
                                         cell, fold)
    return cell, fold, (n_flag, n_bad), (du, n0, n1)


def _geometry(idx, ptr, wt, u, v, fold, grid, pixel_rad, method) -> Cells:
    """The cells' weights, centroids and covariances (as reduce_visibilities)."""
    from .field_kernels import cell_geometry

    du, n0, n1 = grid
    cu, cv = cell_centres(idx, du, n0, n1)
    a = np.empty((idx.size, 6))
    cell_geometry(ptr, wt, u, v, fold, cu, cv, a)
    w = a[:, 0]
    mu, mv = a[:, 1] / w, a[:, 2] / w
    uc, vc = cu + mu, cv + mv
    c = np.ascontiguousarray
    pw, aptr, au, av, apw = pixel_window(uc, vc, pixel_rad, params=method.params)
    return Cells(u=c(uc), v=c(vc), cuu=c(np.maximum(a[:, 3] / w - mu * mu, 0.0)),
                 cuv=c(a[:, 5] / w - mu * mv), cvv=c(np.maximum(a[:, 4] / w - mv * mv, 0.0)),
                 w=c(w), data=np.zeros(idx.size, np.complex128), pw=c(pw), du=float(du),
                 aptr=aptr, au=c(au), av=c(av), apw=c(apw), scatter=0.0, l0=0.0, m0=0.0,
                 n_used=0, n_flagged=0, n_nonfinite=0)
