r"""The radiometer equation: thermal noise per visibility.

.. math::
    σ_V = \frac{2 k_B T_{sys}}{η A_{eff}} \frac{1}{\sqrt{2 τ Δν}}

on each of the real and imaginary parts (Wrobel & Walker 1999, eq. 9-23, with
SEFD = 2 k_B T_sys / A_eff).  For a baseline between two different dishes
:math:`σ_{ij} = \sqrt{SEFD_i SEFD_j} / (η \sqrt{2 τ Δν})`.

Models
------
``"reference"`` (default)
    Every dish has ``A_eff / T_sys = 10.1 m²/K`` and ``η = 0.98``, the values of the
    reference's own simulation code (DeepShape ``Functions/visibilities.py``); with
    τ = 300 s and Δν = 420 MHz this is 0.556 mJy on Re and Im.
``"per_dish"``
    Each dish's SEFD from its diameter, aperture efficiency and T_sys
    (:data:`radioshear.constants.DISH_MODELS`: SKA 15 m and MeerKAT 13.5 m).
"""

from __future__ import annotations

import math

import numpy as np

from ..constants import (
    AEFF_OVER_TSYS_M2_PER_K,
    BOLTZMANN,
    DISH_MODELS,
    JANSKY,
    SYSTEM_EFFICIENCY,
)
from ..errors import ConfigError

__all__ = ["sefd_jy", "baseline_sigma_jy", "RADIOMETER_MODELS"]

RADIOMETER_MODELS = ("reference", "per_dish")


def sefd_jy(diameter_m: np.ndarray, *, model: str = "reference",
            aeff_over_tsys: float = AEFF_OVER_TSYS_M2_PER_K) -> np.ndarray:
    """System equivalent flux density of each dish, Jy, shape like ``diameter_m``."""
    diameter_m = np.asarray(diameter_m, dtype=float)
    if model == "reference":
        return np.full(diameter_m.shape, 2.0 * BOLTZMANN / aeff_over_tsys / JANSKY)
    if model == "per_dish":
        out = np.empty(diameter_m.shape)
        for i, d in enumerate(diameter_m.ravel()):
            key = min(DISH_MODELS, key=lambda k: abs(k - d))
            eff, tsys = DISH_MODELS[key]
            area = eff * math.pi * (0.5 * d) ** 2
            out.flat[i] = 2.0 * BOLTZMANN * tsys / area / JANSKY
        return out
    raise ConfigError("telescope.radiometer", model, f"one of {RADIOMETER_MODELS}")


def baseline_sigma_jy(sefd: np.ndarray, ant1: np.ndarray, ant2: np.ndarray, *,
                      integration_s: float, bandwidth_hz: float,
                      efficiency: float = SYSTEM_EFFICIENCY) -> np.ndarray:
    """Noise σ on each of Re and Im of one visibility, Jy, per baseline.

    Parameters
    ----------
    sefd : ndarray, shape (n_dishes,), Jy
    ant1, ant2 : ndarray, shape (n_baselines,)
    integration_s, bandwidth_hz : float
        τ and Δν of one visibility (per channel).
    efficiency : float
        Correlator/system efficiency η.

    Returns
    -------
    ndarray, shape (n_baselines,), float64
    """
    return np.sqrt(sefd[ant1] * sefd[ant2]) / (
        efficiency * math.sqrt(2.0 * integration_s * bandwidth_hz)
    )
