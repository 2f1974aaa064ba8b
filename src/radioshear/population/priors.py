"""Samplers of the population priors; each takes an explicit ``numpy.random.Generator``.

All samplers are exact inverse-CDF or truncated-normal draws except the Tunbridge
ellipticity prior, which is inverted on a fixed 20,001-point table of its CDF (linear
interpolation; CDF error < 1e-8).
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.special import ndtr, ndtri

from ..constants import EXPONENTIAL_HLR_PER_SCALE

__all__ = ["sample_power_law", "sample_truncated_lognormal", "sample_tunbridge_modulus",
           "tunbridge_pdf"]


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


def tunbridge_pdf(e, b: float, c: float):
    """Unnormalised Tunbridge et al. (2016) prior ``e cos²(π e/2) exp(-(2e/b)^c)``."""
    e = np.asarray(e, dtype=float)
    return e * np.cos(0.5 * np.pi * e) ** 2 * np.exp(-((2.0 * e / b) ** c))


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


def radiolensfit_alpha_mu(flux_ujy, intercept: float, slope: float):
    """Mean of ln(α/arcsec) at flux ``flux_ujy`` (RadioLensfit's SWIRE relation)."""
    return intercept + slope * np.log(flux_ujy)


def alpha_to_hlr(alpha_arcsec):
    """Exponential scale length → half-light radius (× 1.678)."""
    return EXPONENTIAL_HLR_PER_SCALE * np.asarray(alpha_arcsec)
