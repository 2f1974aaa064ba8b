r"""``lensfit``: Bayesian exponential-profile fitting in the visibility domain (RadioLensfit).

RadioLensfit (Rivi et al. 2016; Rivi & Miller 2018; reference section 3.1.2) fits an
exponential (Sérsic n = 1) galaxy model directly to the visibilities.  This is radioshear's
implementation: the same model and likelihood, the data reduced to a source-sized uv grid,
the nuisance parameters marginalised analytically or by deterministic quadrature, and both
a posterior-mean and a maximum-likelihood ellipticity for every source.

Model
-----
RadioLensfit writes (with the Measurement Set sign, ``e^{+2πi ...}``)

.. math::
    v(\mathbf k) = \frac{I_0\, e^{2πi(ul + vm + w(n-1))}}
                        {\left(1 + (2π α)^2 |\tilde A^{-T} \mathbf k|^2\right)^{3/2}},\qquad
    \tilde A = \begin{pmatrix} 1 - ε_1 & -ε_2 \\ -ε_2 & 1 + ε_1 \end{pmatrix}.

In radioshear's convention (:mod:`radioshear.conventions`, ``V = Σ I e^{-2πi(...)}``) the
phase changes sign, ``k = (k_x, k_y) = (-u, v)`` in the (West, North) frame, and
``\tilde A = \sqrt{1 - |g|^2}\, S^{-1}(g)`` with ``S`` GalSim's shear matrix
(:func:`radioshear.observation.predict.shear_matrix`) and **ε = g, the reduced shear**:
``\tilde A^{-T} k = S k / \sqrt{1 - |g|^2}``.  RadioLensfit's ``Ã`` is therefore not
area-preserving -- its α is ``\sqrt{1 - |g|^2}`` times the circularised scale length.  Here
``S`` (det 1) is used, so α is the scale length of the circular profile before shearing,
the quantity the population's size prior describes (``hlr = 1.678 α``), and the model is
exactly :func:`~radioshear.observation.predict.predict_exponential`.  No conversion of the
ellipticity is needed: the estimate is g in the package's convention.

Simulated observations are pixel images (GalSim ``drawImage`` integrates over the pixel;
the visibilities are the pixel centres' delta functions).  Their Fourier transform is
``Σ_n F(k + n/Δ) P(k + n/Δ)``: the profile's times the pixel window
``P(u, v) = sinc(u Δ) sinc(v Δ)`` (Δ the pixel scale), repeated with period ``1/Δ``.
``pixel_window="auto"`` models both (the main term and the nearest aliases,
:func:`_pixel_window`) when the observation is such a simulation (``Observation.true_image``
is set); without the window an hlr = 0.2″ source is fitted ~4 % rounder, without the
aliases its ellipticity is off by ~0.5 %.  Real data (a Measurement Set) get neither.

Data reduction (faceting)
-------------------------
All samples (rows x channels) are phase-rotated to the source position (exact, with the
w-term), folded to the half plane (``V(-k) = V(k)*``, by cell, so that the grid keeps the
symmetry of the full plane) and averaged into square cells: per cell the inverse-variance
weighted mean ``d̄``, its variance ``1 / Σ σ⁻²`` on each of Re and Im, the weighted
centroid ``k̄`` and the weighted covariance ``C`` of the samples about it.
``Σ w |d - m|² = Σ_cells W |d̄ - m̄|² + const`` exactly when ``m̄`` is the weighted cell
mean of the model; that mean is evaluated at the centroid to second order,
``m̄ = m(k̄) + ½ tr(C ∇²m)`` (:mod:`~radioshear.methods.lensfit_kernels`), an error of
fourth order in the cell size.

The cells are *nested*: on long baselines they are the facet's, ``Δu = 1 / facet``
(``facet = FACET_SCALES x α_max``, 14.3″ for the reference population); nearer the origin
their side halves level by level so that it stays within ``(NEST_EPS/2, NEST_EPS] x |k|_∞``.
What averaging loses is the sub-cell structure of the model; on a regular grid of facet
cells that costs 15 % of the Fisher information on g for α = 0.9″ (the dense short
baselines, where the model's quadrupole varies across every cell), with nested cells
0.4 % for every α from 0.12″ to 3″ (``NEST_EPS`` = 0.14), so the reduced ML is within
~0.06 σ of the full-data ML.  The default SKA-Mid AA4 track (1,853,376 samples) becomes
about 4,000-5,000 cells; ``tests/test_lensfit.py`` compares the reduced likelihood, its
maximum and the cell means with the direct sum over the raw samples.  For the posterior
the cells and alias terms that carry no signal are dropped (:meth:`Cells.pruned`, a χ²
budget of :data:`PRUNE_CHI2_BUDGET`).

Likelihood and marginalisation
------------------------------
``-2 ln L = Σ_cells W |d̄ - I0 s(α, g, x)|²`` (Gaussian noise, σ per sample on each of
Re and Im, cells independent).

* **Flux** -- the model is linear in ``I0``: with ``B = Σ W Re(d̄* s)`` and ``C = Σ W s²``,
  ``∫ dI0 L = e^{B²/2C} \sqrt{2π/C}\, Φ(B/\sqrt C)`` for the flat prior ``I0 ≥ 0``
  (``flux_prior="flat"``, default); ``"population"``: the population's power law
  ``p(I0) ∝ I0^{flux_index}`` on ``[flux_min, flux_max]``, integrated numerically
  (trapezoid on ``B/C ± 6/\sqrt C``, :data:`N_FLUX_NODES` nodes).
* **Position** -- the ML position (Levenberg-Marquardt, below) is used for the phase
  rotation; it is marginalised with the Laplace approximation, exact for this model to
  second order because the position's Fisher block decouples from (I0, α, g) (the
  derivative in position is odd in k, the others even): factor
  ``|F_pos(I0, α, g)|^{-1/2}``, ``F_pos = (2π)² I0² Σ W s² k kᵀ``.  ``position="fixed"``
  drops it and keeps the source where it was put.
* **Scale length** -- numerically with the population's size prior
  (``size_prior="population"``): ``ln α`` normal, truncated as the population is
  (``"reference"``: from the half-light radius, ``"radiolensfit"``: flux-dependent mean
  ``-0.93 + 0.33 ln(I0/µJy)``, then inside the flux integral); ``"flat"``: flat in ln α on
  ``[0.01″, 10″]``.  Per g node the integral runs over ``ln α`` in ``μ(g) ± 4.5 σ(g)`` (the
  conditional Laplace mean and width) cut to the prior's support, :data:`N_ALPHA_NODES`
  trapezoid nodes: 1e-3 in ``ln L̄``, nearly the same at every g because the nodes follow
  the conditional mean (its slope across 1 σ in g is ~1e-4).
* **Ellipticity** -- ``L̄(g)`` is evaluated on an ``N_G x N_G`` grid that spans ±4.5 σ of
  the likelihood's Laplace approximation in its eigenframe, interpolated in ``ln L̄`` by a
  bicubic spline onto a fine ``N_FINE x N_FINE`` grid, multiplied by the ellipticity prior
  there and summed: the posterior mean, its covariance.  This deterministic adaptive
  quadrature replaces RadioLensfit's adaptive sampling: the likelihood is smooth and
  evaluated exactly at the nodes; the prior (the Tunbridge cusp at g = 0 and its cut-off)
  is applied on the fine grid, where interpolation error does not enter.  It never fails
  to converge and costs a fixed number (567) of likelihood evaluations; against a
  brute-force 121 x 121 grid its mean agrees to 0.01 σ (``tests/test_lensfit.py``).
  ``ellipticity_prior="population"`` is the population's Tunbridge prior as a density in
  g (with the χ → g Jacobian when the population draws distortions); ``"flat"``: uniform
  on ``|g| < 1``.

Estimators
----------
``estimator="ml"`` (default): the maximum-likelihood g of the full six-parameter model
``(I0, ln α, g1, g2, x, y)`` (Levenberg-Marquardt on the cells, analytic Jacobian), errors
from the inverse Fisher matrix.  No prior: to first order unbiased, what a shear
measurement wants.  ``estimator="mean"``: the posterior mean and its covariance, the
reference's RadioLensfit (its prior-weighted mean shrinks ellipticities, m < 0 per source).
With ``both=True`` (default) the other estimator is computed as well and stored in
``extra`` (``e1_ml``, ``e1_mean``, ...), so one run benchmarks both.

Weight
------
lensfit's (Miller et al. 2013, eq. 8): ``w = [σ² e_max² / (e_max² - 2σ²) + e_rms²]⁻¹`` with
σ² the estimator's per-component variance (half the trace of its covariance), ``e_rms``
the prior's rms per component and ``e_max`` its largest |g|; 0 when ``2σ² ≥ e_max²`` or
the source is flagged.

Flags
-----
Every source gets an estimate and its errors whenever the likelihood could be evaluated;
a flag says why it should not be trusted (weight 0): ``NO_SIGNAL`` -- flux SNR
``I0 / σ(I0)`` below ``min_snr`` (or no positive flux); ``NON_FINITE`` -- non-finite
visibilities or σ were skipped; ``MEASUREMENT_FAILED`` -- the fit railed (``|g| >``
:data:`RAIL_G`), the size ran to the edge of the fitting range, Levenberg-Marquardt did
not converge, or the posterior could not be normalised.

Multi-source fields
-------------------
:func:`fit_field` fits several well-separated sources of one pointing (RadioLensfit's
faceting, Rivi et al. 2019): each source's samples are phase-rotated to it and gridded on
its own facet after the other sources' current models are subtracted; up to three
passes.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from scipy.special import log_ndtr, ndtr

from ..config import PopulationConfig
from ..constants import (
    ARCSEC_TO_RAD,
    EXPONENTIAL_HLR_PER_SCALE,
    SPEED_OF_LIGHT,
    UJY_TO_JY,
)
from ..errors import ConfigError, Flag
from .base import ShapeMethod, ShapeResult
from .registry import register

__all__ = ["LensFit", "FitResult", "Cells", "Priors", "SizePrior", "EllipticityPrior",
           "reduce_visibilities", "log_evidence", "log_likelihood_g", "fit_field",
           "radec_to_lm", "ESTIMATORS", "FACET_SCALES", "NEST_EPS"]

ESTIMATORS = ("ml", "mean")
FLUX_PRIORS = ("flat", "population")
SIZE_PRIORS = ("population", "flat")
ELLIPTICITY_PRIORS = ("population", "flat")
POSITIONS = ("marginalise", "fixed")

#: Facet side in units of the largest scale length the size prior allows: the long
#: baselines' cell ``Δu = 1/(FACET_SCALES α_max)``, ``2π α Δu ≤ 2π/16 = 0.39`` (cells are
#: smaller nearer the origin, :data:`NEST_EPS`, which is what sets the accuracy).
FACET_SCALES = 16.0
#: Scale lengths of the ML fit are kept in ``[ALPHA_FIT_MIN, ALPHA_FIT_MAX]`` arcsec; an
#: estimate at either end is flagged (a point source or a source filling the facet).
ALPHA_FIT_MIN_ARCSEC = 0.01
ALPHA_FIT_MAX_ARCSEC = 10.0
#: ``size_prior="flat"``: flat in ln α on this range, arcsec.
FLAT_ALPHA_RANGE_ARCSEC = (0.01, 10.0)
#: Nested cells: below level 0 a cell's side is the power-of-two fraction of the facet cell
#: in ``(NEST_EPS/2, NEST_EPS] x |k|_∞``.  The Fisher information on g lost to averaging
#: is then 0.4 % for every scale length 0.12-3″ (it scales as ``NEST_EPS²``; 0.2 % at 0.1),
#: i.e. the reduced and the full-data ML differ by ~0.06 σ; 4,000-5,000 cells for the
#: default 8 h AA4 track.
NEST_EPS = 0.14
#: The refinement stops at ``|k| = K_MIN_FRACTION / (2π α_max)``: inside, the shape signal
#: of the largest allowed source is < 1.5 % of |g| and its information is negligible.
K_MIN_FRACTION = 0.1
#: Pixel-grid aliases are modelled in cells with ``|u| Δ`` or ``|v| Δ`` above this (u in
#: wavelengths, Δ the pixel scale in radians); nearer the origin they are below 1e-4.
ALIAS_MIN_UDELTA = 0.05
#: The posterior drops the cells and alias terms that together could change χ² by less than
#: this (:meth:`Cells.pruned`): "only the cells that carry signal", a change of the
#: likelihood surface below 0.03 σ.
PRUNE_CHI2_BUDGET = 1e-3
#: An ML |g| above this is "railing" (the likelihood wants a line): flagged.
RAIL_G = 0.95
#: Largest |g| a Levenberg-Marquardt step may reach (the model is singular at |g| = 1).
G_STEP_MAX = 0.99
#: Re-grid, phase-rotated to the fitted position, when the ML offset exceeds this
#: (arcsec): the within-cell phase of an offset x changes the cell mean by
#: ``½ (2π)² xᵀ C x`` ≤ 1e-4 for x < 0.05″ at the default cell size.
REGRID_OFFSET_ARCSEC = 0.05
#: :func:`fit_field` stops iterating once no ellipticity moved by more than this many σ.
FIELD_TOL = 0.01
#: Nodes of the quadratures (module docstring).
N_G = 9
G_SPAN_SIGMA = 4.5
N_ALPHA_NODES = 7
ALPHA_SPAN_SIGMA = 4.5
N_FLUX_NODES = 13
FLUX_SPAN_SIGMA = 6.0
N_FINE = 81
#: Scale lengths of the initial profile-likelihood scan at g = 0 (arcsec, log-spaced).
N_ALPHA_SCAN = 24
#: Levenberg-Marquardt: at most this many iterations; converged when the predicted χ²
#: decrease of a step is below ``LM_TOL`` (the parameters are then within ~5e-5 σ of the
#: minimum).
LM_MAX_ITER = 60
LM_TOL = 1e-9


# --- priors ------------------------------------------------------------------------------
def _population(spec) -> PopulationConfig:
    if spec is None:
        return PopulationConfig()
    if isinstance(spec, PopulationConfig):
        return spec
    if isinstance(spec, str):
        if spec not in ("reference", "radiolensfit"):
            raise ConfigError("lensfit.population", spec,
                              "a PopulationConfig, a dict of its fields, 'reference' or "
                              "'radiolensfit'")
        return PopulationConfig(size_preset=spec)
    if isinstance(spec, dict):
        try:
            return PopulationConfig(**spec)
        except TypeError as exc:
            raise ConfigError("lensfit.population", spec,
                              f"the fields of a PopulationConfig ({exc})") from None
    raise ConfigError("lensfit.population", spec, "a PopulationConfig, a dict or a preset name")


class SizePrior:
    """Prior on ``ln α`` (α in radians), possibly depending on the flux.

    Parameters
    ----------
    kind : {"population", "flat"}
    population : PopulationConfig
    """

    def __init__(self, kind: str, population: PopulationConfig):
        self.kind = kind
        p = population
        if kind == "flat":
            lo, hi = FLAT_ALPHA_RANGE_ARCSEC
            self.flux_dependent = False
            self.lo, self.hi = math.log(lo * ARCSEC_TO_RAD), math.log(hi * ARCSEC_TO_RAD)
        elif p.size_preset == "reference":
            k = EXPONENTIAL_HLR_PER_SCALE
            self.flux_dependent = False
            self.mu = math.log(p.hlr_median_arcsec / k * ARCSEC_TO_RAD)
            self.sigma = p.hlr_sigma_ln
            self.lo = math.log(p.hlr_min_arcsec / k * ARCSEC_TO_RAD)
            self.hi = math.log(p.hlr_max_arcsec / k * ARCSEC_TO_RAD)
        else:  # radiolensfit: ln(α/arcsec) ~ N(a + b ln(I0/µJy), σ²)
            self.flux_dependent = True
            self.intercept, self.slope = p.rlf_intercept, p.rlf_slope
            self.sigma = p.rlf_sigma
            self.lo = math.log(p.rlf_alpha_min_arcsec * ARCSEC_TO_RAD)
            self.hi = math.log(p.rlf_alpha_max_arcsec * ARCSEC_TO_RAD)

    @property
    def alpha_max_rad(self) -> float:
        return math.exp(self.hi)

    def logpdf(self, ln_alpha, flux_jy=None):
        """``ln p(ln α [| I0])`` (normalised on the support; -inf outside).

        Parameters
        ----------
        ln_alpha : ndarray
            ln(α / rad).
        flux_jy : ndarray or None
            Flux broadcastable against ``ln_alpha`` (needed when :attr:`flux_dependent`).
        """
        la = np.asarray(ln_alpha, float)
        inside = (la >= self.lo) & (la <= self.hi)
        if self.kind == "flat":
            out = np.full(la.shape, -math.log(self.hi - self.lo))
        else:
            if self.flux_dependent:
                fl = np.maximum(np.asarray(flux_jy, float), 1e-3 * UJY_TO_JY)
                mu = (self.intercept + self.slope * np.log(fl / UJY_TO_JY)
                      + math.log(ARCSEC_TO_RAD))
            else:
                mu = self.mu
            z = (la - mu) / self.sigma
            norm = ndtr((self.hi - mu) / self.sigma) - ndtr((self.lo - mu) / self.sigma)
            out = (-0.5 * z * z - math.log(self.sigma * math.sqrt(2 * math.pi))
                   - np.log(np.maximum(norm, 1e-300)))
        return np.where(inside, out, -np.inf)


class EllipticityPrior:
    """2-D density of g (unnormalised), isotropic.

    ``"population"``: the Tunbridge et al. (2016) modulus prior of the population
    (``p(e) ∝ e cos²(πe/2) exp(-(2e/B)^C)``, ``e ≤ e_max``); with
    ``ellipticity_is_distortion`` the modulus is a distortion χ and the density in g carries
    the Jacobian of ``χ = 2g/(1 + |g|²)``: ``p(g) ∝ p_e(χ(|g|)) χ'(|g|) / |g|``.
    ``"flat"``: uniform on ``|g| < 1``.
    """

    def __init__(self, kind: str, population: PopulationConfig):
        self.kind = kind
        self.b = population.ellipticity_b
        self.c = population.ellipticity_c
        self.distortion = population.ellipticity_is_distortion
        emax = population.ellipticity_max
        if kind == "flat":
            self.g_max = 1.0
        elif self.distortion:
            self.g_max = emax / (1.0 + math.sqrt(1.0 - emax * emax))
        else:
            self.g_max = emax
        self.emax_modulus = emax
        r = np.linspace(0.0, self.g_max, 4001)[1:-1]
        p = self.density(r, np.zeros_like(r)) * r
        self.rms = float(np.sqrt(0.5 * np.sum(p * r * r) / np.sum(p)))  # per component

    def density(self, g1, g2):
        """Unnormalised density at ``(g1, g2)`` (arrays), 0 outside the support."""
        r = np.hypot(g1, g2)
        if self.kind == "flat":
            return np.where(r < 1.0, 1.0, 0.0)
        if self.distortion:
            rr = np.minimum(r, 0.999999)
            e = 2.0 * rr / (1.0 + rr * rr)
            jac = 4.0 * (1.0 - rr * rr) / (1.0 + rr * rr) ** 3  # (e / r) χ'(r)
        else:
            e = r
            jac = 1.0
        val = np.cos(0.5 * np.pi * e) ** 2 * np.exp(-((2.0 * e / self.b) ** self.c)) * jac
        return np.where(r < self.g_max, val, 0.0)


# --- data reduction ----------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class Cells:
    """Visibilities reduced to a half-plane uv grid (module docstring).

    Attributes
    ----------
    u, v : ndarray, shape (ncell,)
        Weighted centroids of the samples in each cell, wavelengths (``v ≥ 0``).
    cuu, cuv, cvv : ndarray, shape (ncell,)
        Weighted covariance of the samples about the centroid, wavelengths².
    w : ndarray, shape (ncell,)
        ``Σ 1/σ²``, Jy⁻²: the cell mean has variance ``1/w`` on each of Re and Im.
    data : ndarray, shape (ncell,), complex128
        Weighted mean visibility (phase-rotated to ``(l0, m0)``), Jy.
    pw : ndarray, shape (ncell,)
        Pixel-window factor of the model (ones without one).
    du : float
        Cell side, wavelengths.
    aptr : ndarray, shape (ncell + 1,), int64
        Alias terms of cell k are ``aptr[k]:aptr[k+1]`` of ``au, av, apw``: the model
        repeated at the centroid shifted by a multiple of ``1/Δ`` (the pixel grid's
        aliases), times its pixel window there.
    au, av, apw : ndarray, shape (nalias,)
    scatter : float
        ``Σ_samples w |d - d̄_cell|²``: the constant that makes the cell χ² the raw one.
    l0, m0 : float
        Direction cosines the samples were rotated to.
    n_used, n_flagged, n_nonfinite : int
        Samples gridded, skipped as flagged (σ = inf or ≤ 0), skipped as non-finite.
    """

    u: np.ndarray
    v: np.ndarray
    cuu: np.ndarray
    cuv: np.ndarray
    cvv: np.ndarray
    w: np.ndarray
    data: np.ndarray
    pw: np.ndarray
    du: float
    aptr: np.ndarray
    au: np.ndarray
    av: np.ndarray
    apw: np.ndarray
    scatter: float
    l0: float
    m0: float
    n_used: int
    n_flagged: int
    n_nonfinite: int

    @property
    def n_cells(self) -> int:
        return self.u.shape[0]

    def arrays(self):
        """``(u, v, cuu, cuv, cvv, pw, w)`` contiguous float64, for the kernels."""
        return self.u, self.v, self.cuu, self.cuv, self.cvv, self.pw, self.w

    def alias_arrays(self):
        """``(aptr, au, av, apw)`` for the kernels."""
        return self.aptr, self.au, self.av, self.apw

    def rotated(self, x_rad: float, y_rad: float) -> np.ndarray:
        """Cell data with the phase of a source at ``(x, y)`` (West, North) removed."""
        psi = 2.0 * np.pi * (self.u * x_rad - self.v * y_rad)
        return self.data * np.exp(-1j * psi)

    def subset(self, cells: np.ndarray, aliases: np.ndarray) -> Cells:
        """A copy with the cells and alias entries where the masks are True.

        Parameters
        ----------
        cells : ndarray, shape (ncell,), bool
        aliases : ndarray, shape (nalias,), bool
            Entries of dropped cells are dropped whatever their mask says.
        """
        owner = np.repeat(np.arange(self.n_cells), np.diff(self.aptr))
        aliases = aliases & cells[owner]
        aptr = np.zeros(int(cells.sum()) + 1, np.int64)
        aptr[1:] = np.cumsum(np.bincount(owner[aliases], minlength=self.n_cells)[cells])
        c = np.ascontiguousarray
        return dataclasses.replace(
            self, u=c(self.u[cells]), v=c(self.v[cells]), cuu=c(self.cuu[cells]),
            cuv=c(self.cuv[cells]), cvv=c(self.cvv[cells]), w=c(self.w[cells]),
            data=c(self.data[cells]), pw=c(self.pw[cells]), aptr=aptr,
            au=c(self.au[aliases]), av=c(self.av[aliases]), apw=c(self.apw[aliases]))

    def pruned(self, params, ln_alpha_min: float, budget: float) -> Cells:
        """Drop the cells and alias terms that carry least signal of a source near ``params``.

        Terms ``I0 P f(k)`` (at ``ln_alpha_min``, the smallest scale length -- the widest
        model in k -- that will be evaluated, and the ML g) are dropped, smallest first,
        while the dropped ``Σ W (I0 term)²`` -- the χ² they could change -- stays below
        ``budget`` (cells and aliases share it).  A dropped cell takes its alias terms.
        """
        a, b, c = _abc_numpy(params[2], params[3])
        t = (2 * np.pi * math.exp(ln_alpha_min)) ** 2
        owner = np.repeat(np.arange(self.n_cells), np.diff(self.aptr))
        main = params[0] * self.pw / (1.0 + t * (a * self.u**2 + b * self.v**2
                                                 + c * self.u * self.v)) ** 1.5
        alias = params[0] * self.apw / (1.0 + t * (a * self.au**2 + b * self.av**2
                                                   + c * self.au * self.av)) ** 1.5
        # a cell's own term and the total of its aliases bound what dropping it changes
        tot = np.abs(main) + np.bincount(owner, np.abs(alias), minlength=self.n_cells)
        chi = np.concatenate([self.w * tot**2, self.w[owner] * alias**2])
        order = np.argsort(chi)
        drop = np.zeros(chi.size, bool)
        drop[order[np.cumsum(chi[order]) < budget]] = True
        return self.subset(~drop[:self.n_cells], ~drop[self.n_cells:])


def _abc_numpy(g1, g2):
    """``Q = a u² + b v² + c u v`` coefficients of g (:mod:`.lensfit_kernels`)."""
    n = 1.0 - g1 * g1 - g2 * g2
    return ((1 + g1) ** 2 + g2 * g2) / n, ((1 - g1) ** 2 + g2 * g2) / n, -4.0 * g2 / n


def _pixel_window(u, v, pixel_rad):
    """Per-cell factor ``P`` and alias terms ``(aptr, au, av, apw)`` of the model.

    A pixel image's visibilities are ``Σ_n F(k + n/Δ) P(k + n/Δ)``.  Kept are the main
    term and, where ``|u| Δ`` exceeds :data:`ALIAS_MIN_UDELTA`, the pair ``n = (±1, 0)``
    (near the origin the two nearly cancel: both or neither), likewise ``(0, ±1)`` for
    ``|v| Δ``, and ``(±1, ±1)`` where both do.  For an hlr = 0.2″ exponential on the 8 h
    track this leaves χ² = 3e-4 against the full alias sum (1.8e-2 without aliases).
    """
    n = u.shape[0]
    if pixel_rad is None:
        return np.ones_like(u), np.zeros(n + 1, np.int64), np.zeros(0), np.zeros(0), \
            np.zeros(0)
    pw = np.sinc(u * pixel_rad) * np.sinc(v * pixel_rad)
    bu = np.abs(u * pixel_rad) > ALIAS_MIN_UDELTA
    bv = np.abs(v * pixel_rad) > ALIAS_MIN_UDELTA
    shifts = [(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1) if i or j]
    use = np.stack([(bu if i else True) & (bv if j else True) for i, j in shifts], 1)
    aptr = np.zeros(n + 1, np.int64)
    aptr[1:] = np.cumsum(use.sum(axis=1))
    k, e = np.nonzero(use)
    sh = np.array(shifts, float)
    au = u[k] + sh[e, 0] / pixel_rad
    av = v[k] + sh[e, 1] / pixel_rad
    apw = np.sinc(au * pixel_rad) * np.sinc(av * pixel_rad)
    return pw, aptr, au, av, apw


def reduce_visibilities(vis, *, du: float, l0: float = 0.0, m0: float = 0.0,
                        pixel_rad: float | None = None, eps: float = NEST_EPS,
                        k_min: float = 1e3) -> Cells:
    """Average visibilities into nested half-plane uv cells (module docstring).

    Parameters
    ----------
    vis : Visibilities
        ``uvw_m`` (nrow, 3) m, ``freq_hz`` (nchan,), ``vis`` (nrow, nchan) Jy, ``sigma``
        (nrow,) or (nrow, nchan) Jy on each of Re and Im (inf: flagged).
    du : float
        Cell side on long baselines (``1 / facet``), wavelengths.
    l0, m0 : float
        Direction cosines (l East, m North) to phase-rotate to before gridding.
    pixel_rad : float or None
        Pixel scale of the pixel window of the model (None: no window).
    eps : float
        Cells nearer the origin have side ``≤ eps |k|_∞`` (powers of two below ``du``).
    k_min : float
        The refinement stops at cells of side ``eps k_min``, wavelengths.

    Returns
    -------
    Cells
    """
    from .lensfit_kernels import grid_half_plane, max_abs_uv

    if not (np.isfinite(du) and du > 0):
        raise ConfigError("lensfit.facet_arcsec", du, "a positive cell size")
    uvw = np.ascontiguousarray(vis.uvw_m, dtype=np.float64)
    freq = np.ascontiguousarray(vis.freq_hz, dtype=np.float64)
    data = np.asarray(vis.vis)
    if data.ndim == 1:
        data = data[:, None]
    if data.dtype != np.complex128:
        data = data.astype(np.complex128)
    sigma = np.asarray(vis.sigma, dtype=np.float64)
    sigma = np.broadcast_to(sigma[:, None] if sigma.ndim == 1 else sigma, data.shape)
    kmax = max_abs_uv(uvw) * float(np.max(freq)) / SPEED_OF_LIGHT if freq.size else 0.0
    n0 = int(math.ceil(kmax / du)) + 1
    n1 = int(math.ceil(2.0 / eps)) + 1
    nlev = 1 + max(int(math.ceil(math.log2(du / (eps * k_min)))), 0)
    size0 = (n0 + 1) * (2 * n0 + 1)
    size1 = (n1 + 1) * (2 * n1 + 1)
    acc = np.zeros((size0 + (nlev - 1) * size1, 9))
    rotate = bool(l0 != 0.0 or m0 != 0.0)
    nm1 = math.sqrt(max(1.0 - l0 * l0 - m0 * m0, 0.0)) - 1.0
    n_used, n_flag, n_bad, _n_out = grid_half_plane(
        uvw, freq, data, sigma, float(du), float(eps), nlev, n0, n1, float(l0), float(m0),
        nm1, rotate, acc)
    idx = np.flatnonzero(acc[:, 0] > 0)
    a = acc[idx].T
    lev = np.where(idx < size0, 0, 1 + (idx - size0) // size1)
    local = np.where(idx < size0, idx, (idx - size0) % size1)
    n = np.where(lev == 0, n0, n1)
    iv = local // (2 * n + 1)
    iu = local % (2 * n + 1) - n
    dul = du / 2.0**lev
    w = a[0]
    mu = a[4] / w
    mv = a[5] / w
    u = iu * dul + mu
    v = iv * dul + mv
    cuu = np.maximum(a[6] / w - mu * mu, 0.0)
    cvv = np.maximum(a[7] / w - mv * mv, 0.0)
    cuv = a[8] / w - mu * mv
    d = (a[1] + 1j * a[2]) / w
    scatter = float(np.sum(a[3] - w * (d.real**2 + d.imag**2)))
    c = np.ascontiguousarray
    pw, aptr, au, av, apw = _pixel_window(u, v, pixel_rad)
    return Cells(u=c(u), v=c(v), cuu=c(cuu), cuv=c(cuv), cvv=c(cvv), w=c(w), data=c(d),
                 pw=c(pw), du=float(du), aptr=aptr, au=c(au), av=c(av), apw=c(apw),
                 scatter=scatter,
                 l0=float(l0), m0=float(m0), n_used=int(n_used), n_flagged=int(n_flag),
                 n_nonfinite=int(n_bad))


# --- the fit -------------------------------------------------------------------------------
@dataclasses.dataclass
class _MLFit:
    params: np.ndarray  # (6,) I0, ln α, g1, g2, x, y
    cov: np.ndarray  # (6, 6)
    chi2: float
    n_iter: int
    converged: bool


def _chi2_normal(cells: Cells, params):
    from .lensfit_kernels import lm_normal_equations

    jtj = np.empty((6, 6))
    jtr = np.empty(6)
    chi2 = lm_normal_equations(*cells.arrays(), np.ascontiguousarray(cells.data.real),
                               np.ascontiguousarray(cells.data.imag), *cells.alias_arrays(),
                               np.asarray(params, float), jtj, jtr)
    return chi2, jtj, jtr


def _node_sums(cells: Cells, dre, g1, g2, t):
    from .lensfit_kernels import node_sums

    g1 = np.ascontiguousarray(g1, float)
    g2 = np.ascontiguousarray(g2, float)
    t = np.ascontiguousarray(t, float)
    out = np.empty((5,) + t.shape)
    node_sums(*cells.arrays(), *cells.alias_arrays(), np.ascontiguousarray(dre), g1, g2, t,
              out)
    return out


def _initial_guess(cells: Cells):
    """Best (I0, ln α) of a round source at the phase centre (profile-likelihood scan)."""
    la = np.linspace(math.log(ALPHA_FIT_MIN_ARCSEC * 3 * ARCSEC_TO_RAD),
                     math.log(ALPHA_FIT_MAX_ARCSEC / 3 * ARCSEC_TO_RAD), N_ALPHA_SCAN)
    t = (2 * np.pi * np.exp(la)) ** 2
    s = _node_sums(cells, cells.data.real, np.zeros(1), np.zeros(1), t[None, :])
    b, c = s[0, 0], s[1, 0]
    gain = np.where(b > 0, b * b / np.maximum(c, 1e-300), -np.inf)
    k = int(np.argmax(gain))
    if not np.isfinite(gain[k]):
        return None
    return np.array([b[k] / c[k], la[k], 0.0, 0.0, 0.0, 0.0])


def _fit_ml(cells: Cells, start: np.ndarray, *, fit_position: bool = True) -> _MLFit:
    """Levenberg-Marquardt on (I0, ln α, g1, g2, x, y), Marquardt's diagonal scaling.

    With ``fit_position=False`` the position stays at ``start[4:6]``.
    """
    npar = 6 if fit_position else 4
    lo = math.log(ALPHA_FIT_MIN_ARCSEC * ARCSEC_TO_RAD)
    hi = math.log(ALPHA_FIT_MAX_ARCSEC * ARCSEC_TO_RAD)
    p = start.copy()
    chi2, jtj, jtr = _chi2_normal(cells, p)
    jtj, jtr = jtj[:npar, :npar], jtr[:npar]
    lam = 1e-3
    converged = False
    it = 0
    for it in range(1, LM_MAX_ITER + 1):  # noqa: B007 - it is reported
        d = np.sqrt(np.maximum(np.diag(jtj), 1e-300))
        a = jtj / np.outer(d, d)
        rhs = jtr / d
        step_ok = False
        for _ in range(30):
            try:
                delta = np.linalg.solve(a + lam * np.eye(npar), rhs) / d
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            q = p.copy()
            q[:npar] += delta
            q[1] = min(max(q[1], lo), hi)
            gm = math.hypot(q[2], q[3])
            if gm > G_STEP_MAX:
                q[2:4] *= G_STEP_MAX / gm
            chi2_q, jtj_q, jtr_q = _chi2_normal(cells, q)
            jtj_q, jtr_q = jtj_q[:npar, :npar], jtr_q[:npar]
            if np.isfinite(chi2_q) and chi2_q <= chi2:
                pred = float(2 * delta @ jtr - delta @ jtj @ delta)
                p, chi2, jtj, jtr = q, chi2_q, jtj_q, jtr_q
                lam = max(lam / 3.0, 1e-9)
                step_ok = True
                break
            lam *= 4.0
        if not step_ok:
            # no decrease possible: at the minimum to machine precision (or stuck)
            converged = bool(np.all(np.isfinite(jtr)))
            break
        if pred < LM_TOL:
            converged = True
            break
    cov = np.zeros((6, 6))
    try:
        cov[:npar, :npar] = np.linalg.inv(jtj)
    except np.linalg.LinAlgError:
        cov[:] = np.nan
    return _MLFit(params=p, cov=cov, chi2=float(chi2), n_iter=it, converged=converged)


def _logsumexp(a, axis, b=None):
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


@dataclasses.dataclass
class _Posterior:
    mean: np.ndarray  # (2,)
    cov: np.ndarray  # (2, 2)
    ok: bool


def _log_flux_marginal(b, c, la, size_prior: SizePrior, flux_prior: str, pop):
    """``ln ∫ dI0 p(I0) p(ln α | I0) exp(-χ²(I0)/2)`` per node, χ² relative to I0 = 0.

    ``χ²(I0) - χ²(0) = -2 I0 b + I0² c``; ``b``, ``c``, ``la`` (ln α) broadcast together.
    Analytic for the flat prior ``I0 ≥ 0`` and a flux-independent size prior, else
    trapezoid on ``b/c ± FLUX_SPAN_SIGMA / √c`` cut to the prior's support.
    """
    c = np.maximum(c, 1e-300)
    mu = b / c
    sd = 1.0 / np.sqrt(c)
    numeric = flux_prior == "population" or size_prior.flux_dependent
    if not numeric:
        out = (0.5 * b * mu + 0.5 * math.log(2 * math.pi) - 0.5 * np.log(c)
               + log_ndtr(mu / sd) + size_prior.logpdf(la))
    else:
        if flux_prior == "population":
            f_lo, f_hi = pop.flux_min_ujy * UJY_TO_JY, pop.flux_max_ujy * UJY_TO_JY
        else:
            f_lo, f_hi = 0.0, np.inf
        a_ = np.clip(mu - FLUX_SPAN_SIGMA * sd, f_lo, f_hi)
        z_ = np.clip(mu + FLUX_SPAN_SIGMA * sd, f_lo, f_hi)
        empty = z_ <= a_
        x = np.linspace(0.0, 1.0, N_FLUX_NODES)
        fl = a_[..., None] + (z_ - a_)[..., None] * x
        h = ((z_ - a_) / (N_FLUX_NODES - 1))[..., None]
        wt = np.full(N_FLUX_NODES, 1.0)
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
        out = _logsumexp(ll + lp + lw, axis=-1)
        out = np.where(empty, -np.inf, out)
    return out


@dataclasses.dataclass(frozen=True)
class Priors:
    """The priors of one :class:`LensFit` (module docstring)."""

    size: SizePrior
    ellipticity: EllipticityPrior
    flux: str
    population: PopulationConfig
    position: str


def _alpha_nodes(fit: _MLFit, g1, g2, size: SizePrior):
    """Trapezoid nodes in ln α for each g node: ``(ln α (ng, na), ln weight (ng, na))``.

    The nodes span the conditional Laplace mean ± ALPHA_SPAN_SIGMA conditional widths at g,
    cut to the prior's support (or, when the mean lies outside, the same width from the
    support's nearer edge).
    """
    p = fit.params
    cov = fit.cov[1:4, 1:4]
    sg, sag = cov[1:, 1:], cov[0, 1:]
    slope = np.linalg.solve(sg, sag)
    mu = p[1] + slope @ (np.stack([g1, g2]) - p[2:4, None])
    sd = math.sqrt(max(cov[0, 0] - sag @ slope, 1e-12))
    width = 2 * ALPHA_SPAN_SIGMA * sd
    lo = np.maximum(mu - ALPHA_SPAN_SIGMA * sd, size.lo)
    hi = np.minimum(mu + ALPHA_SPAN_SIGMA * sd, size.hi)
    low_side = (hi <= lo) & (mu < size.lo)
    high_side = (hi <= lo) & (mu > size.hi)
    lo = np.where(low_side, size.lo, np.where(high_side, max(size.hi - width, size.lo), lo))
    hi = np.where(low_side, min(size.lo + width, size.hi), np.where(high_side, size.hi, hi))
    x = np.linspace(0.0, 1.0, N_ALPHA_NODES)
    la = lo[:, None] + (hi - lo)[:, None] * x
    wt = np.ones(N_ALPHA_NODES)
    wt[[0, -1]] = 0.5
    h = (hi - lo) / (N_ALPHA_NODES - 1)
    return la, np.log(h[:, None] * wt)


def log_evidence(cells: Cells, fit: _MLFit, g1, g2, la, priors: Priors) -> np.ndarray:
    """``ln ∫ dI0 [dx] p(I0) p(ln α | I0) L(I0, α, g, x)`` at nodes ``(g1[i], g2[i], la[i, j])``.

    The data are phase-rotated to the ML position ``fit.params[4:6]``; with
    ``position="marginalise"`` the position's Laplace factor is included.  Normalised up
    to a constant common to all nodes.

    Returns
    -------
    ndarray, shape (ng, na)
    """
    p = fit.params
    dre = cells.rotated(p[4], p[5]).real
    t = (2 * np.pi * np.exp(la)) ** 2
    s = _node_sums(cells, dre, g1, g2, t)
    b, c = s[0], s[1]
    lz = _log_flux_marginal(b, c, la, priors.size, priors.flux, priors.population)
    if priors.position == "marginalise":
        det = np.maximum(s[2] * s[3] - s[4] ** 2, 1e-300)
        i0 = np.maximum(b / np.maximum(c, 1e-300), 1e-300)
        lz = lz - 0.5 * np.log(det) - 2.0 * np.log(i0)
    return lz


def log_likelihood_g(cells: Cells, fit: _MLFit, g1, g2, priors: Priors) -> np.ndarray:
    """``ln L̄(g)``: the likelihood marginalised over I0, α (and the position), shape (ng,)."""
    la, lw = _alpha_nodes(fit, g1, g2, priors.size)
    lz = log_evidence(cells, fit, g1, g2, la, priors)
    return _logsumexp(lz + lw, axis=1)


def _posterior(cells: Cells, fit: _MLFit, priors: Priors) -> _Posterior:
    """Posterior mean and covariance of g by adaptive deterministic quadrature."""
    from scipy.interpolate import RectBivariateSpline

    p = fit.params
    nan = _Posterior(np.full(2, np.nan), np.full((2, 2), np.nan), False)
    sg = fit.cov[2:4, 2:4]
    if not np.all(np.isfinite(fit.cov[1:4, 1:4])):
        return nan
    evals, evecs = np.linalg.eigh(sg)
    lmat = evecs * np.sqrt(np.maximum(evals, 1e-12))  # g = ĝ + L z
    zs = np.linspace(-G_SPAN_SIGMA, G_SPAN_SIGMA, N_G)
    z1, z2 = np.meshgrid(zs, zs, indexing="ij")
    zz = np.stack([z1.ravel(), z2.ravel()])
    gn = p[2:4, None] + lmat @ zz
    valid = np.hypot(gn[0], gn[1]) < G_STEP_MAX
    lbar = log_likelihood_g(cells, fit, np.where(valid, gn[0], 0.0),
                            np.where(valid, gn[1], 0.0), priors)
    ok = valid & np.isfinite(lbar)
    if not ok[N_G * N_G // 2]:
        return nan
    # beyond |g| = G_STEP_MAX the model is undefined: the Laplace extrapolation (the prior
    # vanishes there or the node lies outside |g| < 1 and gets no weight)
    lbar = np.where(ok, lbar, lbar[N_G * N_G // 2] - 0.5 * np.sum(zz * zz, axis=0))
    lbar = np.maximum(lbar - lbar.max(), -700.0)
    spl = RectBivariateSpline(zs, zs, lbar.reshape(N_G, N_G), kx=3, ky=3, s=0)
    zf = np.linspace(-G_SPAN_SIGMA, G_SPAN_SIGMA, N_FINE)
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
    return _Posterior(mean, (dg * post) @ dg.T / norm, True)


def _lensfit_weight(var, eprior: EllipticityPrior) -> float:
    """Miller et al. (2013) eq. 8 with the per-component variance ``var``."""
    emax2 = eprior.g_max**2
    if not (np.isfinite(var) and 2 * var < emax2):
        return 0.0
    return float(1.0 / (var * emax2 / (emax2 - 2 * var) + eprior.rms**2))


@dataclasses.dataclass
class FitResult:
    """Everything one source's fit produced (see :meth:`LensFit.fit_cells`).

    Attributes
    ----------
    result : ShapeResult
    params : ndarray, shape (6,)
        The ML parameters: I0 (Jy), ln(α / rad), g1, g2, x and y (rad, West and North,
        relative to the facet's centre ``(cells.l0, cells.m0)``); NaN without a fit.
    cells : Cells
        The facet the fit ended on (re-gridded when the source was off centre).
    """

    result: ShapeResult
    params: np.ndarray
    cells: Cells


@register("lensfit")
class LensFit(ShapeMethod):
    """RadioLensfit-style visibility-domain shape fitting (see the module docstring).

    Parameters
    ----------
    estimator : {"ml", "mean"}
        The reported e1, e2: maximum likelihood (default) or posterior mean.
    both : bool
        Also compute the other estimator (into ``extra``).
    population : PopulationConfig, dict, "reference", "radiolensfit" or None
        The population whose priors are used (default: ``PopulationConfig()``).
    flux_prior : {"flat", "population"}
    size_prior : {"population", "flat"}
    ellipticity_prior : {"population", "flat"}
    position : {"marginalise", "fixed"}
        Marginalise the position (Laplace; the ML position is fitted) or keep the source at
        the phase centre (at the given position in :func:`fit_field`).
    facet_arcsec : float or None
        Facet side; the uv cell is ``1/facet``.  None: ``FACET_SCALES`` x the largest
        scale length the size prior allows (16 x 0.894″ = 14.3″ for the reference
        population).
    pixel_window : "auto", None or float
        Pixel scale (arcsec) of the pixel window in the model; "auto": the observation's
        pixel scale when it is a simulation (``true_image`` set), else none.
    min_snr : float
        Flux SNR below which a source is flagged ``NO_SIGNAL``.
    """

    needs_visibilities = True

    #: the harness passes the dataset's population (its priors) when none is given
    accepts_population_config = True

    def __init__(self, *, estimator: str = "ml", both: bool = True, population=None,
                 flux_prior: str = "flat", size_prior: str = "population",
                 ellipticity_prior: str = "population", position: str = "marginalise",
                 facet_arcsec: float | None = None, pixel_window="auto",
                 min_snr: float = 5.0):
        for name, val, allowed in (("estimator", estimator, ESTIMATORS),
                                   ("flux_prior", flux_prior, FLUX_PRIORS),
                                   ("size_prior", size_prior, SIZE_PRIORS),
                                   ("ellipticity_prior", ellipticity_prior,
                                    ELLIPTICITY_PRIORS),
                                   ("position", position, POSITIONS)):
            if val not in allowed:
                raise ConfigError(f"lensfit.{name}", val, f"one of {allowed}")
        if not isinstance(both, bool):
            raise ConfigError("lensfit.both", both, "true or false")
        pop = _population(population)
        if facet_arcsec is not None and not (isinstance(facet_arcsec, (int, float))
                                             and math.isfinite(facet_arcsec)
                                             and facet_arcsec > 0):
            raise ConfigError("lensfit.facet_arcsec", facet_arcsec,
                              "a positive number of arcsec or None")
        if not (pixel_window in ("auto", None) or (
                isinstance(pixel_window, (int, float)) and not isinstance(pixel_window, bool)
                and math.isfinite(pixel_window) and pixel_window > 0)):
            raise ConfigError("lensfit.pixel_window", pixel_window,
                              "'auto', None or a positive pixel scale in arcsec")
        if not (isinstance(min_snr, (int, float)) and math.isfinite(min_snr) and min_snr >= 0):
            raise ConfigError("lensfit.min_snr", min_snr, "a non-negative number")
        self.population = pop
        self.size = SizePrior(size_prior, pop)
        self.eprior = EllipticityPrior(ellipticity_prior, pop)
        self.priors = Priors(size=self.size, ellipticity=self.eprior, flux=flux_prior,
                             population=pop, position=position)
        if facet_arcsec is None:
            facet_rad = FACET_SCALES * self.size.alpha_max_rad
        else:
            facet_rad = float(facet_arcsec) * ARCSEC_TO_RAD
        self.du = 1.0 / facet_rad
        self.k_min = K_MIN_FRACTION / (2.0 * math.pi * self.size.alpha_max_rad)
        self.options = {"estimator": estimator, "both": both,
                        "population": dataclasses.asdict(pop), "flux_prior": flux_prior,
                        "size_prior": size_prior, "ellipticity_prior": ellipticity_prior,
                        "position": position,
                        "facet_arcsec": facet_rad / ARCSEC_TO_RAD,
                        "pixel_window": pixel_window, "min_snr": float(min_snr)}

    # -- ShapeMethod -----------------------------------------------------------------------
    def _pixel_rad(self, obs):
        pw = self.options["pixel_window"]
        if pw == "auto":
            if getattr(obs, "true_image", None) is None:
                return None
            return obs.pixel_scale_arcsec * ARCSEC_TO_RAD
        return None if pw is None else pw * ARCSEC_TO_RAD

    def _measure(self, obs) -> ShapeResult:
        t0 = time.perf_counter()
        pixel = self._pixel_rad(obs)
        cells = self.reduce(obs.visibilities, pixel_rad=pixel)
        return self.fit_cells(cells, t_grid=time.perf_counter() - t0,
                              regrid=lambda l0, m0: self.reduce(
                                  obs.visibilities, l0=l0, m0=m0, pixel_rad=pixel)).result

    def reduce(self, vis, *, l0: float = 0.0, m0: float = 0.0,
               pixel_rad: float | None = None) -> Cells:
        """:func:`reduce_visibilities` with this method's facet and refinement."""
        return reduce_visibilities(vis, du=self.du, l0=l0, m0=m0, pixel_rad=pixel_rad,
                                   k_min=self.k_min)

    # -- the fit of one facet --------------------------------------------------------------
    def fit_cells(self, cells: Cells, *, t_grid: float = 0.0, regrid=None) -> FitResult:
        """Fit one source on its reduced cells.

        Parameters
        ----------
        cells : Cells
            The source's facet (phase-rotated to its nominal position).
        t_grid : float
            Seconds spent gridding (reported in ``extra``).
        regrid : callable ``(l0, m0) -> Cells`` or None
            Re-grids rotated to new direction cosines when the fitted offset is large.

        Returns
        -------
        FitResult
        """
        opt = self.options
        extra = {"n_cells": float(cells.n_cells), "t_grid_s": t_grid}
        flag = Flag.OK
        if cells.n_nonfinite:
            flag |= Flag.NON_FINITE
            extra["n_nonfinite"] = float(cells.n_nonfinite)
        t1 = time.perf_counter()
        start = _initial_guess(cells) if cells.n_cells else None
        nan6 = np.full(6, np.nan)
        if start is None:
            res = ShapeResult.failed(flag | Flag.NO_SIGNAL, **extra)
            return FitResult(res, nan6, cells)
        free = opt["position"] == "marginalise"
        fit = _fit_ml(cells, start, fit_position=free)
        if free and regrid is not None and \
                math.hypot(fit.params[4], fit.params[5]) > REGRID_OFFSET_ARCSEC * ARCSEC_TO_RAD:
            # move the facet to the fitted position and fit again there
            l0 = cells.l0 - fit.params[4]
            m0 = cells.m0 + fit.params[5]
            t2 = time.perf_counter()
            cells = regrid(l0, m0)
            extra["t_grid_s"] += time.perf_counter() - t2
            st = fit.params.copy()
            st[4:] = 0.0
            fit = _fit_ml(cells, st)
            extra["regridded"] = 1.0
        p = fit.params
        extra["t_ml_s"] = time.perf_counter() - t1
        err = np.sqrt(np.abs(np.diag(fit.cov)))
        snr = p[0] / err[0] if err[0] > 0 else np.nan
        alpha_as = math.exp(p[1]) / ARCSEC_TO_RAD
        extra.update({
            "flux_jy": p[0], "flux_err_jy": err[0], "flux_snr": snr,
            "alpha_arcsec": alpha_as, "hlr_arcsec": alpha_as * EXPONENTIAL_HLR_PER_SCALE,
            "x_arcsec": (p[4] - cells.l0) / ARCSEC_TO_RAD,
            "y_arcsec": (p[5] + cells.m0) / ARCSEC_TO_RAD,
            "l_rad": cells.l0 - p[4], "m_rad": cells.m0 + p[5],
            "e1_ml": p[2], "e2_ml": p[3], "e1_ml_err": err[2], "e2_ml_err": err[3],
            "ml_iterations": float(fit.n_iter),
            "chi2_per_dof": (fit.chi2 + cells.scatter) / max(2 * cells.n_used - 6, 1),
        })
        if not (np.isfinite(snr) and snr >= opt["min_snr"]) or p[0] <= 0:
            flag |= Flag.NO_SIGNAL
        if not fit.converged or math.hypot(p[2], p[3]) > RAIL_G or \
                not ALPHA_FIT_MIN_ARCSEC * 1.001 < alpha_as < ALPHA_FIT_MAX_ARCSEC * 0.999:
            flag |= Flag.MEASUREMENT_FAILED
        want_mean = opt["estimator"] == "mean" or opt["both"]
        post = None
        if want_mean and not (flag & Flag.NO_SIGNAL):
            t3 = time.perf_counter()
            sd = math.sqrt(max(fit.cov[1, 1], 0.0))
            pcells = cells.pruned(p, p[1] - ALPHA_SPAN_SIGMA * sd, PRUNE_CHI2_BUDGET)
            extra["n_cells_posterior"] = float(pcells.n_cells)
            extra["n_alias_posterior"] = float(pcells.au.size)
            post = _posterior(pcells, fit, self.priors)
            extra["t_post_s"] = time.perf_counter() - t3
            extra.update({"e1_mean": post.mean[0], "e2_mean": post.mean[1],
                          "e1_mean_err": math.sqrt(post.cov[0, 0]) if post.ok else np.nan,
                          "e2_mean_err": math.sqrt(post.cov[1, 1]) if post.ok else np.nan,
                          "e12_mean_cov": post.cov[0, 1]})
        if opt["estimator"] == "ml":
            e, var = p[2:4], 0.5 * (fit.cov[2, 2] + fit.cov[3, 3])
            e_err = err[2:4]
        else:
            if post is None or not post.ok:
                flag |= Flag.MEASUREMENT_FAILED
                e, var, e_err = p[2:4], np.nan, err[2:4]
            else:
                e, var = post.mean, 0.5 * np.trace(post.cov)
                e_err = np.sqrt(np.diag(post.cov))
        weight = _lensfit_weight(var, self.eprior) if flag == Flag.OK else 0.0
        res = ShapeResult(e1=float(e[0]), e2=float(e[1]), e1_err=float(e_err[0]),
                          e2_err=float(e_err[1]), weight=weight, flag=int(flag),
                          extra={k: float(v) for k, v in extra.items()})
        return FitResult(res, p, cells)


def radec_to_lm(ra_rad, dec_rad, ra0_rad: float, dec0_rad: float):
    """Direction cosines (l East, m North) of ``(ra, dec)`` about the phase centre (SIN)."""
    ra, dec = np.asarray(ra_rad, float), np.asarray(dec_rad, float)
    da = ra - ra0_rad
    l_ = np.cos(dec) * np.sin(da)
    m_ = np.sin(dec) * np.cos(dec0_rad) - np.cos(dec) * np.sin(dec0_rad) * np.cos(da)
    return l_, m_


def _predict_source(vis, params, l_rad, m_rad, pixel_rad=None) -> np.ndarray:
    """Visibilities (nrow, nchan) of the exponential ``params`` at ``(l, m)`` on ``vis``."""
    from .lensfit_kernels import predict_rows

    out = np.zeros(np.shape(vis.vis) if np.ndim(vis.vis) == 2 else (len(vis.vis), 1),
                   np.complex128)
    t = (2.0 * math.pi * math.exp(params[1])) ** 2
    nm1 = math.sqrt(max(1.0 - l_rad * l_rad - m_rad * m_rad, 0.0)) - 1.0
    predict_rows(np.ascontiguousarray(vis.uvw_m, np.float64),
                 np.ascontiguousarray(vis.freq_hz, np.float64), float(params[0]), t,
                 float(params[2]), float(params[3]), float(l_rad), float(m_rad), nm1, out,
                 0.0 if pixel_rad is None else float(pixel_rad))
    return out


def fit_field(vis, sources, *, phase_centre=None, method: LensFit | None = None,
              n_iter: int = 3, tol: float = FIELD_TOL) -> list[ShapeResult]:
    """Fit several well-separated sources of one pointing, each on its own facet.

    RadioLensfit's faceting (Rivi et al. 2019): for each source in turn the current models
    of all the *other* sources are subtracted from the visibilities, the residual is
    phase-rotated to the source (with the w-term) and reduced to the source's facet
    (:func:`reduce_visibilities`), and the source is fitted there
    (:meth:`LensFit.fit_cells`); its model is then updated (Gauss-Seidel).  At most
    ``n_iter`` passes over all sources, fewer once no ML ellipticity moved by more than
    ``tol`` of its error in a pass.  The models have no pixel window (real data).

    Parameters
    ----------
    vis : Visibilities
        The pointing's visibilities, ``uvw_m`` (nrow, 3) m, ``vis`` (nrow, nchan) Jy.
    sources : array_like, shape (nsrc, 2)
        Source positions: direction cosines ``(l, m)`` (l East, m North) without
        ``phase_centre``; ``(ra, dec)`` in radians with it.
    phase_centre : (float, float) or None
        ``(ra0, dec0)`` of the pointing, radians (e.g. ``Observation.ra_rad, dec_rad``).
    method : LensFit or None
        Options of the fit (default ``LensFit()``).
    n_iter : int
        Most passes over the sources (≥ 1).  The first pass fits each source with only
        the earlier ones subtracted; a noiseless 3-source test field converges to 1e-5 in
        three.
    tol : float
        Stop when every source's ML g changed by less than ``tol`` σ in a pass.

    Returns
    -------
    list of ShapeResult
        One per source, in order; ``extra`` adds the fitted ``l_rad``, ``m_rad``.
    """
    if method is None:
        method = LensFit()
    if not isinstance(method, LensFit):
        raise ConfigError("fit_field.method", method, "a LensFit instance or None")
    if not isinstance(n_iter, int) or n_iter < 1:
        raise ConfigError("fit_field.n_iter", n_iter, "an integer >= 1")
    src = np.asarray(sources, float)
    if src.ndim != 2 or src.shape[1] != 2 or not np.all(np.isfinite(src)):
        raise ConfigError("fit_field.sources", sources, "an (nsrc, 2) array of finite numbers")
    if phase_centre is not None:
        l_, m_ = radec_to_lm(src[:, 0], src[:, 1], float(phase_centre[0]),
                             float(phase_centre[1]))
        src = np.stack([l_, m_], axis=1)
    data = np.asarray(vis.vis)
    data = (data[:, None] if data.ndim == 1 else data).astype(np.complex128)
    total = np.zeros_like(data)
    pw = method.options["pixel_window"]
    pixel = pw * ARCSEC_TO_RAD if isinstance(pw, (int, float)) else None
    params: list = [None] * len(src)
    where = [tuple(p) for p in src]
    fits: list = [None] * len(src)
    for _ in range(n_iter):
        moved = 0.0
        for j, (l0, m0) in enumerate(src):
            t0 = time.perf_counter()
            own = _predict_source(vis, params[j], *where[j], pixel) \
                if params[j] is not None else 0.0
            resid = dataclasses.replace(vis, vis=data - total + own)
            cells = method.reduce(resid, l0=l0, m0=m0, pixel_rad=pixel)
            fr = method.fit_cells(cells, t_grid=time.perf_counter() - t0,
                                  regrid=lambda a, b, r=resid: method.reduce(
                                      r, l0=a, m0=b, pixel_rad=pixel))
            fits[j] = dataclasses.replace(fr.result, seconds=time.perf_counter() - t0)
            p = fr.params
            if np.all(np.isfinite(p)) and p[0] > 0:
                new_where = (fr.cells.l0 - p[4], fr.cells.m0 + p[5])
                new = _predict_source(vis, p, *new_where, pixel)
                total += new - own
                err = max(fr.result.e1_err, fr.result.e2_err, 1e-12)
                moved = max(moved, np.inf if params[j] is None else
                            float(np.max(np.abs(p[2:4] - params[j][2:4]))) / err)
                params[j], where[j] = p, new_where
            else:
                moved = np.inf
        if moved < tol:
            break
    return fits
