"""Joint fits of overlapping sources of a field (``fit_field(separation="joint")``).

Sources whose footprints overlap (:func:`overlap_groups`, :data:`GROUP_LINK_ALPHA`) are
fitted together: one facet at the group's flux-weighted centre holds the residual plus
every member's model, and a Levenberg-Marquardt fit (:func:`fit_group_ml`, the joint
normal equations of :func:`~.field_kernels.group_normal_equations`) moves all members'
``(I0, ln α, g1, g2, x, y)`` at once, in the visibility domain.  Each member's shape
error is then the marginal one (the joint Fisher matrix inverted), not the conditional
one of a fit with its neighbours held fixed (neighbour subtraction).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ...constants import ARCSEC_TO_RAD
from .cells import Cells
from .field_samples import FieldSamples, SourceModel
from .fit import (
    LM_LAMBDA_DOWN,
    LM_LAMBDA_MIN,
    LM_LAMBDA_SINGULAR,
    LM_LAMBDA_START,
    LM_LAMBDA_UP,
    LM_TRIES,
)
from .params import LensfitParams

__all__ = ["GROUP_LINK_ALPHA", "GroupFit", "overlap_groups", "fit_group_ml", "refit_group",
           "profile_overlap",
           "nearest_neighbour", "joint_models", "joint_fits", "SEPARATIONS",
           "check_separation"]

#: Two sources overlap when their distance is below ``GROUP_LINK_ALPHA (α_i + α_j) / 2``
#: (α the exponential scale lengths).  Derivation: the normalised overlap of two equal
#: exponential discs ``d`` apart, ``ρ(d/α) = <I_i, I_j> / (|I_i| |I_j|) = ∫ f(k)² J0(2π k
#: d) k dk / ∫ f(k)² k dk`` with ``f = (1 + (2π α k)²)^{-3/2}`` (:func:`profile_overlap`),
#: is 0.51 at 2α, 0.14 at 4α, 0.030 at 6α and falls to 0.01 at ``d = 7.37 α``: beyond
#: it a neighbour's model is within 1 % of orthogonal to the source's, and the
#: variance a joint fit adds to a parameter (``1/(1 - ρ²)``) is below 1e-4.
GROUP_LINK_ALPHA = 7.37


def profile_overlap(d_over_alpha: float) -> float:
    """``ρ(d/α)`` of :data:`GROUP_LINK_ALPHA`: the normalised overlap of two exponentials."""
    from scipy.integrate import quad
    from scipy.special import j0

    num = quad(lambda y: (1.0 + y * y) ** -3 * j0(d_over_alpha * y) * y, 0.0, 200.0,
               limit=2000)[0]
    return float(num / 0.25)  # ∫ (1 + y²)^-3 y dy = 1/4


def overlap_groups(lm: np.ndarray, alpha_rad: np.ndarray) -> list[np.ndarray]:
    """Friends-of-friends groups of overlapping sources (:data:`GROUP_LINK_ALPHA`).

    Parameters
    ----------
    lm : ndarray, shape (nsrc, 2)
        Positions, direction cosines.
    alpha_rad : ndarray, shape (nsrc,)
        Scale lengths, radians (NaN: a source without a model, never linked).

    Returns
    -------
    list of ndarray of int
        The groups of two or more members (indices, ascending), in order of their first.
    """
    from scipy.spatial import cKDTree

    n = len(lm)
    parent = np.arange(n)

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    a = np.where(np.isfinite(alpha_rad), alpha_rad, 0.0)
    if n > 1 and np.any(a > 0):
        for i, j in sorted(cKDTree(lm).query_pairs(GROUP_LINK_ALPHA * float(a.max()))):
            if a[i] > 0 and a[j] > 0 and math.dist(lm[i], lm[j]) < \
                    GROUP_LINK_ALPHA * 0.5 * (a[i] + a[j]):
                parent[root(j)] = root(i)
    roots = np.array([root(i) for i in range(n)], int)
    out = [np.flatnonzero(roots == r) for r in dict.fromkeys(roots.tolist())]
    return [g for g in out if g.size > 1]


def nearest_neighbour(src: np.ndarray, beyond: float = 0.0) -> np.ndarray:
    """Distance from each source to its nearest other one farther than ``beyond``.

    Parameters
    ----------
    src : ndarray, shape (nsrc, 2)
        ``(l, m)`` direction cosines.
    beyond : float
        Radians; closer neighbours are passed over (0: the nearest of all).

    Returns
    -------
    ndarray, shape (nsrc,)
        Radians; inf where there is none.
    """
    src = np.asarray(src, float)
    out = np.full(len(src), np.inf)
    for i in range(len(src)):
        d = np.hypot(*(src - src[i]).T)
        d = d[(d > beyond) & (np.arange(len(src)) != i)]
        if d.size:
            out[i] = d.min()
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class GroupFit:
    """A joint ML fit of a group (:func:`fit_group_ml`).

    Attributes
    ----------
    params : ndarray, shape (nmem, 6)
        Per member as :attr:`~.fit.MLFit.params` (position relative to the facet centre).
    cov : ndarray, shape (6 nmem, 6 nmem)
        The inverse of the joint Fisher matrix (NaN when singular).
    chi2 : float
    n_iter : int
    converged : bool
    """

    params: np.ndarray
    cov: np.ndarray
    chi2: float
    n_iter: int
    converged: bool

    def member_err(self, j: int) -> np.ndarray:
        """Marginal errors of member ``j``'s six parameters, shape (6,)."""
        return np.sqrt(np.abs(np.diag(self.cov)[6 * j:6 * j + 6]))


