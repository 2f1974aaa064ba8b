"""The maximum-likelihood fit of one source on its cells (Levenberg-Marquardt).

The model has six parameters ``(I0, ln α, g1, g2, x, y)``: flux (Jy), the log of the
exponential scale length (α in radians), the reduced shear and the offset (radians, West
and North) from the facet centre.  χ², its Gauss-Newton matrix and gradient come from
:func:`~.kernels.lm_normal_equations` (analytic Jacobian).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ...constants import ARCSEC_TO_RAD
from .cells import Cells
from .params import DEFAULT_PARAMS, LensfitParams

__all__ = ["MLFit", "normal_equations", "node_statistics", "initial_guess", "fit_ml",
           "logsumexp"]

#: The initial scan covers ``[SCAN_MARGIN alpha_fit_min, alpha_fit_max / SCAN_MARGIN]``:
#: a start at the fitting range's edge would be clipped by the first step.
SCAN_MARGIN = 3
#: Levenberg-Marquardt damping: start, the factor after an accepted step (down to
#: ``LM_LAMBDA_MIN``), after a rejected one and after a singular system, and the number of
#: tries per iteration before the fit is taken to be at its minimum (Marquardt's schedule).
LM_LAMBDA_START = 1e-3
LM_LAMBDA_DOWN = 3.0
LM_LAMBDA_MIN = 1e-9
LM_LAMBDA_UP = 4.0
LM_LAMBDA_SINGULAR = 10.0
LM_TRIES = 30


@dataclasses.dataclass(frozen=True, eq=False)
class MLFit:
    """A maximum-likelihood fit (:func:`fit_ml`).

    Attributes
    ----------
    params : ndarray, shape (6,)
        ``I0`` (Jy), ``ln(α / rad)``, ``g1``, ``g2``, ``x``, ``y`` (rad, West, North).
    cov : ndarray, shape (6, 6)
        Inverse Fisher matrix (zero rows and columns for a fixed position; NaN when
        singular).
    chi2 : float
        ``Σ W |d̄ - m̄|²`` over the cells at ``params``.
    n_iter : int
    converged : bool
    """

    params: np.ndarray
    cov: np.ndarray
    chi2: float
    n_iter: int
    converged: bool


def normal_equations(cells: Cells, params):
    """χ², Gauss-Newton matrix and gradient of the six-parameter model on ``cells``.

    Parameters
    ----------
    cells : Cells
    params : array_like, shape (6,)
        As :attr:`MLFit.params`.

    Returns
    -------
    chi2 : float
        ``Σ W |d̄ - m̄|²`` (the within-cell scatter excluded).
    jtj : ndarray, shape (6, 6)
        ``Re Σ W J_a* J_b``.
    jtr : ndarray, shape (6,)
        ``Re Σ W J_a* r``: half the negative gradient of χ².
    """
    from .kernels import lm_normal_equations

    jtj = np.empty((6, 6))
    jtr = np.empty(6)
    chi2 = lm_normal_equations(*cells.arrays(), np.ascontiguousarray(cells.data.real),
                               np.ascontiguousarray(cells.data.imag), *cells.alias_arrays(),
                               np.asarray(params, float), jtj, jtr)
    return chi2, jtj, jtr


def node_statistics(cells: Cells, dre, g1, g2, t) -> np.ndarray:
    """Sufficient statistics of the likelihood at nodes ``(g1[i], g2[i], t[i, j])``.

    Parameters
    ----------
    cells : Cells
    dre : ndarray, shape (ncell,)
        Real part of the cell data phase-rotated to the source position, Jy.
    g1, g2 : ndarray, shape (ng,)
    t : ndarray, shape (ng, nt)
        ``(2π α)²`` of the α nodes of each g node, rad².

    Returns
    -------
    ndarray, shape (5, ng, nt)
        ``B = Σ W dre s``, ``C = Σ W s²``, ``Σ W s² u²``, ``Σ W s² v²``, ``Σ W s² u v``
        (:func:`~.kernels.node_sums`).
    """
    from .kernels import node_sums

    g1 = np.ascontiguousarray(g1, float)
    g2 = np.ascontiguousarray(g2, float)
    t = np.ascontiguousarray(t, float)
    out = np.empty((5,) + t.shape)
    node_sums(*cells.arrays(), *cells.alias_arrays(), np.ascontiguousarray(dre), g1, g2, t,
              out)
    return out


def initial_guess(cells: Cells, *, params: LensfitParams = DEFAULT_PARAMS, size_prior=None):
    """Best ``(I0, ln α)`` of a round source at the phase centre (profile-likelihood scan).

    Over the scan of ln α the flux is profiled out (``I0 = B/C``, ``χ² = χ²₀ − B²/C``); the
    scan's best node maximises ``B²/C`` (ML), or with ``size_prior`` (a
    :class:`~.priors.SizePrior`) the posterior ``B²/(2C) + ln p(ln α | I0)`` (MAP: at low
    SNR the ML round fit of a source among neighbours often runs to the scan's largest α
    with a flux many times its own, issue 16).

    Returns
    -------
    ndarray, shape (6,), or None
        ``(I0, ln α, 0, 0, 0, 0)``; None when no scale length gives a positive flux (or,
        with a prior, a finite posterior).
    """
    la = np.linspace(math.log(params.alpha_fit_min_arcsec * SCAN_MARGIN * ARCSEC_TO_RAD),
                     math.log(params.alpha_fit_max_arcsec / SCAN_MARGIN * ARCSEC_TO_RAD),
                     params.n_alpha_scan)
    t = (2 * np.pi * np.exp(la)) ** 2
    s = node_statistics(cells, cells.data.real, np.zeros(1), np.zeros(1), t[None, :])
    b, c = s[0, 0], s[1, 0]
    gain = np.where(b > 0, b * b / np.maximum(c, 1e-300), -np.inf)
    if size_prior is not None:
        flux = np.where(b > 0, b / np.maximum(c, 1e-300), 1e-300)
        with np.errstate(invalid="ignore"):
            gain = 0.5 * gain + size_prior.logpdf(la, flux)
    k = int(np.argmax(gain))
    if not np.isfinite(gain[k]):
        return None
    return np.array([b[k] / c[k], la[k], 0.0, 0.0, 0.0, 0.0])


def fit_ml(cells: Cells, start: np.ndarray, *, fit_position: bool = True,
           params: LensfitParams = DEFAULT_PARAMS) -> MLFit:
    """Levenberg-Marquardt on ``(I0, ln α, g1, g2, x, y)``, Marquardt's diagonal scaling.

    ``ln α`` is kept in the fitting range (``params.alpha_fit_*``), ``|g|`` at most
    ``params.g_step_max``; converged when a step's predicted χ² decrease is below
    ``params.lm_tol`` (or no step decreases χ²), at most ``params.lm_max_iter`` iterations.

    Parameters
    ----------
    cells : Cells
    start : ndarray, shape (6,)
        Starting parameters (:func:`initial_guess`).
    fit_position : bool
        False: the position stays at ``start[4:6]``.
    params : LensfitParams

    Returns
    -------
    MLFit
    """
    npar = 6 if fit_position else 4
    lo = math.log(params.alpha_fit_min_arcsec * ARCSEC_TO_RAD)
    hi = math.log(params.alpha_fit_max_arcsec * ARCSEC_TO_RAD)
    g_max = params.g_step_max
    p = start.copy()
    chi2, jtj, jtr = normal_equations(cells, p)
    jtj, jtr = jtj[:npar, :npar], jtr[:npar]
    lam = LM_LAMBDA_START
    converged = False
    it = 0
    for it in range(1, params.lm_max_iter + 1):  # noqa: B007 - it is reported
        d = np.sqrt(np.maximum(np.diag(jtj), 1e-300))
        a = jtj / np.outer(d, d)
        rhs = jtr / d
        step_ok = False
        for _ in range(LM_TRIES):
            try:
                delta = np.linalg.solve(a + lam * np.eye(npar), rhs) / d
            except np.linalg.LinAlgError:
                lam *= LM_LAMBDA_SINGULAR
                continue
            q = p.copy()
            q[:npar] += delta
            q[1] = min(max(q[1], lo), hi)
            gm = math.hypot(q[2], q[3])
            if gm > g_max:
                q[2:4] *= g_max / gm
            chi2_q, jtj_q, jtr_q = normal_equations(cells, q)
            jtj_q, jtr_q = jtj_q[:npar, :npar], jtr_q[:npar]
            if np.isfinite(chi2_q) and chi2_q <= chi2:
                pred = float(2 * delta @ jtr - delta @ jtj @ delta)
                p, chi2, jtj, jtr = q, chi2_q, jtj_q, jtr_q
                lam = max(lam / LM_LAMBDA_DOWN, LM_LAMBDA_MIN)
                step_ok = True
                break
            lam *= LM_LAMBDA_UP
        if not step_ok:
            # no decrease possible: at the minimum to machine precision (or stuck)
            converged = bool(np.all(np.isfinite(jtr)))
            break
        if pred < params.lm_tol:
            converged = True
            break
    cov = np.zeros((6, 6))
    try:
        cov[:npar, :npar] = np.linalg.inv(jtj)
    except np.linalg.LinAlgError:
        cov[:] = np.nan
    return MLFit(params=p, cov=cov, chi2=float(chi2), n_iter=it, converged=converged)


def logsumexp(a, axis: int, b=None):
    """``ln Σ b exp(a)`` along ``axis`` (``-inf`` where every term is ``-inf``).

    Parameters
    ----------
    a : ndarray
    axis : int
    b : ndarray or None
        Weights broadcastable against ``a``.
    """
    a = np.asarray(a, float)
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    e = np.exp(a - m)
    if b is not None:
        e = e * b
    s = np.sum(e, axis=axis, keepdims=True)
    with np.errstate(divide="ignore"):
        out = np.log(s) + m
    return np.squeeze(out, axis=axis)
