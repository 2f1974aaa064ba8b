"""lensfit's accuracy settings in one frozen object (GalSim's ``GSParams`` is the model).

:class:`LensfitParams` holds every tuning number of the fit: facet and cell sizes, the
fitting range, the quadrature grids and the Levenberg-Marquardt stopping rule.  The default
instance, :data:`DEFAULT_PARAMS`, is what radioshear's numbers were measured with; each
field says where its value comes from.  What a user chooses about the *model* (estimator,
priors, position, pixel window) stays an option of :class:`~radioshear.methods.lensfit.LensFit`.
"""

from __future__ import annotations

import dataclasses
import math

from ...errors import ConfigError

__all__ = ["LensfitParams", "DEFAULT_PARAMS"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class LensfitParams:
    """Accuracy settings of lensfit (all keyword-only; validated; immutable).

    Change one with ``dataclasses.replace(DEFAULT_PARAMS, n_g=11)``; ``repr`` evaluates
    back.  Derivations: ``docs/methods.md`` (lensfit).

    Attributes
    ----------
    facet_scales : float
        Facet side in units of the largest scale length the size prior allows: the long
        baselines' cell is ``Δu = 1/(facet_scales α_max)``, so ``2π α Δu ≤ 2π/16 = 0.39``
        (cells are smaller nearer the origin, :attr:`nest_eps`, which sets the accuracy).
        16: 14.3″ for the reference population.
    nest_eps : float
        Nested cells: below level 0 a cell's side is the power-of-two fraction of the facet
        cell in ``(nest_eps/2, nest_eps] x |k|_∞``.  The Fisher information on g lost to
        averaging is then 0.4 % for every scale length 0.12-3″ (it scales as
        ``nest_eps²``; 0.2 % at 0.1), i.e. the reduced and the full-data ML differ by
        ~0.06 σ; 4,000-5,000 cells for the default 8 h AA4 track.  0.14.
    k_min_fraction : float
        The refinement stops at ``|k| = k_min_fraction / (2π α_max)``: inside, the shape
        signal of the largest allowed source is < 1.5 % of |g| and its information is
        negligible.  0.1.
    alias_min_udelta : float
        Pixel-grid aliases are modelled in cells with ``|u| Δ`` or ``|v| Δ`` above this (u
        in wavelengths, Δ the pixel scale in radians); nearer the origin they are below
        1e-4.  0.05.
    alpha_fit_min_arcsec, alpha_fit_max_arcsec : float
        The ML scale length is kept in this range; an estimate at either end is flagged (a
        point source, or a source filling the facet).  0.01″ and 10″.
    flat_alpha_min_arcsec, flat_alpha_max_arcsec : float
        ``size_prior="flat"``: flat in ln α on this range.  0.01″ and 10″ (the fitting
        range).
    n_alpha_scan : int
        Log-spaced scale lengths of the initial profile-likelihood scan at g = 0, over
        ``[3 alpha_fit_min, alpha_fit_max / 3]``.  24 (a ratio of 1.3 between nodes: the
        start is well inside Levenberg-Marquardt's basin).
    lm_max_iter : int
        Levenberg-Marquardt: at most this many iterations (converged fits take 5-15).  60.
    lm_tol : float
        Converged when the predicted χ² decrease of a step is below this: the parameters
        are then within ~5e-5 σ of the minimum.  1e-9.
    g_step_max : float
        Largest |g| a Levenberg-Marquardt step may reach, and the edge of the posterior's g
        nodes (the model is singular at |g| = 1).  0.99.
    rail_g : float
        An ML |g| above this is "railing" (the likelihood wants a line): flagged.  0.95.
    regrid_offset_arcsec : float
        Re-grid, phase-rotated to the fitted position, when the ML offset exceeds this: the
        within-cell phase of an offset x changes the cell mean by ``½ (2π)² xᵀ C x`` ≤ 1e-4
        for x < 0.05″ at the default cell size.  0.05″.
    prune_chi2_budget : float
        The posterior drops the cells and alias terms that together could change χ² by
        less than this (:meth:`Cells.pruned`): a change of the likelihood surface below
        0.03 σ.  1e-3.
    n_g, g_span_sigma : int, float
        The likelihood in g is evaluated on an ``n_g x n_g`` grid (odd: the centre is the
        ML) spanning ± ``g_span_sigma`` of its Laplace approximation.  9 and 4.5: 81
        nodes, the posterior mean within 0.01 σ of a brute-force 121 x 121 grid.
    n_fine : int
        Side of the fine grid the bicubic spline interpolates ``ln L̄(g)`` onto, where the
        prior is applied.  81.
    n_alpha_nodes, alpha_span_sigma : int, float
        Trapezoid nodes in ln α per g node over the conditional mean ± ``alpha_span_sigma``
        conditional widths.  7 and 4.5: 1e-3 in ``ln L̄``, the same at every g to 1e-4.
    n_flux_nodes, flux_span_sigma : int, float
        Trapezoid nodes of the numerical flux integral (population flux prior or
        flux-dependent size prior) over ``B/C ± flux_span_sigma / √C``.  13 and 6.
    field_tol : float
        :func:`~radioshear.methods.lensfit.fit_field` stops iterating once no ML
        ellipticity moved by more than this many σ in a pass.  0.01.
    """

    facet_scales: float = 16.0
    nest_eps: float = 0.14
    k_min_fraction: float = 0.1
    alias_min_udelta: float = 0.05
    alpha_fit_min_arcsec: float = 0.01
    alpha_fit_max_arcsec: float = 10.0
    flat_alpha_min_arcsec: float = 0.01
    flat_alpha_max_arcsec: float = 10.0
    n_alpha_scan: int = 24
    lm_max_iter: int = 60
    lm_tol: float = 1e-9
    g_step_max: float = 0.99
    rail_g: float = 0.95
    regrid_offset_arcsec: float = 0.05
    prune_chi2_budget: float = 1e-3
    n_g: int = 9
    g_span_sigma: float = 4.5
    n_fine: int = 81
    n_alpha_nodes: int = 7
    alpha_span_sigma: float = 4.5
    n_flux_nodes: int = 13
    flux_span_sigma: float = 6.0
    field_tol: float = 0.01

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.type in ("int", int):
                if not isinstance(v, int) or isinstance(v, bool):
                    raise ConfigError(_name(f.name), v, "an integer")
            elif isinstance(v, bool) or not isinstance(v, (int, float)) \
                    or not math.isfinite(v):
                raise ConfigError(_name(f.name), v, "a finite number")
        for name in ("facet_scales", "nest_eps", "k_min_fraction", "alpha_fit_min_arcsec",
                     "flat_alpha_min_arcsec", "lm_tol", "regrid_offset_arcsec",
                     "g_span_sigma", "alpha_span_sigma", "flux_span_sigma"):
            _check(self, name, getattr(self, name) > 0, "a positive number")
        for name in ("alias_min_udelta", "prune_chi2_budget", "field_tol"):
            _check(self, name, getattr(self, name) >= 0, "a non-negative number")
        for name in ("n_alpha_scan", "n_fine", "n_alpha_nodes", "n_flux_nodes"):
            _check(self, name, getattr(self, name) >= 2, "an integer >= 2")
        _check(self, "lm_max_iter", self.lm_max_iter >= 1, "an integer >= 1")
        _check(self, "n_g", self.n_g >= 5 and self.n_g % 2 == 1,
               "an odd integer >= 5 (the centre node is the ML; a bicubic spline)")
        _check(self, "nest_eps", self.nest_eps <= 1.0, "in (0, 1]")
        _check(self, "alpha_fit_max_arcsec", self.alpha_fit_max_arcsec > self.alpha_fit_min_arcsec,
               f"> alpha_fit_min_arcsec ({self.alpha_fit_min_arcsec})")
        _check(self, "flat_alpha_max_arcsec",
               self.flat_alpha_max_arcsec > self.flat_alpha_min_arcsec,
               f"> flat_alpha_min_arcsec ({self.flat_alpha_min_arcsec})")
        _check(self, "g_step_max", 0.0 < self.g_step_max < 1.0, "in (0, 1)")
        _check(self, "rail_g", 0.0 < self.rail_g <= self.g_step_max,
               f"in (0, g_step_max = {self.g_step_max}]")

    @classmethod
    def from_spec(cls, spec) -> LensfitParams:
        """A :class:`LensfitParams` from itself, a dict of its fields, or None (defaults).

        Raises
        ------
        ConfigError
            ``lensfit.params`` for anything else or an unknown field.
        """
        if spec is None:
            return DEFAULT_PARAMS
        if isinstance(spec, cls):
            return spec
        if isinstance(spec, dict):
            known = {f.name for f in dataclasses.fields(cls)}
            unknown = sorted(set(spec) - known)
            if unknown:
                raise ConfigError("lensfit.params", spec,
                                  f"fields of LensfitParams (unknown: {', '.join(unknown)})")
            return cls(**spec)
        raise ConfigError("lensfit.params", spec, "a LensfitParams, a dict of its fields or None")


def _name(field: str) -> str:
    return f"lensfit.{field}"


def _check(params: LensfitParams, field: str, ok: bool, expected: str) -> None:
    if not ok:
        raise ConfigError(_name(field), getattr(params, field), expected)


#: The settings radioshear's lensfit numbers were measured with.
DEFAULT_PARAMS = LensfitParams()
