r"""Compiled kernels of the field path (:mod:`~radioshear.methods.lensfit.field`).

A field's samples are assigned to lensfit's nested half-plane cells once
(:func:`assign_cells`, the cell rule of :func:`~.kernels.grid_half_plane` exactly) and
stored sorted by cell, so a source's reduction is one sequential pass that only rotates
and sums the data (:func:`rotate_samples` then :func:`sum_cells`: a long loop that
vectorises and a short one, three times faster than one loop per cell; the general
:func:`grid_sorted` without antenna tables or with a pixel window); the geometry of the
cells (weights, centroids, covariances) is summed once (:func:`cell_geometry`).  The
field's residual (data minus every current model) is kept on the samples and changed one
model at a time (:func:`add_model_table`, :func:`swap_model`).

Phases
------
A row's phase towards a direction ``s = (l, m, n - 1)`` is ``2π/λ uvw·s``.  When the
UVW of every row is the difference of two antenna vectors at its time (``uvw = X[ant2, t]
- X[ant1, t]``, :func:`antenna_vectors`; so for every Measurement Set and simulation), the
phasor of a sample is ``E[ib] conj(E[ia])`` with ``E = exp(2πi/λ X·s)`` tabulated per
(channel, time, antenna): a complex product instead of a sine and a cosine.  Otherwise
(``use_table`` False) the phase is computed per sample.  Sign conventions as
:mod:`~.kernels` (the model is ``I0 f(k) exp(-2πi uvw·s)``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["assign_cells", "cell_geometry", "antenna_vectors", "grid_sorted", "swap_model",
           "add_model_table", "swap_models_table", "rotate_samples", "sum_cells"]

_TWO_PI = 2.0 * math.pi
_C_LIGHT = 299_792_458.0  # m/s, == constants.SPEED_OF_LIGHT (kept local for numba)


@numba.njit(cache=True, nogil=True)
def assign_cells(uvw_m, freq_hz, vis, sigma, du0, eps, nlev, n0, n1, cell, fold):
    """Dense cell index and fold of every sample, as :func:`~.kernels.grid_half_plane`.

    Parameters
    ----------
    uvw_m : ndarray, shape (nrow, 3), float64, metres
    freq_hz : ndarray, shape (nchan,)
    vis : ndarray, shape (nrow, nchan), complex128
    sigma : ndarray, shape (nrow, nchan), float64 (inf, 0 or negative: flagged)
    du0, eps, nlev, n0, n1 : float, float, int, int, int
        As :func:`~.kernels.grid_half_plane`.
    cell : ndarray, shape (nrow * nchan,), int64, out
        Dense index (level-major, as the accumulator of ``grid_half_plane``) of sample
        ``i * nchan + c``; -1 for a flagged, non-finite or outside sample.
    fold : ndarray, shape (nrow * nchan,), bool, out
        True where the sample is mirrored into the upper half plane.

    Returns
    -------
    n_flagged, n_nonfinite, n_outside : int
    """
    nrow = uvw_m.shape[0]
    nchan = freq_hz.shape[0]
    n_flag = 0
    n_bad = 0
    n_out = 0
    size0 = (n0 + 1) * (2 * n0 + 1)
    size1 = (n1 + 1) * (2 * n1 + 1)
    thr0 = du0 / eps
    for i in range(nrow):
        for c in range(nchan):
            f = freq_hz[c] / _C_LIGHT
            s = sigma[i, c]
            d = vis[i, c]
            u = uvw_m[i, 0] * f
            v = uvw_m[i, 1] * f
            j = i * nchan + c
            cell[j] = -1
            fold[j] = False
            if not (s > 0.0 and s < np.inf and d.real - d.real == 0.0
                    and d.imag - d.imag == 0.0 and u - u == 0.0 and v - v == 0.0):
                if math.isnan(s) or not (d.real - d.real == 0.0 and d.imag - d.imag == 0.0
                                         and u - u == 0.0 and v - v == 0.0):
                    n_bad += 1
                else:
                    n_flag += 1
                continue
            ka = max(abs(u), abs(v))
            lev = 0
            thr = thr0
            while ka < thr and lev < nlev - 1:
                thr *= 0.5
                lev += 1
            n = n0 if lev == 0 else n1
            inv = 1.0 / (du0 / 2.0**lev)
            iu = int(math.floor(u * inv + 0.5))
            iv = int(math.floor(v * inv + 0.5))
            if iv < 0 or (iv == 0 and iu < 0):
                iu = -iu
                iv = -iv
                fold[j] = True
            if iu < -n or iu > n or iv > n:
                n_out += 1
                continue
            off = 0 if lev == 0 else size0 + (lev - 1) * size1
            cell[j] = off + iv * (2 * n + 1) + iu + n
    return n_flag, n_bad, n_out


@numba.njit(cache=True, nogil=True)
def cell_geometry(ptr, wt, u, v, fold, cu, cv, out):
    """Per cell ``Σw, Σw δu, Σw δv, Σw δu², Σw δv², Σw δu δv`` (``δ`` from the centre).

    Parameters
    ----------
    ptr : ndarray, shape (ncell + 1,), int64
        Samples of cell k are ``ptr[k]:ptr[k+1]`` of the sorted arrays.
    wt, u, v : ndarray, shape (nsamp,), float64
        ``1/σ²`` (Jy⁻²) and the raw uv (wavelengths) of the sorted samples.
    fold : ndarray, shape (nsamp,), bool
    cu, cv : ndarray, shape (ncell,)
        Cell centres, wavelengths.
    out : ndarray, shape (ncell, 6), out
    """
    for k in range(ptr.shape[0] - 1):
        s0 = s1 = s2 = s3 = s4 = s5 = 0.0
        for s in range(ptr[k], ptr[k + 1]):
            w = wt[s]
            uu = -u[s] if fold[s] else u[s]
            vv = -v[s] if fold[s] else v[s]
            du_ = uu - cu[k]
            dv_ = vv - cv[k]
            s0 += w
            s1 += w * du_
            s2 += w * dv_
            s3 += w * du_ * du_
            s4 += w * dv_ * dv_
            s5 += w * du_ * dv_
        out[k, 0] = s0
        out[k, 1] = s1
        out[k, 2] = s2
        out[k, 3] = s3
        out[k, 4] = s4
        out[k, 5] = s5


@numba.njit(cache=True, nogil=True)
def antenna_vectors(uvw_m, ant1, ant2, tidx, ntime, nant, tol_m, xa):
    """Antenna vectors ``X[t, a]`` with ``uvw = X[t, ant2] - X[t, ant1]`` on every row.

    At each time the first row's ``ant1`` is the origin; vectors spread along the rows
    (repeated sweeps) until every antenna seen at that time has one.

    Parameters
    ----------
    uvw_m : ndarray, shape (nrow, 3), metres
    ant1, ant2 : ndarray, shape (nrow,), int
    tidx : ndarray, shape (nrow,), int64
        Time index of each row in ``[0, ntime)``.
    ntime, nant : int
    tol_m : float
        Largest ``|X[ant2] - X[ant1] - uvw|`` accepted, metres.
    xa : ndarray, shape (ntime, nant, 3), out

    Returns
    -------
    bool
        True when every row is reproduced to ``tol_m``.
    """
    nrow = uvw_m.shape[0]
    known = np.zeros((ntime, nant), np.bool_)
    rooted = np.zeros(ntime, np.bool_)
    xa[:] = 0.0
    for i in range(nrow):
        t = tidx[i]
        if not rooted[t]:
            rooted[t] = True
            known[t, ant1[i]] = True
    for _sweep in range(nant + 1):
        changed = False
        missing = False
        for i in range(nrow):
            t = tidx[i]
            a = ant1[i]
            b = ant2[i]
            if known[t, a] and not known[t, b]:
                for d in range(3):
                    xa[t, b, d] = xa[t, a, d] + uvw_m[i, d]
                known[t, b] = True
                changed = True
            elif known[t, b] and not known[t, a]:
                for d in range(3):
                    xa[t, a, d] = xa[t, b, d] - uvw_m[i, d]
                known[t, a] = True
                changed = True
            elif not known[t, a]:
                missing = True
        if not missing or not changed:
            break
    for i in range(nrow):
        t = tidx[i]
        if not (known[t, ant1[i]] and known[t, ant2[i]]):
            return False
        for d in range(3):
            r = xa[t, ant2[i], d] - xa[t, ant1[i], d] - uvw_m[i, d]
            if not abs(r) <= tol_m:
                return False
    return True


@numba.njit(cache=True, nogil=True, inline="always")
def _sinc(x):
    if x == 0.0:
        return 1.0
    px = math.pi * x
    return math.sin(px) / px


@numba.njit(cache=True, nogil=True, inline="always")
def _amp(uk, vk, flux, t, a, b, c, pixel_rad):
    """``flux (1 + t (a u² + b v² + c u v))^{-3/2}`` times the pixel window when ``Δ > 0``."""
    r = 1.0 / (1.0 + t * (a * uk * uk + b * vk * vk + c * uk * vk))
    amp = flux * r * math.sqrt(r)
    if pixel_rad > 0.0:
        amp *= _sinc(uk * pixel_rad) * _sinc(vk * pixel_rad)
    return amp


@numba.njit(cache=True, nogil=True, inline="always")
def _phasor(s, use_table, table, ia, ib, uvw, l0, m0, nm1):
    """``exp(+2πi uvw·s)`` of sorted sample ``s`` (module docstring)."""
    if use_table:
        ea = table[ia[s]]
        eb = table[ib[s]]
        return (eb.real * ea.real + eb.imag * ea.imag, eb.imag * ea.real - eb.real * ea.imag)
    ph = _TWO_PI * (uvw[s, 0] * l0 + uvw[s, 1] * m0 + uvw[s, 2] * nm1)
    return math.cos(ph), math.sin(ph)


@numba.njit(cache=True, nogil=True, fastmath=True)
def grid_sorted(ptr, resid, wt, u, v, uvw, fold, ia, ib, use_table, table, l0, m0, nm1,
                own, own_table, own_dir, pixel_rad, out):
    """One source's cell sums: the residual rotated to ``(l0, m0)`` plus its own model.

    Parameters
    ----------
    ptr : ndarray, shape (ncell + 1,), int64
    resid : ndarray, shape (nsamp,), complex64, Jy
        The field's residual on the sorted samples.
    wt, u, v : ndarray, shape (nsamp,), float32
        ``1/σ²`` (Jy⁻²) and the raw uv (wavelengths), for the sums and model amplitudes.
    uvw : ndarray, shape (nsamp, 3) or (0, 3), float64
        Raw uvw (wavelengths) for the phases when not ``use_table``.
    fold : ndarray, shape (nsamp,), bool
    ia, ib : ndarray, shape (nsamp,), int32
        Indices of the sample's antennas' entries in the tables (``use_table``).
    use_table : bool
    table : ndarray, complex64
        ``exp(2πi/λ X·s)`` of the facet direction ``s = (l0, m0, nm1)`` (flattened).
    l0, m0, nm1 : float
        The facet direction (the per-sample phase when not ``use_table``).
    own : ndarray, shape (5,)
        The source's current model in the residual: ``flux`` (Jy; 0: none), ``t`` =
        ``(2π α)²``, ``a, b, c`` (:func:`~.cells.shear_quadratic_form`).
    own_table : ndarray, complex64
        Table of the direction of the model relative to the facet (``own_dir``).
    own_dir : ndarray, shape (4,)
        ``(Δl, Δm, Δ(n - 1), centred)``: with ``centred`` 1 the model sits at the facet
        centre and needs no phase.
    pixel_rad : float
        Pixel window of the models (0: none).
    out : ndarray, shape (ncell, 3), out
        ``Σ w Re d, Σ w Im d, Σ w |d|²`` of the rotated, folded data.
    """
    flux, t, a, b, c = own[0], own[1], own[2], own[3], own[4]
    centred = own_dir[3] != 0.0
    for k in range(ptr.shape[0] - 1):
        sre = sim = s2 = 0.0
        for s in range(ptr[k], ptr[k + 1]):
            pr, pi = _phasor(s, use_table, table, ia, ib, uvw, l0, m0, nm1)
            r = resid[s]
            dre = r.real * pr - r.imag * pi
            dim = r.real * pi + r.imag * pr
            if flux != 0.0:
                amp = _amp(u[s], v[s], flux, t, a, b, c, pixel_rad)
                if centred:
                    dre += amp
                else:
                    qr, qi = _phasor(s, use_table, own_table, ia, ib, uvw, own_dir[0],
                                     own_dir[1], own_dir[2])
                    dre += amp * qr
                    dim -= amp * qi
            if fold[s]:
                dim = -dim
            w = wt[s]
            sre += w * dre
            sim += w * dim
            s2 += w * (dre * dre + dim * dim)
        out[k, 0] = sre
        out[k, 1] = sim
        out[k, 2] = s2


@numba.njit(cache=True, nogil=True, fastmath=True)
def swap_model(resid, u, v, uvw, ia, ib, use_table, old, old_table, old_dir, new, new_table,
               new_dir, pixel_rad):
    """``resid += old model - new model`` on every sorted sample.

    Parameters
    ----------
    resid : ndarray, shape (nsamp,), complex64, in/out
    u, v, uvw, ia, ib, use_table : as :func:`grid_sorted`
    old, new : ndarray, shape (5,)
        ``flux, t, a, b, c`` of the two models (flux 0: none).
    old_table, new_table : ndarray, complex128
        Tables of their directions ``old_dir``, ``new_dir`` = ``(l, m, n - 1)``.
    pixel_rad : float
    """
    for s in range(resid.shape[0]):
        dre = 0.0
        dim = 0.0
        if old[0] != 0.0:
            amp = _amp(u[s], v[s], old[0], old[1], old[2], old[3], old[4], pixel_rad)
            pr, pi = _phasor(s, use_table, old_table, ia, ib, uvw, old_dir[0], old_dir[1],
                             old_dir[2])
            dre += amp * pr
            dim -= amp * pi
        if new[0] != 0.0:
            amp = _amp(u[s], v[s], new[0], new[1], new[2], new[3], new[4], pixel_rad)
            pr, pi = _phasor(s, use_table, new_table, ia, ib, uvw, new_dir[0], new_dir[1],
                             new_dir[2])
            dre -= amp * pr
            dim += amp * pi
        resid[s] = complex(resid[s].real + dre, resid[s].imag + dim)


@numba.njit(cache=True, nogil=True, inline="always")
def _f32(x):
    return np.float32(x)


@numba.njit(cache=True, nogil=True, fastmath=True, error_model="numpy")
def add_model_table(resid, u, v, ia, ib, model, table, sign):
    """``resid += sign * model`` with phases from ``table`` (no pixel window): the
    branch-free :func:`swap_model` of one model."""
    flux, t = _f32(model[0] * sign), _f32(model[1])
    a, b, c = _f32(model[2]), _f32(model[3]), _f32(model[4])
    _one = np.float32(1.0)
    for s in range(resid.shape[0]):
        ea = table[ia[s]]
        eb = table[ib[s]]
        pr = eb.real * ea.real + eb.imag * ea.imag
        pi = eb.imag * ea.real - eb.real * ea.imag
        uk = u[s]
        vk = v[s]
        q = _one / (_one + t * (a * uk * uk + b * vk * vk + c * uk * vk))
        amp = flux * q * math.sqrt(q)
        r = resid[s]
        resid[s] = complex(r.real + amp * pr, r.imag - amp * pi)


@numba.njit(cache=True, nogil=True, fastmath=True, error_model="numpy")
def rotate_samples(resid, wt, u, v, fold, ia, ib, table, own, own_table, centred, tmp):
    """Stage one of a facet's sums (:func:`sum_cells` is stage two), one long loop that
    vectorises: per sample ``w Re d``, ``w Im d``, ``w |d|²`` of the residual rotated by
    ``table`` plus the own model (``own``: flux 0 none; off centre with ``own_table``
    unless ``centred``), folded; into ``tmp`` (3, nsamp), float32."""
    flux, t = _f32(own[0]), _f32(own[1])
    a, b, c = _f32(own[2]), _f32(own[3]), _f32(own[4])
    _one = np.float32(1.0)
    for s in range(resid.shape[0]):
        i = ia[s]
        j = ib[s]
        ea = table[i]
        eb = table[j]
        pr = eb.real * ea.real + eb.imag * ea.imag
        pi = eb.imag * ea.real - eb.real * ea.imag
        r = resid[s]
        uk = u[s]
        vk = v[s]
        q = _one / (_one + t * (a * uk * uk + b * vk * vk + c * uk * vk))
        amp = flux * q * math.sqrt(q)
        dre = r.real * pr - r.imag * pi
        dim = r.real * pi + r.imag * pr
        if centred:
            dre += amp
        else:
            oa = own_table[i]
            ob = own_table[j]
            dre += amp * (ob.real * oa.real + ob.imag * oa.imag)
            dim -= amp * (ob.imag * oa.real - ob.real * oa.imag)
        dim *= _one - np.float32(2.0) * fold[s]
        w = wt[s]
        tmp[0, s] = w * dre
        tmp[1, s] = w * dim
        tmp[2, s] = w * (dre * dre + dim * dim)


@numba.njit(cache=True, nogil=True)
def sum_cells(ptr, tmp, out):
    """Stage two: ``out[k] = Σ tmp[:, ptr[k]:ptr[k+1]]`` in double precision."""
    for k in range(ptr.shape[0] - 1):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for s in range(ptr[k], ptr[k + 1]):
            s0 += tmp[0, s]
            s1 += tmp[1, s]
            s2 += tmp[2, s]
        out[k, 0] = s0
        out[k, 1] = s1
        out[k, 2] = s2


@numba.njit(cache=True, nogil=True, fastmath=True, error_model="numpy")
def swap_models_table(resid, u, v, ia, ib, old, old_table, new, new_table):
    """``resid += old - new`` in one pass (:func:`add_model_table` of both models)."""
    f0, t0 = _f32(old[0]), _f32(old[1])
    a0, b0, c0 = _f32(old[2]), _f32(old[3]), _f32(old[4])
    f1, t1 = _f32(new[0]), _f32(new[1])
    a1, b1, c1 = _f32(new[2]), _f32(new[3]), _f32(new[4])
    _one = np.float32(1.0)
    for s in range(resid.shape[0]):
        i = ia[s]
        j = ib[s]
        oa = old_table[i]
        ob = old_table[j]
        na = new_table[i]
        nb = new_table[j]
        uk = u[s]
        vk = v[s]
        uu = uk * uk
        vv = vk * vk
        uv = uk * vk
        q0 = _one / (_one + t0 * (a0 * uu + b0 * vv + c0 * uv))
        q1 = _one / (_one + t1 * (a1 * uu + b1 * vv + c1 * uv))
        amp0 = f0 * q0 * math.sqrt(q0)
        amp1 = f1 * q1 * math.sqrt(q1)
        dre = amp0 * (ob.real * oa.real + ob.imag * oa.imag) \
            - amp1 * (nb.real * na.real + nb.imag * na.imag)
        dim = amp1 * (nb.imag * na.real - nb.real * na.imag) \
            - amp0 * (ob.imag * oa.real - ob.real * oa.imag)
        r = resid[s]
        resid[s] = complex(r.real + dre, r.imag + dim)
