r"""Compiled kernels of a field's per-source passes (:mod:`~radioshear.methods.lensfit.field`).

The samples are stored sorted by cell (:mod:`~.field_kernels`), so a source's reduction
is one sequential pass that only rotates and sums the data (:func:`rotate_samples` then
:func:`sum_cells`: a long loop that vectorises and a short one, three times faster than
one loop per cell; the general :func:`grid_sorted` with a pixel window).  The field's
residual (data minus every current model) is kept on the samples and changed by
:func:`add_models` (the general :func:`swap_model` with a pixel window).  Every pass
covers a prefix of the samples (``n``): the cells are stored by distance from the uv
origin, and a source's signal lies in the inner cells (:class:`~.field_samples.FieldSamples`).

Threads
-------
:func:`rotate_samples`, :func:`sum_cells` and :func:`add_models` split their samples (or
cells) over numba's threads (``prange``; :func:`field_threads` sets how many).  No sum
crosses samples and each cell is summed in its own order, so the bits are the same for
any thread count, provided each sample's arithmetic is the same in a loop's vector body
and in its scalar remainder, wherever a thread's share starts: the two loops are compiled
with :data:`_EXACT_FASTMATH`, not full ``fastmath`` (with its reassociation and estimates
a share's edge samples, one in 10⁶, moved by a float32 ulp between 1 and 2 threads;
without them the threaded and a serial compilation agreed bit for bit on 40 random
trials of a full track).  A test checks 1 against 2 threads.  On this 2-core machine two
threads make a field's sample passes 2.4× faster (400,000 samples: 6.2 → 2.6 ms).
numba's default (workqueue) threading layer must not be entered from two Python threads
at once: radioshear's Dask workers are single-threaded processes; a ``dask worker
--nthreads 2`` would need ``NUMBA_THREADING_LAYER=omp``.

Phases
------
A sample's phase towards a direction ``s = (l, m, n - 1)`` is ``2π uvw·s``.  The uvw
are stored as 32-bit integers ``iuvw`` in steps ``q`` (wavelengths, one per axis: the
largest ``|u|`` over 2^30), so a phase is exact to ``π Σ q_i |s_i|`` -- below 1e-5 rad
for the default track's 7.4e5 λ and a source 0.1° from the centre, a hundred times better
than single-precision floats at the longest baselines.  It is reduced to a turn in double
precision and its sine and cosine come from Taylor polynomials on ``[-π/2, π/2]`` of the
half angle (:func:`sincos_turns`, error below 3e-9), so the loops vectorise (no calls to
libm).  The model amplitudes use ``u = iu q`` in single precision.  Sign conventions as
:mod:`~.kernels` (the model is ``I0 f(k) exp(-2πi uvw·s)``).
"""

from __future__ import annotations

import contextlib
import math

import numba
import numpy as np

__all__ = ["sincos_turns", "grid_sorted", "swap_model", "add_models", "rotate_samples",
           "sum_cells", "field_threads"]


#: Taylor coefficients of sin y / y and cos y in y² (y = π x, |x| ≤ 1/2, so |y| ≤ π/2):
#: the first omitted terms are (π/2)^15/15! = 6.7e-10 and (π/2)^16/16! = 6.5e-11.
_S3, _S5, _S7, _S9, _S11, _S13 = (-1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0,
                                  -1.0 / 39916800.0, 1.0 / 6227020800.0)
_C2, _C4, _C6, _C8, _C10, _C12, _C14 = (-0.5, 1.0 / 24.0, -1.0 / 720.0, 1.0 / 40320.0,
                                        -1.0 / 3628800.0, 1.0 / 479001600.0,
                                        -1.0 / 87178291200.0)


#: LLVM fast-math flags of the threaded loops (module docstring, Threads): no reciprocal or
#: square-root estimates (``arcp``, ``afn``) and no reassociation, so a sample's result is
#: the same bits in a vector body and a scalar remainder; FMA contraction is kept (the
#: same in both).  As fast as full ``fastmath`` on this machine.
_EXACT_FASTMATH = {"nnan", "ninf", "nsz", "contract"}


@numba.njit(cache=True, nogil=True, inline="always")
def sincos_turns(x):
    """``(sin 2πx, cos 2πx)`` of ``x`` turns (float64), to 3e-9, without libm calls.

    ``x`` is reduced to ``[-1/2, 1/2]``; with ``y = πx`` (the half angle) the polynomials
    give ``sin y`` and ``cos y``, and ``sin 2y = 2 sin y cos y``, ``cos 2y = 1 - 2 sin² y``.
    """
    x = x - math.floor(x + 0.5)
    y = math.pi * x
    z = y * y
    sy = y * (1.0 + z * (_S3 + z * (_S5 + z * (_S7 + z * (_S9 + z * (_S11 + z * _S13))))))
    cy = 1.0 + z * (_C2 + z * (_C4 + z * (_C6 + z * (_C8 + z * (_C10 + z * (_C12
                                                                          + z * _C14))))))
    return 2.0 * sy * cy, 1.0 - 2.0 * sy * sy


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
def _turns(s, iuvw, d):
    """Phase of sample ``s`` towards ``d = (l q_u, m q_v, (n - 1) q_w)``, turns."""
    return (iuvw[0, s] * d[0] + iuvw[1, s] * d[1]) + iuvw[2, s] * d[2]


