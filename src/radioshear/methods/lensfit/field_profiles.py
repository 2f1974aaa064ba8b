"""Radial profiles of bright sources in the field's residual (neighbour subtraction).

lensfit's model is an exponential; the galaxies of a field are Sérsic profiles (n 0.7-2
in the population).  For a faint source the mismatch is below the noise.  A bright one
leaves a residual small against its own signal (a 2.8 mJy source of n = 1.2 alone,
noise-free: χ² ≈ 36 on its facet) but one that a faint neighbour absorbs: on the 1 h test
track a 40 µJy galaxy 5-7″ from a 3 mJy source of two exponentials (0.2″ + 0.5″) came
out at 102-103 µJy with peeled seeds and the bright source's exponential alone
subtracted, and at 38-39 µJy with this expansion
(``benchmarks/results/fieldshear/peel_pair.py.txt``).  In the
3′ field-shear fields of seed 1616 the weak-lensing galaxies within 60″ of a bright
source had RMSE 1.4-7× isolated (1.13/1.20× beyond); peeled seeds
(:mod:`~.field_seeds`) and this expansion took the validation skies from 1.40/1.34× to
1.02/1.06× (issue 16, ``benchmarks/results/fieldshear/choose-profiles.md``).

:func:`profile_correction` fits, on the facet of a source whose ML model is bright
enough, a radial expansion with the model's centre and ellipticity: unit-flux exponentials
of scale lengths :data:`PROFILE_RATIOS` times the model's, their fluxes by weighted least
squares (signed, so that the sum follows profiles both more and less concentrated
than an exponential).  The difference between the
expansion and the exponential is subtracted from the residual beside the model
(:func:`~.field._fit_samples`); the source's own fits still see its whole data and
measure its shape with the exponential, as isolated.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["PROFILE_RATIOS", "PROFILE_MIN_SNR", "PROFILE_MIN_DCHI2", "PROFILE_EXPANSION",
           "profile_candidate", "profile_correction", "subtract_profile", "restore_profile"]

#: Scale lengths of the radial basis over the ML model's: a factor 2 apart, from a
#: quarter to four times (set once, not tuned; the bright source's own fits do not use
#: it, only what its neighbours see of it).
PROFILE_RATIOS = (0.25, 0.5, 1.0, 2.0, 4.0)

#: A source's expansion is tried (and its auto seed made elliptical) when its
#: point-source SNR (flux times the square root of the field's summed weights) reaches
#: this; the residual of the exponential's mismatch scales with the SNR, so only bright
#: sources leave one that matters.  1000 (≈ 370 µJy on the 8 h AA4 track): on the
#: validation skies (one sky of fields 0-3 and 19-33 of the field-shear seed 1616) the
#: weak-lensing RMSE in the field against isolated was 1.017/1.064 with 1000, 1.018/1.062
#: with 300 (at 10 % more CPU); on the 40″ RadioLensfit2-like fields (50 sources of
#: 50-195 µJy) 300 doubled the time per source for no gain (their expansions mostly fit
#: neighbours' leakage).  ``benchmarks/results/fieldshear/choose-profiles.md``.
PROFILE_MIN_SNR = 1000.0

#: The expansion is kept only where it lowers the facet's χ² by this much (for its
#: ``len(PROFILE_RATIOS) - 1`` extra linear parameters; 25: far beyond noise).
PROFILE_MIN_DCHI2 = 25.0


#: Whether :func:`subtract_profile` subtracts the expansions (False: the exponential
#: models alone, as before 2026-12-15).
PROFILE_EXPANSION = True


def profile_candidate(field, model) -> bool:
    """Whether ``model`` (a :class:`~.field_samples.SourceModel` or None) is bright
    (:data:`PROFILE_MIN_SNR`): its profile gets an expansion, its seed an ellipticity."""
    if model is None:
        return False
    total_w = float(np.sum(field.template.w))
    return model.flux_jy * math.sqrt(total_w) >= PROFILE_MIN_SNR


def profile_correction(field, model) -> list:
    """The expansion of ``model``'s source less ``model`` itself, as signed components.

    Parameters
    ----------
    field : FieldSamples
        Its residual holds every model but ``model`` subtracted (and none of the
        source's own correction).
    model : SourceModel
        The source's exponential (its ML fit).

    Returns
    -------
    list of SourceModel
        Components (fluxes signed, Jy) whose sum is the expansion minus ``model``; empty
        where the expansion lowers the χ² by less than :data:`PROFILE_MIN_DCHI2` or is
        not finite.
    """
    from .field_kernels import profile_values

    ratios = np.asarray(PROFILE_RATIOS, float)
    small = dataclasses.replace(model, ln_alpha=model.ln_alpha + math.log(ratios.min()))
    cells = field.cells(model.l_rad, model.m_rad, model, field.signal_cells(small))
    t = (2.0 * math.pi * np.exp(model.ln_alpha) * ratios) ** 2
    basis = np.empty((cells.n_cells, ratios.size))
    profile_values(*cells.arrays()[:6], *cells.alias_arrays(), model.g1, model.g2, t, basis)
    sw = np.sqrt(cells.w)
    d = cells.data.real * sw
    a = basis * sw[:, None]
    coef, *_ = np.linalg.lstsq(a, d, rcond=None)
    one = int(np.argmin(np.abs(ratios - 1.0)))
    chi2_exp = float(np.sum((d - model.flux_jy * a[:, one]) ** 2))
    chi2_pro = float(np.sum((d - a @ coef) ** 2))
    if not (np.all(np.isfinite(coef)) and chi2_exp - chi2_pro >= PROFILE_MIN_DCHI2):
        return []
    coef[one] -= model.flux_jy
    return [dataclasses.replace(model, flux_jy=float(f), ln_alpha=model.ln_alpha +
                                math.log(r)) for f, r in zip(coef, ratios, strict=True)]


def subtract_profile(field, model) -> list:
    """:func:`profile_correction` of a :func:`profile_candidate` ``model``, subtracted
    from ``field``'s residual (with :data:`PROFILE_EXPANSION`); returns the components
    (empty: nothing done)."""
    if not (PROFILE_EXPANSION and profile_candidate(field, model)):
        return []
    comps = profile_correction(field, model)
    if comps:
        field.add(comps, [-1.0] * len(comps))
    return comps


def restore_profile(field, comps, sign: float = 1.0) -> None:
    """Add the components of :func:`subtract_profile` back to ``field``'s residual
    (``sign=-1``: subtract them again)."""
    field.add(comps, [sign] * len(comps))