def _equations(cells: Cells, p: np.ndarray):
    from .field_kernels import group_normal_equations

    npar = p.size
    jtj, jtr = np.empty((npar, npar)), np.empty(npar)
    chi2 = group_normal_equations(*cells.arrays(), np.ascontiguousarray(cells.data.real),
                                  np.ascontiguousarray(cells.data.imag),
                                  *cells.alias_arrays(), np.ascontiguousarray(p), jtj, jtr)
    return chi2, jtj, jtr


def _bounded(q: np.ndarray, params: LensfitParams) -> np.ndarray:
    """Each member's ``ln α`` in the fitting range and ``|g| ≤ g_step_max`` (as fit_ml)."""
    lo = math.log(params.alpha_fit_min_arcsec * ARCSEC_TO_RAD)
    hi = math.log(params.alpha_fit_max_arcsec * ARCSEC_TO_RAD)
    q[:, 1] = np.clip(q[:, 1], lo, hi)
    gm = np.hypot(q[:, 2], q[:, 3])
    big = gm > params.g_step_max
    q[big, 2:4] *= (params.g_step_max / gm[big])[:, None]
    return q


#: A joint fit may take this many times ``params.lm_max_iter`` iterations: ``6 nmem``
#: coupled parameters whose valley (one member's flux and size against its
#: neighbour's) the LM steps follow slowly.
GROUP_LM_ITER_FACTOR = 4


def fit_group_ml(cells: Cells, start: np.ndarray, params: LensfitParams) -> GroupFit:
    """Levenberg-Marquardt on every member's ``(I0, ln α, g1, g2, x, y)`` at once.

    :func:`~.fit.fit_ml`'s iteration (Marquardt's diagonal scaling, its λ schedule and
    bounds, converged when a step's predicted χ² decrease is below ``params.lm_tol``, at
    most :data:`GROUP_LM_ITER_FACTOR` ``params.lm_max_iter`` iterations) on the joint
    normal equations.

    Parameters
    ----------
    cells : Cells
        The group's facet: residual plus every member's model.
    start : ndarray, shape (nmem, 6)
    params : LensfitParams

    Returns
    -------
    GroupFit
    """
    p = np.array(start, float)
    chi2, jtj, jtr = _equations(cells, p)
    lam, converged, it = LM_LAMBDA_START, False, 0
    for it in range(1, GROUP_LM_ITER_FACTOR * params.lm_max_iter + 1):  # noqa: B007
        d = np.sqrt(np.maximum(np.diag(jtj), 1e-300))
        a, rhs = jtj / np.outer(d, d), jtr / d
        step_ok = False
        for _ in range(LM_TRIES):
            try:
                delta = np.linalg.solve(a + lam * np.eye(p.size), rhs) / d
            except np.linalg.LinAlgError:
                lam *= LM_LAMBDA_SINGULAR
                continue
            q = _bounded(p + delta.reshape(p.shape), params)
            chi2_q, jtj_q, jtr_q = _equations(cells, q)
            if np.isfinite(chi2_q) and chi2_q <= chi2:
                pred = float(2 * delta @ jtr - delta @ jtj @ delta)
                p, chi2, jtj, jtr = q, chi2_q, jtj_q, jtr_q
                lam = max(lam / LM_LAMBDA_DOWN, LM_LAMBDA_MIN)
                step_ok = True
                break
            lam *= LM_LAMBDA_UP
        if not step_ok:
            converged = bool(np.all(np.isfinite(jtr)))
            break
        if pred < params.lm_tol:
            converged = True
            break
    try:
        cov = np.linalg.inv(jtj)
    except np.linalg.LinAlgError:
        cov = np.full_like(jtj, np.nan)
    return GroupFit(params=p, cov=cov, chi2=float(chi2), n_iter=it, converged=converged)


#: Margin on the smallest member's scale length of a group's facet
#: (:meth:`~.field_samples.FieldSamples.signal_cells`): the single fits' posterior margin
#: (``field.FACET_ALPHA_MARGIN`` times its fifth to spare).
GROUP_ALPHA_MARGIN = 1.5


