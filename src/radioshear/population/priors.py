"""The population priors: samplers (each takes an explicit ``numpy.random.Generator``) and
the densities that lensfit evaluates.

All samplers are exact inverse-CDF or truncated-normal draws except the Tunbridge
ellipticity prior, which is inverted on a fixed 20,001-point table of its CDF (linear
interpolation; CDF error < 1e-8).

The densities are the same priors as functions: the Tunbridge prior as an isotropic
density of the reduced shear g (:func:`tunbridge_density_g`) and the size prior as a
density of ln α (:class:`ScaleLengthPrior`, from :func:`scale_length_prior`).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
from scipy.special import ndtr, ndtri

from ..constants import EXPONENTIAL_HLR_PER_SCALE, UJY_TO_JY
from ..conventions import chi_g_area_jacobian, chi_modulus_from_g, g_modulus_from_chi

__all__ = ["sample_power_law", "sample_truncated_lognormal", "sample_tunbridge_modulus",
           "tunbridge_pdf", "tunbridge_g_max", "tunbridge_density_g",
           "truncated_normal_logpdf", "ScaleLengthPrior", "scale_length_prior",
           "radiolensfit_alpha_mu", "alpha_to_hlr"]

#: :func:`tunbridge_density_g` evaluates χ(|g|) at ``min(|g|, G_CLAMP)``: finite at
#: ``|g| → 1`` (where the support has ended anyway, ``|g| < g(e_max)``).
G_CLAMP = 0.999999
#: :meth:`ScaleLengthPrior.mean` floors the flux at 1e-3 µJy (in Jy) so that ``ln I0`` is
#: finite at the edge of a flux integral (the prior there is negligible).
FLUX_FLOOR_JY = 1e-3 * UJY_TO_JY


def sample_power_law(rng: np.random.Generator, lo: float, hi: float, index: float,
                     size=None):
    """Draw from ``p(x) ∝ x**index`` on ``[lo, hi)`` by inverting the CDF."""
    u = rng.random(size)
    a = index + 1.0
    if abs(a) < 1e-12:
        return lo * (hi / lo) ** u
    return (lo**a + u * (hi**a - lo**a)) ** (1.0 / a)


def sample_truncated_lognormal(rng: np.random.Generator, mu: float, sigma: float,
                               lo: float, hi: float, size=None):
    """Draw ``x`` with ``ln x ~ N(mu, sigma²)`` truncated to ``[lo, hi]`` (inverse CDF)."""
    a = ndtr((np.log(lo) - mu) / sigma)
    b = ndtr((np.log(hi) - mu) / sigma)
    u = a + (b - a) * rng.random(size)
    return np.exp(mu + sigma * ndtri(u))


def _tunbridge_factors(e, b: float, c: float):
    """The two factors ``cos²(π e/2)`` and ``exp(-(2e/b)^c)`` of the Tunbridge prior."""
    return np.cos(0.5 * np.pi * e) ** 2, np.exp(-((2.0 * e / b) ** c))


def tunbridge_pdf(e, b: float, c: float):
    """Unnormalised Tunbridge et al. (2016) prior ``e cos²(π e/2) exp(-(2e/b)^c)``."""
    e = np.asarray(e, dtype=float)
    cos2, tail = _tunbridge_factors(e, b, c)
    return e * cos2 * tail


@functools.lru_cache(maxsize=8)
def _tunbridge_table(b: float, c: float, e_max: float):
    e = np.linspace(0.0, e_max, 20_001)
    p = tunbridge_pdf(e, b, c)
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(e))])
    cdf /= cdf[-1]
    return e, cdf


def sample_tunbridge_modulus(rng: np.random.Generator, b: float, c: float, e_max: float,
                             size=None):
    """Draw ellipticity moduli from the Tunbridge prior truncated to ``[0, e_max]``."""
    e, cdf = _tunbridge_table(float(b), float(c), float(e_max))
    return np.interp(rng.random(size), cdf, e)


def tunbridge_g_max(e_max: float, *, distortion: bool) -> float:
    """Largest ``|g|`` of the Tunbridge prior cut at modulus ``e_max``.

    ``e_max`` itself when the modulus is a reduced shear, ``g(χ = e_max)`` when it is a
    distortion (``PopulationConfig.ellipticity_is_distortion``).
    """
    return float(g_modulus_from_chi(e_max)) if distortion else float(e_max)


def tunbridge_density_g(g1, g2, b: float, c: float, e_max: float, *, distortion: bool):
    """The Tunbridge prior as an isotropic density of g, per unit area of the g plane.

    The population draws a modulus ``e`` from :func:`tunbridge_pdf` (``∝ e f(e)``) and a
    uniform orientation, so the density in the plane of ``e`` is ``∝ f(e)``.  When ``e``
    is a distortion χ (``distortion=True``) and then converted to g, the density in g is
    ``f(χ(|g|)) d²χ/d²g`` (:func:`~radioshear.conventions.chi_g_area_jacobian`).

    Parameters
    ----------
    g1, g2 : ndarray
        Reduced-shear components (broadcast together).
    b, c : float
        Tunbridge's B and C (``PopulationConfig.ellipticity_b``, ``ellipticity_c``).
    e_max : float
        The modulus cut (``PopulationConfig.ellipticity_max``).
    distortion : bool
        The modulus is a distortion χ (else a reduced shear).

    Returns
    -------
    ndarray
        Unnormalised density, 0 outside ``|g| < tunbridge_g_max(e_max)``.
    """
    r = np.hypot(g1, g2)
    if distortion:
        rr = np.minimum(r, G_CLAMP)
        e = chi_modulus_from_g(rr)
        jac = chi_g_area_jacobian(rr)
    else:
        e = r
        jac = 1.0
    cos2, tail = _tunbridge_factors(e, b, c)
    val = cos2 * tail * jac
    return np.where(r < tunbridge_g_max(e_max, distortion=distortion), val, 0.0)


def truncated_normal_logpdf(x, mu, sigma: float, lo: float, hi: float):
    """``ln`` of the normal density ``N(mu, sigma²)`` truncated to ``[lo, hi]``.

    The density of ``ln x`` under :func:`sample_truncated_lognormal` (with ``lo, hi`` the
    logarithms of its bounds).

    Parameters
    ----------
    x : ndarray
    mu : float or ndarray
        Mean, broadcastable against ``x``.
    sigma, lo, hi : float

    Returns
    -------
    ndarray
        Normalised on ``[lo, hi]``; ``-inf`` outside.
    """
    z = (x - mu) / sigma
    norm = ndtr((hi - mu) / sigma) - ndtr((lo - mu) / sigma)
    out = (-0.5 * z * z - math.log(sigma * math.sqrt(2 * math.pi))
           - np.log(np.maximum(norm, 1e-300)))
    return np.where((x >= lo) & (x <= hi), out, -np.inf)


def radiolensfit_alpha_mu(flux_ujy, intercept: float, slope: float):
    """Mean of ln(α/arcsec) at flux ``flux_ujy`` (RadioLensfit's SWIRE relation)."""
    return intercept + slope * np.log(flux_ujy)


def alpha_to_hlr(alpha_arcsec):
    """Exponential scale length → half-light radius (× 1.678)."""
    return EXPONENTIAL_HLR_PER_SCALE * np.asarray(alpha_arcsec)


@dataclasses.dataclass(frozen=True, kw_only=True)
class ScaleLengthPrior:
    """The population's size prior as a density of ``ln α`` (α the exponential scale length).

    ``ln α ~ N(μ, σ²)`` truncated to ``[lo, hi]``, α in a unit of which one arcsec is
    ``per_arcsec`` (1: arcsec; ``ARCSEC_TO_RAD``: radians).  ``μ`` is fixed (``mu``) or,
    for the ``"radiolensfit"`` preset, the flux-dependent :func:`radiolensfit_alpha_mu`
    (``mu`` None).  Made by :func:`scale_length_prior`.

    Attributes
    ----------
    mu : float or None
    sigma, lo, hi : float
        σ of ln α and the bounds of ln α (in the unit).
    intercept, slope : float
        The size relation's coefficients (used when ``mu`` is None).
    per_arcsec : float
    """

    mu: float | None
    sigma: float
    lo: float
    hi: float
    intercept: float = 0.0
    slope: float = 0.0
    per_arcsec: float = 1.0

    @property
    def flux_dependent(self) -> bool:
        return self.mu is None

    def mean(self, flux_jy):
        """Mean of ``ln α`` at flux ``flux_jy`` (Jy, floored at :data:`FLUX_FLOOR_JY`)."""
        if self.mu is not None:
            return self.mu
        fl = np.maximum(np.asarray(flux_jy, float), FLUX_FLOOR_JY)
        return (radiolensfit_alpha_mu(fl / UJY_TO_JY, self.intercept, self.slope)
                + math.log(self.per_arcsec))

    def logpdf(self, ln_alpha, flux_jy=None):
        """``ln p(ln α [| I0])``, normalised on ``[lo, hi]``, -inf outside.

        Parameters
        ----------
        ln_alpha : ndarray
            ``ln α`` in the prior's unit.
        flux_jy : ndarray or None
            Flux (Jy) broadcastable against ``ln_alpha``; needed when
            :attr:`flux_dependent`.
        """
        la = np.asarray(ln_alpha, float)
        return truncated_normal_logpdf(la, self.mean(flux_jy), self.sigma, self.lo, self.hi)


def scale_length_prior(cfg, *, per_arcsec: float = 1.0) -> ScaleLengthPrior:
    """The size prior of the population ``cfg`` (a ``PopulationConfig``) on ``ln α``.

    ``"reference"``: the half-light radius is log-normal, so ``ln α = ln(hlr / 1.678)`` is
    normal with ``σ = hlr_sigma_ln``; ``"radiolensfit"``: ``ln(α/arcsec) ~
    N(rlf_intercept + rlf_slope ln(I0/µJy), rlf_sigma²)``.  Both truncated as the draws
    are (:func:`~radioshear.population.draw_galaxy`).

    Parameters
    ----------
    cfg : PopulationConfig
    per_arcsec : float
        The unit of α: the number of units in one arcsec (``ARCSEC_TO_RAD`` for radians).
    """
    u = per_arcsec
    if cfg.size_preset == "reference":
        k = EXPONENTIAL_HLR_PER_SCALE
        return ScaleLengthPrior(mu=math.log(cfg.hlr_median_arcsec / k * u),
                                sigma=cfg.hlr_sigma_ln,
                                lo=math.log(cfg.hlr_min_arcsec / k * u),
                                hi=math.log(cfg.hlr_max_arcsec / k * u), per_arcsec=u)
    return ScaleLengthPrior(mu=None, sigma=cfg.rlf_sigma,
                            lo=math.log(cfg.rlf_alpha_min_arcsec * u),
                            hi=math.log(cfg.rlf_alpha_max_arcsec * u),
                            intercept=cfg.rlf_intercept, slope=cfg.rlf_slope, per_arcsec=u)
