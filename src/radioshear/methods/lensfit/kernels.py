r"""Compiled kernels of :mod:`radioshear.methods.lensfit` (numba, ``cache=True``).

Four kernels, each one pass over its data:

:func:`grid_half_plane`
    Raw visibilities -> nested half-plane uv grids of weighted sums (``Σw``, ``Σw d``,
    ``Σw |d|²``, the weighted first and second moments of the uv offsets from the cell
    centre).  Optional phase rotation to a source position, Hermitian folding, flagged and
    non-finite samples skipped and counted.
:func:`lm_normal_equations`
    χ², ``JᵀWJ`` and ``JᵀW r`` of the six-parameter exponential model
    ``(I0, ln α, g1, g2, x, y)`` on the reduced cells (Gauss-Newton / Levenberg-Marquardt).
:func:`node_sums`
    For many ``(g, α)`` nodes at once, the sufficient statistics of the flux-marginal
    likelihood ``B = Σ W Re(d) s``, ``C = Σ W s²`` and the position Fisher moments
    ``Σ W s² (u², v², uv)``.
:func:`predict_rows`
    The exponential's visibilities on raw samples (to subtract neighbours in a field).

The cell model
--------------
With ``k = (k_x, k_y) = (-u, v)`` (x West, y North, :mod:`radioshear.conventions`) and
GalSim's shear matrix ``S(g)`` (det 1), the centred exponential of scale length α has
``f(k) = (1 + t Q)^{-3/2}``, ``t = (2π α)²``, ``Q = |S k|² = a u² + b v² + c u v`` with

.. math::
    a = \frac{(1 + g_1)^2 + g_2^2}{1 - |g|^2},\quad
    b = \frac{(1 - g_1)^2 + g_2^2}{1 - |g|^2},\quad
    c = \frac{-4 g_2}{1 - |g|^2}.

A cell holds visibilities at ``k̄ + δ`` with weighted mean offset 0 and weighted covariance
``C``; the weighted mean of the model over the cell is, to second order,

.. math::
    \bar f = F(Q) + \tfrac12\left[F''(Q)\, ∇Q^T C ∇Q + F'(Q)\, \mathrm{tr}(∇^2 Q\, C)\right],

``F(Q) = (1 + tQ)^{-3/2}``, derivatives with respect to Q, evaluated at the centroid
``k̄``; the error is of fourth order in the cell size.  ``s = P f̄ + Σ_aliases P_n f̄_n``
with ``P`` a fixed per-cell factor (the pixel window, or 1) and, for a pixelised sky, the
same at the centroid shifted by the alias vectors ``n/Δ`` (CSR arrays ``aptr, au, av,
apw``).  Everything here is in wavelengths and radians.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["grid_half_plane", "max_abs_uv", "lm_normal_equations", "node_sums",
           "predict_rows"]

_TWO_PI = 2.0 * math.pi
_C_LIGHT = 299_792_458.0  # m/s, == constants.SPEED_OF_LIGHT (kept local for numba)


@numba.njit(cache=True, nogil=True, inline="always")
def _levels(du0, nlev, n0, n1):
    """Per level: cell side, its inverse, offset of the level in the dense grid, half-width."""
    size0 = (n0 + 1) * (2 * n0 + 1)
    size1 = (n1 + 1) * (2 * n1 + 1)
    dus = np.empty(nlev)
    inv = np.empty(nlev)
    offs = np.empty(nlev, np.int64)
    ns = np.empty(nlev, np.int64)
    for j in range(nlev):
        dus[j] = du0 / 2.0**j
        inv[j] = 1.0 / dus[j]
        offs[j] = 0 if j == 0 else size0 + (j - 1) * size1
        ns[j] = n0 if j == 0 else n1
    return dus, inv, offs, ns


@numba.njit(cache=True, nogil=True, inline="always")
def _locate(u, v, thr0, nlev, inv, offs, ns):
    """The cell of a sample at ``(u, v)`` (:func:`grid_half_plane`'s rule).

    Returns ``(k, fold, lev, iu, iv)``: the dense index (-1 outside the grid), whether the
    sample is mirrored into the upper half plane (``k → -k``), its level and the cell's
    integer coordinates (after the fold).  Folding is by cell: a cell of the lower half
    plane is the mirror of one in the upper (``V(-k) = V(k)*``), so the folded grid is as
    symmetric as the full one.
    """
    ka = max(abs(u), abs(v))
    lev = 0
    thr = thr0
    while ka < thr and lev < nlev - 1:
        thr *= 0.5
        lev += 1
    n = ns[lev]
    iu = int(math.floor(u * inv[lev] + 0.5))
    iv = int(math.floor(v * inv[lev] + 0.5))
    fold = iv < 0 or (iv == 0 and iu < 0)
    if fold:
        iu = -iu
        iv = -iv
    if iu < -n or iu > n or iv > n:
        return -1, fold, lev, iu, iv
    return offs[lev] + iv * (2 * n + 1) + iu + n, fold, lev, iu, iv


@numba.njit(cache=True, nogil=True)
def grid_half_plane(uvw_m, freq_hz, vis, sigma, du0, eps, nlev, n0, n1, l0, m0, nm1, rotate,
                    acc):
    """Accumulate visibilities onto nested half-plane uv grids.

    A sample at ``k`` goes to level ``j``, the coarsest whose cell side ``du_j = du0 / 2^j``
    is at most ``eps |k|_∞`` (``j ≤ nlev - 1``): cells are ``du0`` on long baselines and
    shrink in proportion to ``|k|`` towards the origin.  Cells are centred on multiples of
    ``du_j``; a sample whose cell lies in the lower half (``iv < 0``, or ``iv = 0`` and
    ``iu < 0``) is mirrored, ``k → -k``, ``d → d*``, into the point-reflected cell (the
    Hermitian fold, done per cell so that the grid keeps the full plane's symmetry under
    90° rotations and reflections).

    Parameters
    ----------
    uvw_m : ndarray, shape (nrow, 3), float64, metres
    freq_hz : ndarray, shape (nchan,)
    vis : ndarray, shape (nrow, nchan), complex128, Jy
    sigma : ndarray, shape (nrow, nchan), float64, Jy
        σ on each of Re and Im; ``inf`` (or ``0``/negative) marks a flagged sample.
    du0 : float
        Cell side of level 0, wavelengths.
    eps : float
        Largest cell side relative to ``|k|_∞`` below level 0.
    nlev : int
        Number of levels.
    n0, n1 : int
        Level 0 has cells ``iu ∈ [-n0, n0]``, ``iv ∈ [0, n0]``; every other level
        ``[-n1, n1] x [0, n1]`` (``n1 ≥ 2/eps + 1`` holds every sample of the level).
    l0, m0, nm1 : float
        Direction cosines of the source and ``n - 1`` there; with ``rotate`` each sample is
        multiplied by ``exp(+2πi (u l0 + v m0 + w nm1))`` (the source moves to the phase
        centre).
    rotate : bool
    acc : ndarray, shape (ncell_dense, 9), float64, zeroed
        Out, level after level, each level ``[iv, iu + n]`` row-major: ``Σw, Σw Re d,
        Σw Im d, Σw |d|², Σw δu, Σw δv, Σw δu², Σw δv², Σw δu δv`` with ``w = 1/σ²`` and
        ``δ`` the offset from the cell centre ``(iu du_j, iv du_j)``.

    Returns
    -------
    n_used, n_flagged, n_nonfinite, n_outside : int
    """
    nrow = uvw_m.shape[0]
    nchan = freq_hz.shape[0]
    n_used = 0
    n_flag = 0
    n_bad = 0
    n_out = 0
    dus, inv, offs, ns = _levels(du0, nlev, n0, n1)
    thr0 = du0 / eps  # level 0 for |k|_∞ ≥ thr0, level j for thr0/2^j > |k|_∞ ≥ thr0/2^(j+1)
    for c in range(nchan):
        f = freq_hz[c] / _C_LIGHT
        for i in range(nrow):
            s = sigma[i, c]
            d = vis[i, c]
            dre = d.real
            dim = d.imag
            u = uvw_m[i, 0] * f
            v = uvw_m[i, 1] * f
            # x - x == 0 is False for NaN and inf: one test for the common case
            if not (s > 0.0 and s < np.inf and dre - dre == 0.0 and dim - dim == 0.0
                    and u - u == 0.0 and v - v == 0.0):
                if math.isnan(s) or not (dre - dre == 0.0 and dim - dim == 0.0
                                         and u - u == 0.0 and v - v == 0.0):
                    n_bad += 1
                else:
                    n_flag += 1
                continue
            if rotate:
                ph = _TWO_PI * (u * l0 + v * m0 + uvw_m[i, 2] * f * nm1)
                cs = math.cos(ph)
                sn = math.sin(ph)
                t = dre * cs - dim * sn
                dim = dre * sn + dim * cs
                dre = t
            k, fold, lev, iu, iv = _locate(u, v, thr0, nlev, inv, offs, ns)
            if fold:
                u = -u
                v = -v
                dim = -dim
            if k < 0:
                n_out += 1
                continue
            du = dus[lev]
            w = 1.0 / (s * s)
            du_ = u - iu * du
            dv_ = v - iv * du
            wdu = w * du_
            wdv = w * dv_
            acc[k, 0] += w
            acc[k, 1] += w * dre
            acc[k, 2] += w * dim
            acc[k, 3] += w * (dre * dre + dim * dim)
            acc[k, 4] += wdu
            acc[k, 5] += wdv
            acc[k, 6] += wdu * du_
            acc[k, 7] += wdv * dv_
            acc[k, 8] += wdu * dv_
            n_used += 1
    return n_used, n_flag, n_bad, n_out


@numba.njit(cache=True, nogil=True)
def max_abs_uv(uvw_m):
    """``max(|u|, |v|)`` over the finite rows of ``uvw_m`` (nrow, 3), metres (0 if none)."""
    out = 0.0
    for i in range(uvw_m.shape[0]):
        out = max(out, abs(uvw_m[i, 0]), abs(uvw_m[i, 1]))  # NaN never wins a max here
    if out == np.inf:  # rare: skip the infinite ones
        out = 0.0
        for i in range(uvw_m.shape[0]):
            for j in range(2):
                a = abs(uvw_m[i, j])
                if a > out and a < np.inf:
                    out = a
    return out


@numba.njit(cache=True, nogil=True, fastmath=False)
def _sq(x):
    """``x * x`` without fast-math, compiled on its own (never inlined at numba's level).

    ``x ** 2`` would lower to numba's shared ``int_power`` implementation, which is
    compiled once per process with the fast-math flags of whichever kernel needs it first
    (:func:`grid_half_plane` without, :func:`predict_rows` with); the fast ``fmul`` can
    then fuse into an FMA in the callers, so the bits of every fast-math kernel depended
    on which kernel a process compiled first (~6e-13 relative in lensfit's e1, e2).  This
    helper gives the non-fast product every time: the bits of the bench order.
    """
    return x * x


@numba.njit(cache=True, nogil=True, inline="always")
def _abc(g1, g2):
    """Quadratic-form coefficients and their g-derivatives (module docstring)."""
    nn = 1.0 - g1 * g1 - g2 * g2
    a = (_sq(1.0 + g1) + g2 * g2) / nn
    b = (_sq(1.0 - g1) + g2 * g2) / nn
    c = -4.0 * g2 / nn
    a1 = (2.0 * (1.0 + g1) + 2.0 * g1 * a) / nn
    a2 = 2.0 * g2 * (1.0 + a) / nn
    b1 = (-2.0 * (1.0 - g1) + 2.0 * g1 * b) / nn
    b2 = 2.0 * g2 * (1.0 + b) / nn
    c1 = 2.0 * g1 * c / nn
    c2 = -4.0 / nn + 2.0 * g2 * c / nn
    return a, b, c, a1, a2, b1, b2, c1, c2


@numba.njit(cache=True, nogil=True, inline="always")
def _term(uk, vk, Cu, Cx, Cv, pk, a, b, c, t):
    """One term ``P f̄(k)`` of a cell model and its derivatives in t, a, b, c."""
    q = a * uk * uk + b * vk * vk + c * uk * vk
    qu = 2.0 * a * uk + c * vk
    qv = 2.0 * b * vk + c * uk
    G = Cu * qu * qu + 2.0 * Cx * qu * qv + Cv * qv * qv
    H = 2.0 * (a * Cu + b * Cv + c * Cx)
    r = 1.0 / (1.0 + t * q)
    f0 = r * math.sqrt(r)
    f1 = -1.5 * t * r * f0
    f2 = 3.75 * t * t * r * r * f0
    f3 = -13.125 * t * t * t * r * r * r * f0
    s = pk * (f0 + 0.5 * (f2 * G + f1 * H))
    f0t = -1.5 * q * r * f0
    f1t = -1.5 * r * f0 + 3.75 * t * q * r * r * f0
    f2t = 7.5 * t * r * r * f0 - 13.125 * t * t * q * r * r * r * f0
    s_t = pk * (f0t + 0.5 * (f2t * G + f1t * H))
    ga = 4.0 * uk * (Cu * qu + Cx * qv)
    gb = 4.0 * vk * (Cx * qu + Cv * qv)
    gc = 2.0 * (Cu * qu * vk + Cx * (vk * qv + qu * uk) + Cv * qv * uk)
    qa = uk * uk
    qb = vk * vk
    qc = uk * vk
    s_a = pk * (f1 * qa + 0.5 * (f3 * qa * G + f2 * ga + f2 * qa * H + 2.0 * f1 * Cu))
    s_b = pk * (f1 * qb + 0.5 * (f3 * qb * G + f2 * gb + f2 * qb * H + 2.0 * f1 * Cv))
    s_c = pk * (f1 * qc + 0.5 * (f3 * qc * G + f2 * gc + f2 * qc * H + 2.0 * f1 * Cx))
    return s, s_t, s_a, s_b, s_c


@numba.njit(cache=True, nogil=True, inline="always")
def _value(uk, vk, Cu, Cx, Cv, pk, a, b, c, t):
    """One term ``P f̄(k)`` of a cell model (no derivatives)."""
    q = a * uk * uk + b * vk * vk + c * uk * vk
    qu = 2.0 * a * uk + c * vk
    qv = 2.0 * b * vk + c * uk
    G = Cu * qu * qu + 2.0 * Cx * qu * qv + Cv * qv * qv
    H = 2.0 * (a * Cu + b * Cv + c * Cx)
    r = 1.0 / (1.0 + t * q)
    return pk * r * math.sqrt(r) * (1.0 + 0.5 * (3.75 * t * t * r * r * G - 1.5 * t * r * H))


@numba.njit(cache=True, nogil=True, fastmath=True)
def lm_normal_equations(u, v, cuu, cuv, cvv, pw, w, dre, dim, aptr, au, av, apw, params,
                        jtj, jtr):
    """χ², Gauss-Newton matrix and gradient of the six-parameter model on the cells.

    Model ``m = I0 s(α, g) exp(2πi (u x - v y))`` (a source at x West, y North, radians,
    :func:`radioshear.observation.predict.predict_exponential`), residual ``r = d - m``,
    ``χ² = Σ w |r|²``.  ``s`` is the cell model (module docstring) plus, for cells with
    alias entries, the same at the shifted centroids ``(au, av)`` with factors ``apw``
    (the pixel grid's aliases, phase of the main term).

    Parameters
    ----------
    u, v : ndarray, shape (ncell,)
        Weighted cell centroids, wavelengths.
    cuu, cuv, cvv : ndarray, shape (ncell,)
        Weighted covariance of the uv samples in each cell, wavelengths².
    pw : ndarray, shape (ncell,)
        Fixed factor of the model per cell (pixel window or 1).
    w : ndarray, shape (ncell,)
        Cell weight ``Σ 1/σ²``, Jy⁻².
    dre, dim : ndarray, shape (ncell,)
        Weighted mean visibility per cell, Jy.
    aptr : ndarray, shape (ncell + 1,), int64
        Alias entries of cell k are ``aptr[k]:aptr[k+1]`` of ``au, av, apw``.
    au, av, apw : ndarray, shape (nalias,)
    params : ndarray, shape (6,)
        ``I0`` (Jy), ``ln α`` (α in radians), ``g1``, ``g2``, ``x``, ``y`` (radians).
    jtj : ndarray, shape (6, 6), out
        ``Re Σ w J_a* J_b``.
    jtr : ndarray, shape (6,), out
        ``Re Σ w J_a* r`` (half the negative gradient of χ²).

    Returns
    -------
    chi2 : float
        ``Σ w |d - m|²`` over the cells (the within-cell scatter, a constant, excluded).
    """
    i0 = params[0]
    t = _sq(_TWO_PI * math.exp(params[1]))
    x = params[4]
    y = params[5]
    a, b, c, a1, a2, b1, b2, c1, c2 = _abc(params[2], params[3])
    for p in range(6):
        jtr[p] = 0.0
        for q in range(6):
            jtj[p, q] = 0.0
    chi2 = 0.0
    jac = np.empty(4)
    for k in range(u.shape[0]):
        uk = u[k]
        vk = v[k]
        Cu = cuu[k]
        Cx = cuv[k]
        Cv = cvv[k]
        s, s_t, s_a, s_b, s_c = _term(uk, vk, Cu, Cx, Cv, pw[k], a, b, c, t)
        for e in range(aptr[k], aptr[k + 1]):
            s2, s2_t, s2_a, s2_b, s2_c = _term(au[e], av[e], Cu, Cx, Cv, apw[e], a, b, c, t)
            s += s2
            s_t += s2_t
            s_a += s2_a
            s_b += s2_b
            s_c += s2_c
        jac[0] = s
        jac[1] = i0 * 2.0 * t * s_t
        jac[2] = i0 * (s_a * a1 + s_b * b1 + s_c * c1)
        jac[3] = i0 * (s_a * a2 + s_b * b2 + s_c * c2)
        # data rotated by the model's phase: d' = d exp(-iψ), ψ = 2π(u x - v y)
        psi = _TWO_PI * (uk * x - vk * y)
        cs = math.cos(psi)
        sn = math.sin(psi)
        rre = dre[k] * cs + dim[k] * sn - i0 * s
        rim = dim[k] * cs - dre[k] * sn
        wk = w[k]
        chi2 += wk * (rre * rre + rim * rim)
        for p in range(4):
            jtr[p] += wk * jac[p] * rre
            for qq in range(p, 4):
                jtj[p, qq] += wk * jac[p] * jac[qq]
        # position columns: J_x = i 2π u I0 s, J_y = -i 2π v I0 s (after the rotation)
        jx = _TWO_PI * uk * i0 * s
        jy = -_TWO_PI * vk * i0 * s
        jtr[4] += wk * jx * rim
        jtr[5] += wk * jy * rim
        jtj[4, 4] += wk * jx * jx
        jtj[4, 5] += wk * jx * jy
        jtj[5, 5] += wk * jy * jy
    for p in range(6):
        for qq in range(p):
            jtj[p, qq] = jtj[qq, p]
    return chi2


@numba.njit(cache=True, nogil=True, fastmath=True)
def node_sums(u, v, cuu, cuv, cvv, pw, w, aptr, au, av, apw, dre, g1, g2, t, out):
    """Sufficient statistics of the likelihood at nodes ``(g1[i], g2[i], t[i, j])``.

    Parameters
    ----------
    u, v, cuu, cuv, cvv, pw, w, aptr, au, av, apw : ndarray
        As in :func:`lm_normal_equations`.
    dre : ndarray, shape (ncell,)
        Real part of the cell data phase-rotated to the source position, Jy.
    g1, g2 : ndarray, shape (ng,)
    t : ndarray, shape (ng, nt)
        ``(2π α)²`` of the α nodes of each g node, rad².
    out : ndarray, shape (5, ng, nt), out
        ``B = Σ w dre s``, ``C = Σ w s²``, ``Σ w s² u²``, ``Σ w s² v²``, ``Σ w s² u v``.
    """
    ng = g1.shape[0]
    nt = t.shape[1]
    acc = np.empty((5, nt))
    for ig in range(ng):
        a, b, c, _a1, _a2, _b1, _b2, _c1, _c2 = _abc(g1[ig], g2[ig])
        acc[:, :] = 0.0
        for k in range(u.shape[0]):
            uk = u[k]
            vk = v[k]
            Cu = cuu[k]
            Cx = cuv[k]
            Cv = cvv[k]
            q = a * uk * uk + b * vk * vk + c * uk * vk
            qu = 2.0 * a * uk + c * vk
            qv = 2.0 * b * vk + c * uk
            G = Cu * qu * qu + 2.0 * Cx * qu * qv + Cv * qv * qv
            H = 2.0 * (a * Cu + b * Cv + c * Cx)
            wk = w[k]
            pk = pw[k]
            wd = wk * dre[k]
            uu = uk * uk
            vv = vk * vk
            uv = uk * vk
            e0 = aptr[k]
            e1 = aptr[k + 1]
            for j in range(nt):
                tt = t[ig, j]
                r = 1.0 / (1.0 + tt * q)
                s = pk * r * math.sqrt(r) * (1.0 + 0.5 * (3.75 * tt * tt * r * r * G
                                                         - 1.5 * tt * r * H))
                for e in range(e0, e1):
                    s += _value(au[e], av[e], Cu, Cx, Cv, apw[e], a, b, c, tt)
                ws2 = wk * s * s
                acc[0, j] += wd * s
                acc[1, j] += ws2
                acc[2, j] += ws2 * uu
                acc[3, j] += ws2 * vv
                acc[4, j] += ws2 * uv
        for p in range(5):
            for j in range(nt):
                out[p, ig, j] = acc[p, j]


@numba.njit(cache=True, nogil=True, inline="always")
def _sinc(x):
    """``sin(πx)/(πx)`` (numpy's sinc)."""
    if x == 0.0:
        return 1.0
    y = math.pi * x
    return math.sin(y) / y


@numba.njit(cache=True, nogil=True, fastmath=True)
def predict_rows(uvw_m, freq_hz, flux, t, g1, g2, l0, m0, nm1, out, pixel_rad=0.0):
    """Add the visibilities of an exponential at ``(l0, m0)`` to ``out`` (raw samples).

    ``out[i, c] += I0 (1 + t |S k|²)^{-3/2} exp(-2πi (u l0 + v m0 + w nm1))`` -- the model
    of :func:`~radioshear.observation.predict.predict_exponential` with the w-term.

    Parameters
    ----------
    uvw_m : ndarray, shape (nrow, 3), metres
    freq_hz : ndarray, shape (nchan,)
    flux : float, Jy
    t : float
        ``(2π α)²``, rad².
    g1, g2 : float
    l0, m0, nm1 : float
        Direction cosines and ``n - 1``.
    out : ndarray, shape (nrow, nchan), complex128
    pixel_rad : float
        With ``> 0`` the model is multiplied by the pixel window
        ``sinc(u Δ) sinc(v Δ)`` of that pixel scale.
    """
    a, b, c, _a1, _a2, _b1, _b2, _c1, _c2 = _abc(g1, g2)
    for i in range(uvw_m.shape[0]):
        for ch in range(freq_hz.shape[0]):
            f = freq_hz[ch] / _C_LIGHT
            u = uvw_m[i, 0] * f
            v = uvw_m[i, 1] * f
            ww = uvw_m[i, 2] * f
            q = a * u * u + b * v * v + c * u * v
            r = 1.0 / (1.0 + t * q)
            amp = flux * r * math.sqrt(r)
            if pixel_rad > 0.0:
                amp *= _sinc(u * pixel_rad) * _sinc(v * pixel_rad)
            ph = -_TWO_PI * (u * l0 + v * m0 + ww * nm1)
            out[i, ch] += amp * complex(math.cos(ph), math.sin(ph))
