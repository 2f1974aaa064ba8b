"""A field's visibilities prepared once for lensfit: samples sorted by cell, the residual.

:class:`FieldSamples` assigns every usable sample of a pointing to lensfit's nested
half-plane cells (the rule of :func:`~.cells.reduce_visibilities`), sorts the samples by
cell and sums the cells' geometry once.  A source's facet is then one sequential pass
(:meth:`FieldSamples.cells`) and the field's residual -- data minus every current source
model -- is changed one model at a time (:meth:`FieldSamples.swap`).  Phases come from
per-antenna tables when the UVW allow it (:mod:`~.field_kernels`).  Memory: 41 bytes per
usable sample (1.85M: 76 MB; 12 fewer without antenna tables, where 24 more hold the uvw),
no copy per source.  The
residual is single precision (as a Measurement Set's DATA; its rounding is 1e-7 of the
noise of a visibility), the sums double.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ...constants import ARCSEC_TO_RAD, SPEED_OF_LIGHT
from ...errors import ConfigError, DataError
from .cells import Cells, cell_centres, pixel_window, shear_quadratic_form

__all__ = ["SourceModel", "FieldSamples", "ANTENNA_TOL_M"]

#: Largest ``|X[ant2] - X[ant1] - UVW|`` (metres) for the per-antenna phase tables: a phase
#: error below ``2π 1e-6 m / λ |l|`` ≤ 3e-7 rad at 21 cm within 0.6° of the centre.
ANTENNA_TOL_M = 1e-6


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
_EMPTY_TABLE = np.zeros(1, np.complex64)


@dataclasses.dataclass(eq=False)
class FieldSamples:
    """The usable samples of a pointing, sorted by lensfit cell (:meth:`build`).

    Attributes
    ----------
    ptr : ndarray, shape (ncell + 1,), int64
        Samples of cell k are ``ptr[k]:ptr[k+1]``.
    resid : ndarray, shape (nsamp,), complex64, Jy
        Data minus every model swapped in so far.
    wt, u, v : ndarray, shape (nsamp,), float32
        ``1/σ²`` (Jy⁻²) and raw uv (wavelengths).
    uvw : ndarray, shape (nsamp, 3) or (0, 3), float64
        Raw uvw (wavelengths) for the phases without antenna tables.
    fold : ndarray, shape (nsamp,), bool
    ia, ib : ndarray, shape (nsamp,), int32
        Entries of the sample's two antennas in a phase table (:meth:`table`).
    antenna_m : ndarray or None, shape (ntime, nant, 3)
        Antenna vectors (None: phases per sample).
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
    u: np.ndarray
    v: np.ndarray
    uvw: np.ndarray
    fold: np.ndarray
    ia: np.ndarray
    ib: np.ndarray
    antenna_m: np.ndarray | None
    freq_hz: np.ndarray
    template: Cells
    pixel_rad: float
    tmp: np.ndarray | None = None

    @property
    def n_samples(self) -> int:
        return self.resid.shape[0]

    @classmethod
    def build(cls, vis, method, pixel_rad: float | None = None) -> FieldSamples:
        """Sort the usable samples of ``vis`` into ``method``'s cells.

        Parameters
        ----------
        vis : Visibilities
            ``uvw_m`` (nrow, 3) m, ``freq_hz`` (nchan,), ``vis`` (nrow,) or (nrow, nchan)
            Jy, ``sigma`` (nrow,) or (nrow, nchan) Jy (inf: flagged), ``ant1``/``ant2``
            and ``time_s`` (nrow,) for the antenna tables (optional).
        method : LensFit
            Its cell size ``du``, ``k_min`` and ``params.nest_eps``.
        pixel_rad : float or None
            Pixel window of the models (None: none).

        Raises
        ------
        DataError
            The arrays do not match, or no sample is usable.
        """
        uvw, freq, data, sigma = _arrays(vis)
        cell, fold, counts, grid = _assign(uvw, freq, data, sigma, method)
        order = np.flatnonzero(cell >= 0)
        if order.size == 0:
            raise DataError(f"fit_field: none of the {cell.size} visibilities is usable "
                            f"({counts[0]} flagged, {counts[1]} not finite)")
        order = order[np.argsort(cell[order], kind="stable")]
        sorted_cells = cell[order]
        del cell
        starts = np.flatnonzero(np.diff(sorted_cells, prepend=-1))  # sorted: run starts
        idx = sorted_cells[starts]
        ptr = np.append(starts, order.size).astype(np.int64)
        nchan = freq.size
        rows, chans = np.divmod(order, nchan)
        f = freq[chans] / SPEED_OF_LIGHT
        u, v, ww = uvw[rows, 0] * f, uvw[rows, 1] * f, uvw[rows, 2] * f
        wt = 1.0 / sigma.reshape(-1)[order] ** 2
        fold = np.ascontiguousarray(fold[order])
        template = _geometry(idx, ptr, wt, u, v, fold, grid, pixel_rad, method)
        template = dataclasses.replace(template, n_used=int(order.size),
                                       n_flagged=int(counts[0]), n_nonfinite=int(counts[1]))
        antenna_m, ia, ib = _antenna_tables(vis, uvw, rows, chans)
        del rows, chans
        uvw_s = np.zeros((0, 3)) if antenna_m is not None else np.stack([u, v, ww], 1)
        f32 = np.float32
        return cls(ptr=ptr, resid=data.reshape(-1)[order].astype(np.complex64),
                   wt=wt.astype(f32), u=u.astype(f32), v=v.astype(f32), uvw=uvw_s, fold=fold,
                   ia=ia, ib=ib, antenna_m=antenna_m, freq_hz=freq, template=template,
                   pixel_rad=0.0 if pixel_rad is None else float(pixel_rad))

    def table(self, direction) -> np.ndarray:
        """``exp(2πi/λ X·s)`` per (channel, time, antenna), flattened; s = ``direction``."""
        if self.antenna_m is None:
            return _EMPTY_TABLE
        ph = self.antenna_m @ np.asarray(direction, float)  # (ntime, nant), metres
        k = 2.0 * math.pi * self.freq_hz / SPEED_OF_LIGHT
        return np.exp(1j * (k[:, None, None] * ph[None])).astype(np.complex64).reshape(-1)

    def cells(self, l0: float, m0: float, own: SourceModel | None) -> Cells:
        """The facet of a source at ``(l0, m0)``: residual plus ``own`` (its model), reduced.

        Equal to :func:`~.cells.reduce_visibilities` of the residual with ``own`` added,
        phase-rotated to ``(l0, m0)`` (to rounding).
        """
        from .field_kernels import grid_sorted, rotate_samples, sum_cells

        facet = np.array([l0, m0, _nm1(l0, m0)])
        own_c, own_dir, own_table = _NO_MODEL, np.zeros(4), _EMPTY_TABLE
        if own is not None:
            own_c = own.coefficients()
            rel = own.direction() - facet
            centred = not np.any(rel)
            own_dir = np.append(rel, 1.0 if centred else 0.0)
            own_table = _EMPTY_TABLE if centred else self.table(rel)
        out = np.empty((self.ptr.size - 1, 3))
        table = self.table(facet)
        if self.antenna_m is not None and self.pixel_rad == 0.0:  # vectorised kernels
            if self.tmp is None:
                self.tmp = np.empty((3, self.n_samples), np.float32)
            rotate_samples(self.resid, self.wt, self.u, self.v, self.fold, self.ia, self.ib,
                           table, own_c, own_table, own is None or bool(own_dir[3]),
                           self.tmp)
            sum_cells(self.ptr, self.tmp, out)
        else:
            grid_sorted(self.ptr, self.resid, self.wt, self.u, self.v, self.uvw, self.fold,
                        self.ia, self.ib, self.antenna_m is not None, table,
                        float(facet[0]), float(facet[1]), float(facet[2]), own_c, own_table,
                        own_dir, self.pixel_rad, out)
        w = self.template.w
        d = (out[:, 0] + 1j * out[:, 1]) / w
        scatter = float(np.sum(out[:, 2] - w * (d.real**2 + d.imag**2)))
        return dataclasses.replace(self.template, data=d, scatter=scatter, l0=float(l0),
                                   m0=float(m0))

    def swap(self, old: SourceModel | None, new: SourceModel | None) -> None:
        """``resid += old - new`` (either may be None)."""
        from .field_kernels import add_model_table, swap_model, swap_models_table

        if self.antenna_m is not None and self.pixel_rad == 0.0 and old is not None \
                and new is not None:  # vectorised, one pass
            swap_models_table(self.resid, self.u, self.v, self.ia, self.ib,
                              old.coefficients(), self.table(old.direction()),
                              new.coefficients(), self.table(new.direction()))
            return
        if self.antenna_m is not None and self.pixel_rad == 0.0:  # vectorised kernel
            for m, sign in ((old, 1.0), (new, -1.0)):
                if m is not None:
                    add_model_table(self.resid, self.u, self.v, self.ia, self.ib,
                                    m.coefficients(), self.table(m.direction()), sign)
            return

        def parts(m):
            if m is None:
                return _NO_MODEL, _EMPTY_TABLE, np.zeros(3)
            return m.coefficients(), self.table(m.direction()), m.direction()

        oc, ot, od = parts(old)
        nc, nt, nd = parts(new)
        swap_model(self.resid, self.u, self.v, self.uvw, self.ia, self.ib,
                   self.antenna_m is not None, oc, ot, od, nc, nt, nd, self.pixel_rad)


