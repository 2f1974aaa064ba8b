"""lensfit's priors: size, ellipticity and flux, taken from the population.

The densities are :mod:`radioshear.population.priors`'; this module only chooses between
them and the flat alternatives, in the units the fit uses (α in radians, g).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ...config import PopulationConfig
from ...constants import ARCSEC_TO_RAD
from ...errors import ConfigError
from ...population import priors as pop_priors
from .params import DEFAULT_PARAMS, LensfitParams

__all__ = ["SizePrior", "EllipticityPrior", "Priors", "population_config", "lensfit_weight"]

#: Grid of |g| (points, ends dropped) on which :attr:`EllipticityPrior.rms` is summed.
RMS_GRID_POINTS = 4001


def population_config(spec) -> PopulationConfig:
    """The population whose priors lensfit uses, from the ``population`` option.

    Parameters
    ----------
    spec : PopulationConfig, dict of its fields, "reference", "radiolensfit" or None
        None: ``PopulationConfig()``; a preset name: ``PopulationConfig(size_preset=...)``.

    Raises
    ------
    ConfigError
        ``lensfit.population`` for anything else.
    """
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

    ``"population"``: :func:`radioshear.population.priors.scale_length_prior` of the
    population, in radians; ``"flat"``: flat in ln α on
    ``[params.flat_alpha_min_arcsec, params.flat_alpha_max_arcsec]``.

    Parameters
    ----------
    kind : {"population", "flat"}
    population : PopulationConfig
    params : LensfitParams

    Attributes
    ----------
    lo, hi : float
        Support of ln(α / rad).
    flux_dependent : bool
        The prior depends on the flux (the ``"radiolensfit"`` size relation).
    """

    def __init__(self, kind: str, population: PopulationConfig, *,
                 params: LensfitParams = DEFAULT_PARAMS):
        self.kind = kind
        if kind == "flat":
            self.flux_dependent = False
            self.lo = math.log(params.flat_alpha_min_arcsec * ARCSEC_TO_RAD)
            self.hi = math.log(params.flat_alpha_max_arcsec * ARCSEC_TO_RAD)
            self.population_prior = None
        else:
            pp = pop_priors.scale_length_prior(population, per_arcsec=ARCSEC_TO_RAD)
            self.population_prior = pp
            self.flux_dependent = pp.flux_dependent
            self.lo, self.hi = pp.lo, pp.hi

    @property
    def alpha_max_rad(self) -> float:
        """Largest scale length the prior allows, radians."""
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
        if self.population_prior is not None:
            return self.population_prior.logpdf(ln_alpha, flux_jy)
        la = np.asarray(ln_alpha, float)
        inside = (la >= self.lo) & (la <= self.hi)
        return np.where(inside, np.full(la.shape, -math.log(self.hi - self.lo)), -np.inf)


class EllipticityPrior:
    """2-D density of g (unnormalised), isotropic.

    ``"population"``: the population's Tunbridge et al. (2016) prior as a density of g,
    :func:`radioshear.population.priors.tunbridge_density_g` (with the χ → g Jacobian
    when the population draws distortions); ``"flat"``: uniform on ``|g| < 1``.

    Parameters
    ----------
    kind : {"population", "flat"}
    population : PopulationConfig

    Attributes
    ----------
    g_max : float
        Largest |g| of the support.
    rms : float
        The prior's rms of g per component.
    """

    def __init__(self, kind: str, population: PopulationConfig):
        self.kind = kind
        self.b = population.ellipticity_b
        self.c = population.ellipticity_c
        self.distortion = population.ellipticity_is_distortion
        self.emax_modulus = population.ellipticity_max
        if kind == "flat":
            self.g_max = 1.0
        else:
            self.g_max = pop_priors.tunbridge_g_max(self.emax_modulus,
                                                    distortion=self.distortion)
        r = np.linspace(0.0, self.g_max, RMS_GRID_POINTS)[1:-1]
        p = self.density(r, np.zeros_like(r)) * r
        self.rms = float(np.sqrt(0.5 * np.sum(p * r * r) / np.sum(p)))  # per component

    def density(self, g1, g2):
        """Unnormalised density at ``(g1, g2)`` (arrays), 0 outside the support."""
        if self.kind == "flat":
            return np.where(np.hypot(g1, g2) < 1.0, 1.0, 0.0)
        return pop_priors.tunbridge_density_g(g1, g2, self.b, self.c, self.emax_modulus,
                                              distortion=self.distortion)


@dataclasses.dataclass(frozen=True)
class Priors:
    """The priors of one :class:`~radioshear.methods.lensfit.LensFit`.

    Attributes
    ----------
    size : SizePrior
    ellipticity : EllipticityPrior
    flux : {"flat", "population"}
        Flat on ``I0 ≥ 0``, or the population's power law.
    population : PopulationConfig
    position : {"marginalise", "fixed"}
    """

    size: SizePrior
    ellipticity: EllipticityPrior
    flux: str
    population: PopulationConfig
    position: str


def lensfit_weight(var: float, eprior: EllipticityPrior) -> float:
    """lensfit's shear weight (Miller et al. 2013, eq. 8).

    ``w = [σ² e_max² / (e_max² - 2σ²) + e_rms²]⁻¹`` with ``e_max`` the prior's largest
    |g| and ``e_rms`` its rms per component.

    Parameters
    ----------
    var : float
        The estimator's per-component variance σ² (half the trace of its covariance).
    eprior : EllipticityPrior

    Returns
    -------
    float
        0 when ``var`` is not finite or ``2σ² ≥ e_max²``.
    """
    emax2 = eprior.g_max**2
    if not (np.isfinite(var) and 2 * var < emax2):
        return 0.0
    return float(1.0 / (var * emax2 / (emax2 - 2 * var) + eprior.rms**2))
