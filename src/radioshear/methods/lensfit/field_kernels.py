r"""Compiled kernels of the field path that prepare a pointing (:mod:`~.field_samples`).

A field's samples are assigned to lensfit's nested half-plane cells once
(:func:`assign_cells`, the cell rule of :func:`~.kernels.grid_half_plane` exactly),
sorted by cell (:func:`counting_order`, :func:`gather_samples`: uvw stored as fixed-point
integers, :mod:`~.field_facets`), and the geometry of the cells (weights, centroids,
covariances) is summed once (:func:`cell_geometry`).  :func:`signal_count` finds the
cells that hold a model's signal, :func:`energy_tail` the χ² of the samples a facet
leaves out.  The per-source passes (a facet's sums, the models in the residual) are
:mod:`~.field_facets`; the joint normal equations of a group of sources on one facet
are :func:`group_normal_equations`; the radial basis of a bright source's profile
(:mod:`~.field_profiles`) is :func:`profile_values`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .kernels import _abc, _term, _value

__all__ = ["assign_cells", "cell_geometry", "energy_tail", "counting_order",
           "signal_count", "gather_samples", "max_abs_finite", "group_normal_equations",
           "profile_values"]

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
def energy_tail(resid, wt, start):
    """``Σ_{s ≥ start} w |resid|²`` in double precision (the χ² of samples left out)."""
    acc = 0.0
    for s in range(start, resid.shape[0]):
        r = resid[s]
        acc += wt[s] * (np.float64(r.real) ** 2 + np.float64(r.imag) ** 2)
    return acc


@numba.njit(cache=True, nogil=True)
def counting_order(key, n_key):
    """Stable counting sort of the samples by ``key`` (``-1``: left out).

    Parameters
    ----------
    key : ndarray, shape (nsamp,), int64
        Cell of each sample in ``[0, n_key)``, or -1.
    n_key : int

    Returns
    -------
    pos : ndarray, shape (nsamp,), int64
        Place of each sample in the sorted order (by key, ties in index order); -1 for
        the left out.
    ptr : ndarray, shape (n_key + 1,), int64
        Samples of key k are places ``ptr[k]:ptr[k+1]``.
    """
    ptr = np.zeros(n_key + 1, np.int64)
    for i in range(key.shape[0]):
        if key[i] >= 0:
            ptr[key[i] + 1] += 1
    for k in range(n_key):
        ptr[k + 1] += ptr[k]
    fill = ptr[:-1].copy()
    pos = np.empty(key.shape[0], np.int64)
    for i in range(key.shape[0]):
        k = key[i]
        if k >= 0:
            pos[i] = fill[k]
            fill[k] += 1
        else:
            pos[i] = -1
    return pos, ptr


@numba.njit(cache=True, nogil=True)
def max_abs_finite(uvw_m):
    """Largest finite ``|uvw|`` of each axis, shape (3,)."""
    out = np.zeros(3)
    for i in range(uvw_m.shape[0]):
        for d in range(3):
            x = abs(uvw_m[i, d])
            if x - x == 0.0 and x > out[d]:
                out[d] = x
    return out


@numba.njit(cache=True, nogil=True)
def signal_count(u, v, w, pw, aptr, au, av, apw, flux, t, a, b, c, budget):
    """The fewest leading cells whose complement holds ``Σ W (|I0 pw f(k)| + Σ_alias |…|)²
    ≤ budget`` (at least 1): :meth:`~.field_samples.FieldSamples.signal_cells`.

    Parameters
    ----------
    u, v, w, pw, aptr, au, av, apw : ndarray
        The cells (:class:`~.cells.Cells`, their order).
    flux, t, a, b, c : float
        ``I0`` (Jy), ``(2π α)²`` and :func:`~.cells.shear_quadratic_form` of the model.
    budget : float
        χ² units.
    """
    tail = 0.0
    for k in range(u.shape[0] - 1, -1, -1):
        r = 1.0 / (1.0 + t * (a * u[k] * u[k] + b * v[k] * v[k] + c * u[k] * v[k]))
        tot = abs(flux * pw[k] * r * math.sqrt(r))
        for e in range(aptr[k], aptr[k + 1]):
            r = 1.0 / (1.0 + t * (a * au[e] * au[e] + b * av[e] * av[e] + c * au[e] * av[e]))
            tot += abs(flux * apw[e] * r * math.sqrt(r))
        tail += w[k] * tot * tot
        if tail > budget:
            return k + 1
    return 1


@numba.njit(cache=True, nogil=True)
def gather_samples(pos, uvw_m, inv_lambda, vis, sigma, fold, q, u, v, wt, iuvw, resid,
                   fold_out):
    """The samples in cell order (a pass over the rows, each kept sample written to its
    place): uv (wavelengths), ``1/σ²``, fixed-point uvw, data, fold.

    Parameters
    ----------
    pos : ndarray, shape (nrow * nchan,), int64
        Place of sample ``row * nchan + channel`` (:func:`counting_order`; -1: left out).
    uvw_m : ndarray, shape (nrow, 3), metres
    inv_lambda : ndarray, shape (nchan,)
        ``ν / c``, per metre.
    vis, sigma : ndarray, shape (nrow, nchan)
    fold : ndarray, shape (nrow * nchan,), bool
    q : ndarray, shape (3,)
        Wavelengths per fixed-point step (module docstring).
    u, v, wt : ndarray, shape (nsamp,), float64, out
    iuvw : ndarray, shape (3, nsamp), int32, out
        ``round(uvw / q)``.
    resid : ndarray, shape (nsamp,), complex64, out
    fold_out : ndarray, shape (nsamp,), bool, out
    """
    nchan = inv_lambda.shape[0]
    for i in range(uvw_m.shape[0]):
        for ch in range(nchan):
            j = i * nchan + ch
            s = pos[j]
            if s < 0:
                continue
            f = inv_lambda[ch]
            uu = uvw_m[i, 0] * f
            vv = uvw_m[i, 1] * f
            ww = uvw_m[i, 2] * f
            u[s] = uu
            v[s] = vv
            iuvw[0, s] = np.int32(round(uu / q[0]))
            iuvw[1, s] = np.int32(round(vv / q[1]))
            iuvw[2, s] = np.int32(round(ww / q[2]))
            sg = np.float64(sigma[i, ch])
            wt[s] = 1.0 / (sg * sg)
            resid[s] = vis[i, ch]
            fold_out[s] = fold[j]


@numba.njit(cache=True, nogil=True, fastmath=True)
def group_normal_equations(u, v, cuu, cuv, cvv, pw, w, dre, dim, aptr, au, av, apw, params,
                           jtj, jtr):
    """χ², Gauss-Newton matrix and gradient of several sources fitted jointly on one facet.

    The model is the sum over the members of :func:`~.kernels.lm_normal_equations`'
    model, ``m = Σ_j I0_j s_j(α_j, g_j) exp(2πi (u x_j - v y_j))`` (``s`` the cell model
    with the within-cell covariance terms and alias entries), residual ``r = d - m``.

    Parameters
    ----------
    u, v, cuu, cuv, cvv, pw, w, dre, dim, aptr, au, av, apw : ndarray
        The facet's cells, as :func:`~.kernels.lm_normal_equations`.
    params : ndarray, shape (nmem, 6)
        Per member ``I0`` (Jy), ``ln α`` (rad), ``g1``, ``g2``, ``x``, ``y`` (radians,
        West and North of the facet centre).
    jtj : ndarray, shape (6 nmem, 6 nmem), out
        ``Re Σ w J_a* J_b`` (member-major: parameter ``p`` of member ``j`` is ``6 j + p``).
    jtr : ndarray, shape (6 nmem,), out
        ``Re Σ w J_a* r``.

    Returns
    -------
    chi2 : float
        ``Σ w |d - m|²`` over the cells.
    """
    nm = params.shape[0]
    npar = 6 * nm
    coef = np.empty((nm, 10))
    for j in range(nm):
        nn = 1.0 - params[j, 2] * params[j, 2] - params[j, 3] * params[j, 3]
        g1 = params[j, 2]
        g2 = params[j, 3]
        a = ((1.0 + g1) * (1.0 + g1) + g2 * g2) / nn
        b = ((1.0 - g1) * (1.0 - g1) + g2 * g2) / nn
        c = -4.0 * g2 / nn
        coef[j, 0] = a
        coef[j, 1] = b
        coef[j, 2] = c
        coef[j, 3] = (2.0 * (1.0 + g1) + 2.0 * g1 * a) / nn
        coef[j, 4] = 2.0 * g2 * (1.0 + a) / nn
        coef[j, 5] = (-2.0 * (1.0 - g1) + 2.0 * g1 * b) / nn
        coef[j, 6] = 2.0 * g2 * (1.0 + b) / nn
        coef[j, 7] = 2.0 * g1 * c / nn
        coef[j, 8] = -4.0 / nn + 2.0 * g2 * c / nn
        e = 2.0 * math.pi * math.exp(params[j, 1])
        coef[j, 9] = e * e
    for p in range(npar):
        jtr[p] = 0.0
        for q in range(npar):
            jtj[p, q] = 0.0
    jre = np.empty(npar)
    jim = np.empty(npar)
    chi2 = 0.0
    for k in range(u.shape[0]):
        mre = 0.0
        mim = 0.0
        for j in range(nm):
            a, b, c, t = coef[j, 0], coef[j, 1], coef[j, 2], coef[j, 9]
            s, s_t, s_a, s_b, s_c = _term(u[k], v[k], cuu[k], cuv[k], cvv[k], pw[k], a, b, c, t)
            for e in range(aptr[k], aptr[k + 1]):
                s2, s2_t, s2_a, s2_b, s2_c = _term(au[e], av[e], cuu[k], cuv[k],
                                                         cvv[k], apw[e], a, b, c, t)
                s += s2
                s_t += s2_t
                s_a += s2_a
                s_b += s2_b
                s_c += s2_c
            i0 = params[j, 0]
            psi = 2.0 * math.pi * (u[k] * params[j, 4] - v[k] * params[j, 5])
            cs = math.cos(psi)
            sn = math.sin(psi)
            mre += i0 * s * cs
            mim += i0 * s * sn
            real = (s, i0 * 2.0 * t * s_t,
                    i0 * (s_a * coef[j, 3] + s_b * coef[j, 5] + s_c * coef[j, 7]),
                    i0 * (s_a * coef[j, 4] + s_b * coef[j, 6] + s_c * coef[j, 8]))
            for p in range(4):
                jre[6 * j + p] = real[p] * cs
                jim[6 * j + p] = real[p] * sn
            # d/dx of i0 s e^{iψ} = i 2π u i0 s e^{iψ}; d/dy = -i 2π v i0 s e^{iψ}
            gx = 2.0 * math.pi * u[k] * i0 * s
            gy = -2.0 * math.pi * v[k] * i0 * s
            jre[6 * j + 4] = -gx * sn
            jim[6 * j + 4] = gx * cs
            jre[6 * j + 5] = -gy * sn
            jim[6 * j + 5] = gy * cs
        rre = dre[k] - mre
        rim = dim[k] - mim
        wk = w[k]
        chi2 += wk * (rre * rre + rim * rim)
        for p in range(npar):
            jtr[p] += wk * (jre[p] * rre + jim[p] * rim)
            for q in range(p, npar):
                jtj[p, q] += wk * (jre[p] * jre[q] + jim[p] * jim[q])
    for p in range(npar):
        for q in range(p):
            jtj[p, q] = jtj[q, p]
    return chi2



@numba.njit(cache=True, nogil=True)
def profile_values(u, v, cuu, cuv, cvv, pw, aptr, au, av, apw, g1, g2, t, out):
    """Cell models ``P f̄(k)`` of unit-flux exponentials at the facet centre, one per
    scale length (the model of :func:`~.kernels.node_sums`, alias terms included).

    Parameters
    ----------
    u, v, cuu, cuv, cvv, pw, aptr, au, av, apw : ndarray
        The cells (:class:`~.cells.Cells`).
    g1, g2 : float
        Reduced shear of every profile.
    t : ndarray, shape (nt,)
        ``(2π α)²`` of each profile, rad².
    out : ndarray, shape (ncell, nt), out
    """
    a, b, c, _a1, _a2, _b1, _b2, _c1, _c2 = _abc(g1, g2)
    for k in range(u.shape[0]):
        for j in range(t.shape[0]):
            s = _value(u[k], v[k], cuu[k], cuv[k], cvv[k], pw[k], a, b, c, t[j])
            for e in range(aptr[k], aptr[k + 1]):
                s += _value(au[e], av[e], cuu[k], cuv[k], cvv[k], apw[e], a, b, c, t[j])
            out[k, j] = s
