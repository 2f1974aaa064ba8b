"""Catalogue rows: one galaxy, drawn from the configured priors."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..config import PopulationConfig
from ..constants import DEG_TO_RAD, UJY_TO_JY
from ..conventions import chi_to_g, g_from_modulus_angle
from . import priors

__all__ = ["Galaxy", "draw_galaxy", "draw_position", "CATALOGUE_COLUMNS"]


@dataclasses.dataclass(frozen=True)
class Galaxy:
    """Intrinsic parameters of one galaxy and its pointing.

    Attributes
    ----------
    flux_jy : float
        Total flux density I0 at 1.4 GHz, Jy.
    hlr_arcsec : float
        Sérsic half-light radius (of the circular profile before shearing), arcsec.
    sersic_n : float
    g1, g2 : float
        Intrinsic ellipticity, reduced shear (:mod:`radioshear.conventions`).
    ra_rad, dec_rad : float
        Position, which is also the pointing (phase) centre.
    """

    flux_jy: float
    hlr_arcsec: float
    sersic_n: float
    g1: float
    g2: float
    ra_rad: float
    dec_rad: float


#: Column names (and order) of a catalogue table; units in :class:`Galaxy`.
CATALOGUE_COLUMNS = tuple(f.name for f in dataclasses.fields(Galaxy))


def draw_galaxy(rng: np.random.Generator, cfg: PopulationConfig) -> Galaxy:
    """Draw one galaxy from the priors of ``cfg`` (see :class:`PopulationConfig`)."""
    flux_ujy = float(priors.sample_power_law(rng, cfg.flux_min_ujy, cfg.flux_max_ujy,
                                             cfg.flux_index))
    if cfg.size_preset == "reference":
        hlr = float(priors.sample_truncated_lognormal(
            rng, np.log(cfg.hlr_median_arcsec), cfg.hlr_sigma_ln,
            cfg.hlr_min_arcsec, cfg.hlr_max_arcsec))
    else:  # "radiolensfit"
        mu = priors.radiolensfit_alpha_mu(flux_ujy, cfg.rlf_intercept, cfg.rlf_slope)
        alpha = priors.sample_truncated_lognormal(
            rng, mu, cfg.rlf_sigma, cfg.rlf_alpha_min_arcsec, cfg.rlf_alpha_max_arcsec)
        hlr = float(priors.alpha_to_hlr(alpha))
    n = float(rng.uniform(cfg.sersic_n_min, cfg.sersic_n_max))
    mod = float(priors.sample_tunbridge_modulus(rng, cfg.ellipticity_b, cfg.ellipticity_c,
                                                cfg.ellipticity_max))
    theta = float(rng.uniform(0.0, np.pi))
    e1, e2 = g_from_modulus_angle(mod, theta)
    if cfg.ellipticity_is_distortion:
        e1, e2 = chi_to_g(e1, e2)
    ra, dec = draw_position(rng, cfg)
    return Galaxy(flux_jy=flux_ujy * UJY_TO_JY, hlr_arcsec=hlr, sersic_n=n, g1=float(e1),
                  g2=float(e2), ra_rad=ra, dec_rad=dec)


def draw_position(rng: np.random.Generator, cfg: PopulationConfig) -> tuple[float, float]:
    """``(ra, dec)`` in radians: ``sin δ`` uniform in ``[dec_min_deg, dec_max_deg]`` (drawn
    first), then ``ra`` uniform in ``[0, 2π)`` -- a galaxy's position, or a pointing's."""
    s_lo, s_hi = np.sin(cfg.dec_min_deg * DEG_TO_RAD), np.sin(cfg.dec_max_deg * DEG_TO_RAD)
    dec = float(np.arcsin(rng.uniform(s_lo, s_hi)))
    ra = float(rng.uniform(0.0, 2.0 * np.pi))
    return ra, dec