@numba.njit(cache=True, nogil=True, fastmath=True)
def grid_sorted(ptr, n_cell, resid, wt, iuvw, q, fold, facet, own, own_dir, n_own,
                pixel_rad, out):
    """One source's cell sums, the general loop (a pixel window): the residual rotated to
    ``facet`` plus its own model.

    Parameters
    ----------
    ptr : ndarray, shape (ncell + 1,), int64
    n_cell : int
        The first ``n_cell`` cells are summed.
    resid : ndarray, shape (nsamp,), complex64, Jy
        The field's residual on the sorted samples.
    wt : ndarray, shape (nsamp,), float32
        ``1/σ²``, Jy⁻².
    iuvw : ndarray, shape (3, nsamp), int32
        The raw uvw in steps ``q`` (module docstring).
    q : ndarray, shape (3,), float64
        Wavelengths per step of u, v, w.
    fold : ndarray, shape (nsamp,), bool
    facet : ndarray, shape (3,)
        ``(l0, m0, n0 - 1)`` of the facet, each times its axis's ``q``.
    own : ndarray, shape (5,)
        The source's current model in the residual: ``flux`` (Jy; 0: none), ``t`` =
        ``(2π α)²``, ``a, b, c`` (:func:`~.cells.shear_quadratic_form`).
    own_dir : ndarray, shape (3,)
        Direction of the model relative to the facet, ``(Δl, Δm, Δ(n - 1))`` times ``q``.
    n_own : int
        The model is in the residual on the first ``n_own`` samples (added back there).
    pixel_rad : float
        Pixel window of the models (0: none).
    out : ndarray, shape (ncell, 3), out
        ``Σ w Re d, Σ w Im d, Σ w |d|²`` of the rotated, folded data (first ``n_cell``).
    """
    flux, t, a, b, c = own[0], own[1], own[2], own[3], own[4]
    for k in range(n_cell):
        sre = sim = s2 = 0.0
        for s in range(ptr[k], ptr[k + 1]):
            pi, pr = sincos_turns(_turns(s, iuvw, facet))
            r = resid[s]
            dre = r.real * pr - r.imag * pi
            dim = r.real * pi + r.imag * pr
            if flux != 0.0 and s < n_own:
                amp = _amp(iuvw[0, s] * q[0], iuvw[1, s] * q[1], flux, t, a, b, c, pixel_rad)
                qi, qr = sincos_turns(_turns(s, iuvw, own_dir))
                dre += amp * qr
                dim -= amp * qi
            if fold[s]:
                dim = -dim
            ws = wt[s]
            sre += ws * dre
            sim += ws * dim
            s2 += ws * (dre * dre + dim * dim)
        out[k, 0] = sre
        out[k, 1] = sim
        out[k, 2] = s2


@numba.njit(cache=True, nogil=True, fastmath=True)
def swap_model(resid, iuvw, q, models, dirs, counts, pixel_rad):
    """``resid += Σ_j models_j`` (each on its first ``counts[j]`` samples), the general loop
    (a pixel window); arguments as :func:`add_models`."""
    for j in range(models.shape[0]):
        flux, t, a, b, c = models[j, 0], models[j, 1], models[j, 2], models[j, 3], \
            models[j, 4]
        d = dirs[j]
        for s in range(counts[j]):
            amp = _amp(iuvw[0, s] * q[0], iuvw[1, s] * q[1], flux, t, a, b, c, pixel_rad)
            pi, pr = sincos_turns(_turns(s, iuvw, d))
            r = resid[s]
            resid[s] = complex(r.real + amp * pr, r.imag - amp * pi)


@numba.njit(cache=True, nogil=True, inline="always")
def _f32(x):
    return np.float32(x)


@numba.njit(cache=True, nogil=True, fastmath=_EXACT_FASTMATH, error_model="numpy",
           parallel=True)
