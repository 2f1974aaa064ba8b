"""The marginal likelihood of g and the posterior mean (``docs/methods.md``, lensfit).

The flux is marginalised analytically (flat prior) or on trapezoid nodes, the position by
Laplace, ln α on trapezoid nodes that follow the conditional mean; ``ln L̄(g)`` on an
``n_g x n_g`` grid in the likelihood's eigenframe, spline-interpolated onto a fine grid
where the ellipticity prior is applied.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.special import log_ndtr

from ...constants import UJY_TO_JY
from .cells import Cells
from .fit import MLFit, logsumexp, node_statistics
from .params import DEFAULT_PARAMS, LensfitParams
from .priors import Priors, SizePrior

__all__ = ["Posterior", "log_flux_marginal", "alpha_nodes", "log_evidence",
           "log_likelihood_g", "posterior"]

#: ``ln L̄`` below its maximum is floored at this before the spline (exp underflows past it).
LOG_FLOOR = -700.0


@dataclasses.dataclass(frozen=True, eq=False)
class Posterior:
    """Posterior mean and covariance of g (:func:`posterior`).

    Attributes
    ----------
    mean : ndarray, shape (2,)
    cov : ndarray, shape (2, 2)
    ok : bool
        False (mean and cov NaN) when the posterior could not be normalised.
    """

    mean: np.ndarray
    cov: np.ndarray
    ok: bool


def log_flux_marginal(b, c, la, size_prior: SizePrior, flux_prior: str, pop, *,
                      params: LensfitParams = DEFAULT_PARAMS):
    """``ln ∫ dI0 p(I0) p(ln α | I0) exp(-χ²(I0)/2)`` per node, χ² relative to I0 = 0.

    ``χ²(I0) - χ²(0) = -2 I0 b + I0² c``.  Analytic for the flat prior ``I0 ≥ 0`` and a
    flux-independent size prior, else trapezoid (``params.n_flux_nodes``) on
    ``b/c ± params.flux_span_sigma / √c`` cut to the prior's support.

    Parameters
    ----------
    b, c, la : ndarray
        ``B``, ``C`` (:func:`~.fit.node_statistics`) and ln(α / rad), broadcast together.
    size_prior : SizePrior
    flux_prior : {"flat", "population"}
    pop : PopulationConfig
        Its flux range and power-law index (``flux_prior="population"``).
    params : LensfitParams

    Returns
    -------
    ndarray
        The broadcast shape of ``b, c, la``.
    """
    c = np.maximum(c, 1e-300)
    mu = b / c
    sd = 1.0 / np.sqrt(c)
    numeric = flux_prior == "population" or size_prior.flux_dependent
    if not numeric:
        return (0.5 * b * mu + 0.5 * math.log(2 * math.pi) - 0.5 * np.log(c)
                + log_ndtr(mu / sd) + size_prior.logpdf(la))
    if flux_prior == "population":
        f_lo, f_hi = pop.flux_min_ujy * UJY_TO_JY, pop.flux_max_ujy * UJY_TO_JY
    else:
        f_lo, f_hi = 0.0, np.inf
    n = params.n_flux_nodes
    a_ = np.clip(mu - params.flux_span_sigma * sd, f_lo, f_hi)
    z_ = np.clip(mu + params.flux_span_sigma * sd, f_lo, f_hi)
    empty = z_ <= a_
    x = np.linspace(0.0, 1.0, n)
    fl = a_[..., None] + (z_ - a_)[..., None] * x
    h = ((z_ - a_) / (n - 1))[..., None]
    wt = np.full(n, 1.0)
    wt[[0, -1]] = 0.5
    lw = np.log(np.maximum(h * wt, 1e-300))
    ll = -0.5 * c[..., None] * (fl - mu[..., None]) ** 2 + 0.5 * (b * mu)[..., None]
    lp = size_prior.logpdf(la[..., None], fl)
    if flux_prior == "population":
        g = pop.flux_index + 1.0
        if abs(g) < 1e-12:
            norm = math.log(math.log(f_hi / f_lo))
        else:
            norm = math.log(abs((f_hi**g - f_lo**g) / g))
        lp = lp + pop.flux_index * np.log(np.maximum(fl, 1e-300)) - norm
    out = logsumexp(ll + lp + lw, axis=-1)
    return np.where(empty, -np.inf, out)


def alpha_nodes(fit: MLFit, g1, g2, size: SizePrior, *,
                params: LensfitParams = DEFAULT_PARAMS):
    """Trapezoid nodes in ln α for each g node.

    The nodes (``params.n_alpha_nodes``) span the conditional Laplace mean ±
    ``params.alpha_span_sigma`` conditional widths at g, cut to the prior's support (or,
    when the mean lies outside, the same width from the support's nearer edge).

    Returns
    -------
    la, log_weight : ndarray, shape (ng, na)
        ln(α / rad) and the log of the trapezoid weights.
    """
    span, n = params.alpha_span_sigma, params.n_alpha_nodes
    p = fit.params
    cov = fit.cov[1:4, 1:4]
    sg, sag = cov[1:, 1:], cov[0, 1:]
    slope = np.linalg.solve(sg, sag)
    mu = p[1] + slope @ (np.stack([g1, g2]) - p[2:4, None])
    sd = math.sqrt(max(cov[0, 0] - sag @ slope, 1e-12))
    width = 2 * span * sd
    lo = np.maximum(mu - span * sd, size.lo)
    hi = np.minimum(mu + span * sd, size.hi)
    low_side = (hi <= lo) & (mu < size.lo)
    high_side = (hi <= lo) & (mu > size.hi)
    lo = np.where(low_side, size.lo, np.where(high_side, max(size.hi - width, size.lo), lo))
    hi = np.where(low_side, min(size.lo + width, size.hi), np.where(high_side, size.hi, hi))
    x = np.linspace(0.0, 1.0, n)
    la = lo[:, None] + (hi - lo)[:, None] * x
    wt = np.ones(n)
    wt[[0, -1]] = 0.5
    h = (hi - lo) / (n - 1)
    return la, np.log(h[:, None] * wt)


def log_evidence(cells: Cells, fit: MLFit, g1, g2, la, priors: Priors, *,
                 params: LensfitParams = DEFAULT_PARAMS) -> np.ndarray:
    """``ln ∫ dI0 [dx] p(I0) p(ln α | I0) L(I0, α, g, x)`` at nodes ``(g1[i], g2[i], la[i, j])``.

    The data are phase-rotated to the ML position ``fit.params[4:6]``; with
    ``position="marginalise"`` the position's Laplace factor ``|F_pos|^{-1/2}`` is
    included.  Normalised up to a constant common to all nodes.

    Returns
    -------
    ndarray, shape (ng, na)
    """
    p = fit.params
    dre = cells.rotated(p[4], p[5]).real
    t = (2 * np.pi * np.exp(la)) ** 2
    s = node_statistics(cells, dre, g1, g2, t)
    b, c = s[0], s[1]
    lz = log_flux_marginal(b, c, la, priors.size, priors.flux, priors.population,
                           params=params)
    if priors.position == "marginalise":
        det = np.maximum(s[2] * s[3] - s[4] ** 2, 1e-300)
        i0 = np.maximum(b / np.maximum(c, 1e-300), 1e-300)
        lz = lz - 0.5 * np.log(det) - 2.0 * np.log(i0)
    return lz


def log_likelihood_g(cells: Cells, fit: MLFit, g1, g2, priors: Priors, *,
                     params: LensfitParams = DEFAULT_PARAMS) -> np.ndarray:
    """``ln L̄(g)``: the likelihood marginalised over I0, α (and the position), shape (ng,)."""
    la, lw = alpha_nodes(fit, g1, g2, priors.size, params=params)
    lz = log_evidence(cells, fit, g1, g2, la, priors, params=params)
    return logsumexp(lz + lw, axis=1)


def posterior(cells: Cells, fit: MLFit, priors: Priors, *,
              params: LensfitParams = DEFAULT_PARAMS) -> Posterior:
    """Posterior mean and covariance of g by adaptive deterministic quadrature.

    ``ln L̄`` on ``n_g x n_g`` nodes over ± ``g_span_sigma`` of the ML's g covariance (in
    its eigenframe), a bicubic spline onto ``n_fine x n_fine``, times the ellipticity
    prior there, summed.

    Returns
    -------
    Posterior
    """
    from scipy.interpolate import RectBivariateSpline

    n, span, g_max = params.n_g, params.g_span_sigma, params.g_step_max
    p = fit.params
    nan = Posterior(np.full(2, np.nan), np.full((2, 2), np.nan), False)
    sg = fit.cov[2:4, 2:4]
    if not np.all(np.isfinite(fit.cov[1:4, 1:4])):
        return nan
    evals, evecs = np.linalg.eigh(sg)
    lmat = evecs * np.sqrt(np.maximum(evals, 1e-12))  # g = ĝ + L z
    zs = np.linspace(-span, span, n)
    z1, z2 = np.meshgrid(zs, zs, indexing="ij")
    zz = np.stack([z1.ravel(), z2.ravel()])
    gn = p[2:4, None] + lmat @ zz
    valid = np.hypot(gn[0], gn[1]) < g_max
    lbar = log_likelihood_g(cells, fit, np.where(valid, gn[0], 0.0),
                            np.where(valid, gn[1], 0.0), priors, params=params)
    ok = valid & np.isfinite(lbar)
    centre = n * n // 2
    if not ok[centre]:
        return nan
    # beyond |g| = g_step_max the model is undefined: the Laplace extrapolation (the prior
    # vanishes there or the node lies outside |g| < 1 and gets no weight)
    lbar = np.where(ok, lbar, lbar[centre] - 0.5 * np.sum(zz * zz, axis=0))
    lbar = np.maximum(lbar - lbar.max(), LOG_FLOOR)
    spl = RectBivariateSpline(zs, zs, lbar.reshape(n, n), kx=3, ky=3, s=0)
    zf = np.linspace(-span, span, params.n_fine)
    lf = spl(zf, zf).ravel()
    f1, f2 = np.meshgrid(zf, zf, indexing="ij")
    gf = p[2:4, None] + lmat @ np.stack([f1.ravel(), f2.ravel()])
    post = np.exp(lf - lf.max()) * priors.ellipticity.density(gf[0], gf[1])
    post[np.hypot(gf[0], gf[1]) >= 1.0] = 0.0
    norm = post.sum()
    if not (norm > 0 and np.isfinite(norm)):
        return nan
    mean = gf @ post / norm
    dg = gf - mean[:, None]
    return Posterior(mean, (dg * post) @ dg.T / norm, True)