def _arrays(vis):
    """``uvw (nrow, 3), freq (nchan,), data (nrow, nchan) complex128, σ (nrow, nchan)``."""
    uvw = np.ascontiguousarray(vis.uvw_m, dtype=np.float64)
    freq = np.ascontiguousarray(vis.freq_hz, dtype=np.float64).reshape(-1)
    data = np.asarray(vis.vis)
    data = np.ascontiguousarray(data[:, None] if data.ndim == 1 else data, np.complex128)
    sigma = np.asarray(vis.sigma, dtype=np.float64)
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


def _antenna_tables(vis, uvw, rows, chans):
    """Antenna vectors and table indices, or ``(None, empty, empty)`` when the UVW are not
    differences of antenna vectors (or antennas and times are unknown)."""
    from .field_kernels import antenna_vectors

    none = (None, np.zeros(0, np.int32), np.zeros(0, np.int32))
    ant1, ant2, time = (getattr(vis, k, None) for k in ("ant1", "ant2", "time_s"))
    if ant1 is None or ant2 is None or time is None:
        return none
    used = np.zeros(uvw.shape[0], np.bool_)
    used[rows] = True
    used = np.flatnonzero(used)
    a1 = np.asarray(ant1)[used].astype(np.int64)
    a2 = np.asarray(ant2)[used].astype(np.int64)
    if a1.size == 0 or min(a1.min(), a2.min()) < 0:
        return none
    times, tidx = np.unique(np.asarray(time, float)[used], return_inverse=True)
    nant = int(max(a1.max(), a2.max())) + 1
    xa = np.empty((times.size, nant, 3))
    if not antenna_vectors(uvw[used], a1, a2, tidx.astype(np.int64), times.size, nant,
                           ANTENNA_TOL_M, xa):
        return none
    full = np.zeros(uvw.shape[0], np.int64)
    full[used] = tidx
    base = (chans * times.size + full[rows]) * nant
    ia = (base + np.asarray(ant1)[rows]).astype(np.int32)
    ib = (base + np.asarray(ant2)[rows]).astype(np.int32)
    return xa, ia, ib