def add_models(resid, iuvw, q, models, dirs, counts):
    """``resid += Σ_j models_j``, model ``j`` on the first ``counts[j]`` samples (no pixel
    window): one vectorised pass per model (two models in one pass are no faster: the
    loop is bound by its arithmetic, not by memory).

    Parameters
    ----------
    resid : ndarray, shape (nsamp,), complex64, Jy, in/out
    iuvw, q : as :func:`grid_sorted`
    models : ndarray, shape (nmod, 5)
        ``flux, t, a, b, c`` (:func:`grid_sorted`); a negative flux subtracts.
    dirs : ndarray, shape (nmod, 3)
        ``(l, m, n - 1)`` of each model, times ``q``.
    counts : ndarray, shape (nmod,), int64
    """
    qu, qv = _f32(q[0]), _f32(q[1])
    _one = np.float32(1.0)
    for j in range(models.shape[0]):
        flux, t = _f32(models[j, 0]), _f32(models[j, 1])
        a, b, c = _f32(models[j, 2]), _f32(models[j, 3]), _f32(models[j, 4])
        l0, m0, n0 = dirs[j, 0], dirs[j, 1], dirs[j, 2]
        for s in numba.prange(counts[j]):
            iu = iuvw[0, s]
            iv = iuvw[1, s]
            pi, pr = sincos_turns((iu * l0 + iv * m0) + iuvw[2, s] * n0)
            uk = _f32(iu) * qu
            vk = _f32(iv) * qv
            g = _one / (_one + t * (a * uk * uk + b * vk * vk + c * uk * vk))
            amp = flux * g * math.sqrt(g)
            r = resid[s]
            resid[s] = complex(r.real + amp * _f32(pr), r.imag - amp * _f32(pi))


@numba.njit(cache=True, nogil=True, fastmath=_EXACT_FASTMATH, error_model="numpy",
           parallel=True)
def rotate_samples(resid, wt, iuvw, q, fold, facet, own, own_dir, n_own, n, tmp):
    """Stage one of a facet's sums (:func:`sum_cells` is stage two), one long loop that
    vectorises: per sample ``w Re d``, ``w Im d``, ``w |d|²`` of the residual rotated to
    ``facet`` plus the own model (``own``: flux 0 none; at ``own_dir`` from the facet
    centre, None: at the centre -- a separate compilation without the model's phase --,
    added on the first ``n_own`` samples), folded; samples ``[0, n)`` into ``tmp``
    (3, nsamp), float32.  Arguments as :func:`grid_sorted`."""
    flux, t = _f32(own[0]), _f32(own[1])
    a, b, c = _f32(own[2]), _f32(own[3]), _f32(own[4])
    l0, m0, n0 = facet[0], facet[1], facet[2]
    qu, qv = _f32(q[0]), _f32(q[1])
    _one = np.float32(1.0)
    _zero = np.float32(0.0)
    for s in numba.prange(n):
        iu = iuvw[0, s]
        iv = iuvw[1, s]
        iw = iuvw[2, s]
        uk = _f32(iu) * qu
        vk = _f32(iv) * qv
        fu = np.float64(iu)
        fv = np.float64(iv)
        fw = np.float64(iw)
        si, co = sincos_turns((fu * l0 + fv * m0) + fw * n0)
        pr = _f32(co)
        pi = _f32(si)
        g = _one / (_one + t * (a * uk * uk + b * vk * vk + c * uk * vk))
        amp = flux * g * math.sqrt(g) if s < n_own else _zero
        r = resid[s]
        dre = r.real * pr - r.imag * pi
        dim = r.real * pi + r.imag * pr
        if own_dir is None:
            dre += amp
        else:
            qi, qr = sincos_turns((fu * own_dir[0] + fv * own_dir[1]) + fw * own_dir[2])
            dre += amp * _f32(qr)
            dim -= amp * _f32(qi)
        dim *= _one - np.float32(2.0) * fold[s]
        ws = wt[s]
        tmp[0, s] = ws * dre
        tmp[1, s] = ws * dim
        tmp[2, s] = ws * (dre * dre + dim * dim)


@numba.njit(cache=True, nogil=True, parallel=True)
def sum_cells(ptr, n_cell, tmp, out):
    """Stage two: ``out[k] = Σ tmp[:, ptr[k]:ptr[k+1]]`` in double precision, ``k < n_cell``."""
    for k in numba.prange(n_cell):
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


@contextlib.contextmanager
def field_threads(threads: int = 1, name: str = "fit_field.threads"):
    """Run the block with ``threads`` numba threads in this Python thread (at most
    numba's ``NUMBA_NUM_THREADS``), the previous count restored afterwards; a
    :class:`~radioshear.errors.ConfigError` naming ``name`` unless a positive integer."""
    if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1:
        from ...errors import ConfigError

        raise ConfigError(name, threads, "a positive integer")
    old = numba.get_num_threads()
    numba.set_num_threads(int(min(threads, numba.config.NUMBA_NUM_THREADS)))
    try:
        yield
    finally:
        numba.set_num_threads(old)