def refit_group(field: FieldSamples, members: list[SourceModel],
                params: LensfitParams) -> tuple[GroupFit, list[SourceModel | None], tuple]:
    """The joint ML fit of one group on the field; its models swapped into the residual.

    The facet is centred at the members' flux-weighted mean position and holds every
    member's signal at :data:`GROUP_ALPHA_MARGIN`; the fit starts from ``members``.  A
    member whose fitted flux is not positive keeps its old model.

    Returns
    -------
    fit : GroupFit
    models : list of SourceModel
        The members' new models (in the residual now).
    centre : (float, float)
        ``(l0, m0)`` of the facet.
    """
    f = np.array([m.flux_jy for m in members])
    l0 = float(np.sum(f * [m.l_rad for m in members]) / f.sum())
    m0 = float(np.sum(f * [m.m_rad for m in members]) / f.sum())
    k = max(field.signal_cells(m, GROUP_ALPHA_MARGIN) for m in members)
    field.add(members, [1.0] * len(members))
    cells = field.cells(l0, m0, None, k)
    start = np.array([[m.flux_jy, m.ln_alpha, m.g1, m.g2, l0 - m.l_rad, m.m_rad - m0]
                      for m in members])
    fit = fit_group_ml(cells, start, params)
    new = []
    for j, old in enumerate(members):
        p = fit.params[j]
        ok = np.all(np.isfinite(p)) and p[0] > 0
        new.append(SourceModel(float(p[0]), float(p[1]), float(p[2]), float(p[3]),
                               l0 - float(p[4]), m0 + float(p[5])) if ok else old)
    field.add(new, [-1.0] * len(new))
    return fit, new, (l0, m0)


#: The separations of :func:`~.field.fit_field` (its ``separation``).
SEPARATIONS = ("subtract", "facet", "joint")


def check_separation(separation) -> None:
    """Raise :class:`~radioshear.errors.ConfigError` (``fit_field.separation``) unless
    ``separation`` is one of :data:`SEPARATIONS`."""
    from ...errors import ConfigError

    if separation not in SEPARATIONS:
        raise ConfigError("fit_field.separation", separation, " or ".join(SEPARATIONS))


def joint_models(field: FieldSamples, method, src: np.ndarray, models: list,
                 fitted: np.ndarray) -> dict:
    """Every overlapping group of the field refitted jointly (:func:`refit_group`).

    ``models`` (and ``fitted``) are updated in place and the residual with them; a
    member without a model is left out of its group.

    Returns
    -------
    dict
        Member index -> ``(GroupFit, its row in the fit, group size, seconds per member)``.
    """
    import time

    lm = np.array([(m.l_rad, m.m_rad) if m is not None else tuple(src[j])
                   for j, m in enumerate(models)])
    alpha = np.array([math.exp(m.ln_alpha) if m is not None else np.nan for m in models])
    out = {}
    for group in overlap_groups(lm, alpha):
        t0 = time.perf_counter()
        fit, new, _centre = refit_group(field, [models[j] for j in group], method.params)
        spent = (time.perf_counter() - t0) / len(group)
        for row, j in enumerate(group):
            models[j], fitted[j] = new[row], True
            out[int(j)] = (fit, row, len(group), spent)
    return out


def joint_fits(fits: list, joint: dict, method) -> list:
    """The reported results with each group member's shape from its joint fit.

    e1, e2 are the joint ML ``g``, their errors the marginal ones (the joint Fisher
    matrix inverted); the member's own fit (on the residual of the joint models) keeps
    its flags and ``extra``, its conditional errors as ``e1_cond_err``, ``e2_cond_err``.
    A group that did not converge flags its members ``MEASUREMENT_FAILED``; the weight
    is :func:`~.priors.lensfit_weight` of the marginal variance.
    """
    from ...errors import Flag
    from .priors import lensfit_weight

    out = list(fits)
    for j, (fit, row, size, spent) in joint.items():
        r = fits[j]
        p, err = fit.params[row], fit.member_err(row)
        flag = Flag(r.flag)
        if not fit.converged or math.hypot(p[2], p[3]) > method.params.rail_g \
                or not np.all(np.isfinite(err)):
            flag |= Flag.MEASUREMENT_FAILED
        var = 0.5 * (err[2] ** 2 + err[3] ** 2)
        extra = dict(r.extra, group_size=float(size), e1_cond_err=r.e1_err,
                     e2_cond_err=r.e2_err, group_iterations=float(fit.n_iter))
        out[j] = dataclasses.replace(
            r, e1=float(p[2]), e2=float(p[3]), e1_err=float(err[2]), e2_err=float(err[3]),
            flag=int(flag), weight=lensfit_weight(var, method.eprior) if flag == Flag.OK
            else 0.0, extra=extra, seconds=r.seconds + spent)
    return out
