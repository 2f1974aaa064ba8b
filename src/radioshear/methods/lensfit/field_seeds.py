"""Round seed models of a field's sources found from the data (no catalogue's fluxes).

:func:`auto_seeds` gives :func:`~.field.fit_field` a model of every source before its ML
sweeps when no catalogue flux and size are handed over: each source's round fit on its
facet of the unsubtracted field (short baselines left out), then Gauss-Seidel sweeps of
round fits on the residual of all the others (issue 16).
"""

from __future__ import annotations

import numpy as np

from .field_profiles import profile_candidate, restore_profile, subtract_profile
from .field_samples import FieldSamples, SourceModel
from .method import LensFit

__all__ = ["auto_seeds", "AUTO_SEED_SWEEPS", "AUTO_SEED_HIGHPASS", "AUTO_SEED_PRIOR",
           "AUTO_SEED_ELLIPTICAL", "AUTO_SEED_PEEL"]


#: Gauss-Seidel sweeps of round fits that refine the data's own seed models
#: (:func:`_auto_seeds`): each source's round fit on the residual of all the others.
#: 6: on one sky of fields 0-3 of the field-shear seed 1616 (≈ 100 sources each, with
#: :data:`AUTO_SEED_PRIOR`), the weak-lensing galaxies' RMSE in the field against isolated
#: was 1.69/1.29 with 3 sweeps, 1.03/1.08 with 6, 1.02/1.07 with 10 (and 1.35/1.16 with
#: 3 seed sweeps but 6 ML sweeps); the 40″ fields are unchanged (seeds 41-44, issue 16,
#: ``benchmarks/results/fieldshear/diag-seeds-1616.md``).
AUTO_SEED_SWEEPS = 6

#: The first round fits of :func:`_auto_seeds` use only the cells with ``|k| >
#: AUTO_SEED_HIGHPASS / d``, ``d`` the distance to the nearest other source beyond the
#: footprint of the largest (``groups.GROUP_LINK_ALPHA`` times the size prior's
#: ``alpha_max``: a closer one overlaps, and a cut at ``1/d`` would leave no signal).  A
#: neighbour at ``d`` enters a source's facet with the phase ``2π k·d``: over an annulus
#: of radius ``k`` its overlap with the source's model goes as ``J0(2π k d)``, coherent
#: inside ``k d ≈ 0.38`` (J0's first zero) and below 0.3 in amplitude, oscillating, beyond
#: ``k d = 1``.  The SKA-Mid core weights the shortest baselines most, so on every cell
#: 50 sources 40″ apart inflate each other's first fits 1.5-5× in flux (every scale
#: length at the scan's top); beyond ``1/d`` they are within 0.8-2.2× (issue 16), which
#: the sweeps then settle (chosen on validation fields, seeds 41, 42, 44:
#: ``benchmarks/results/field40``).
AUTO_SEED_HIGHPASS = 1.0

#: The round fits of :func:`_auto_seeds` maximise the posterior with the method's size
#: prior (:func:`~.fit.initial_guess` ``size_prior``) instead of the likelihood.  In the
#: dense 3′ fields of the field-shear runs (≈ 100 sources, 70 of them 5-18 µJy, fitted
#: with the weak-lensing ones), a third of the ML round seeds ran to the scan's largest
#: scale length (3.3″) with up to 10× their flux, and their subtraction spoiled their
#: neighbours: RMSE 2.1-2.4× isolated, where seeds of the true flux and size gave 1.0×
#: (issue 16, ``benchmarks/results/fieldshear``).
AUTO_SEED_PRIOR = True


def _round_fit(field: FieldSamples, l0: float, m0: float, own, method: LensFit,
               k_cut: float = 0.0):
    """The round model (profile-likelihood flux and scale length, :func:`~.fit.
    initial_guess`) of the source at ``(l0, m0)`` on its facet of the residual plus
    ``own``, on the cells with ``|k| > k_cut`` (wavelengths); None where none is found."""
    from .fit import initial_guess

    cells = field.cells(l0, m0, own)
    if k_cut > 0.0:
        cells = cells.subset(np.hypot(cells.u, cells.v) > k_cut, np.ones(cells.au.size, bool))
    prior = method.size if AUTO_SEED_PRIOR else None
    p = initial_guess(cells, params=method.params, size_prior=prior) if cells.n_cells else None
    if p is None or not (np.all(np.isfinite(p[:2])) and p[0] > 0):
        return None
    return SourceModel(float(p[0]), float(p[1]), 0.0, 0.0, l0, m0)


#: The first round fits (each on the unsubtracted field) only rank the sources; the seeds
#: are then found brightest first, each on the residual of the brighter ones' seeds
#: (peeling), and the round sweeps go in that order.  Without it every first fit is
#: subtracted at once, and a faint source 7″ from a bright one keeps the share of the
#: bright one's flux that its first fit took (issue 16).
AUTO_SEED_PEEL = True

#: Seeds bright enough for :func:`~.field_profiles.profile_candidate` are refined to an
#: elliptical ML fit (position fixed) in the round sweeps of :func:`auto_seeds`: the
#: round model of an elongated bright source leaves a residual of tens of µJy, which a
#: faint neighbour's round seed then absorbs (in the 3′ field-shear fields of seed 1616 a
#: 27 µJy galaxy 7″ from a 2.8 mJy source with |e| = 0.77 took a seed of 127 µJy and
#: kept it through the ML sweeps; issue 16).
AUTO_SEED_ELLIPTICAL = True


def _elliptical_fit(field: FieldSamples, l0: float, m0: float, own, start: SourceModel,
                    method: LensFit):
    """The elliptical ML model (position fixed at ``(l0, m0)``) of the source on its facet
    of the residual plus ``own``, started from the round ``start``; ``start`` where the
    fit fails."""
    from .fit import fit_ml

    cells = field.cells(l0, m0, own)
    p0 = np.array([start.flux_jy, start.ln_alpha, 0.0, 0.0, 0.0, 0.0])
    fit = fit_ml(cells, p0, fit_position=False, params=method.params)
    p = fit.params
    if not (np.all(np.isfinite(p[:4])) and p[0] > 0):
        return start
    return SourceModel(float(p[0]), float(p[1]), float(p[2]), float(p[3]), l0, m0)


def _seed_fit(field: FieldSamples, l0: float, m0: float, own, method: LensFit,
              k_cut: float = 0.0):
    """A source's seed: its round fit (:func:`_round_fit`), elliptical for a bright one
    (:data:`AUTO_SEED_ELLIPTICAL`)."""
    new = _round_fit(field, l0, m0, own, method, k_cut)
    if AUTO_SEED_ELLIPTICAL and profile_candidate(field, new):
        new = _elliptical_fit(field, l0, m0, own, new, method)
    return new


def auto_seeds(field: FieldSamples, src: np.ndarray, method: LensFit,
               profiles: list | None = None) -> list:
    """Seed models found from the data, without a catalogue's fluxes and sizes.

    First each source's round fit on its facet of the unsubtracted field, on the cells
    beyond :data:`AUTO_SEED_HIGHPASS` over its nearest non-overlapping neighbour's
    distance (the short baselines, where every neighbour adds coherently, left out).
    With :data:`AUTO_SEED_PEEL` these only rank the sources, and the seeds are found again
    brightest first, each on the residual of the brighter ones (same cells); without, the
    first fits are the seeds, all subtracted at once.  Then :data:`AUTO_SEED_SWEEPS`
    Gauss-Seidel sweeps in that order, each source refitted on the residual of all the
    others' current seeds.  A bright seed is elliptical (:data:`AUTO_SEED_ELLIPTICAL`)
    and its profile's expansion (:func:`~.field_profiles.subtract_profile`) is subtracted
    beside it.  The field's residual is left as it was (seeds and expansions added
    back).

    Parameters
    ----------
    field : FieldSamples
    src : ndarray, shape (nsrc, 2)
        ``(l, m)`` of the sources.
    method : LensFit
    profiles : list or None
        Filled (out) with each source's expansion components (empty lists where none).

    Returns
    -------
    list of SourceModel or None
        One per source (None: no positive flux found)."""
    from .groups import GROUP_LINK_ALPHA, nearest_neighbour

    pos = [(float(l0), float(m0)) for l0, m0 in src]
    k_cut = AUTO_SEED_HIGHPASS / nearest_neighbour(
        src, GROUP_LINK_ALPHA * method.size.alpha_max_rad)
    seeds = [_round_fit(field, l0, m0, None, method, float(k)) for (l0, m0), k
             in zip(pos, k_cut, strict=True)]
    prof: list = [[] for _ in pos]
    order = np.arange(len(pos))
    if AUTO_SEED_PEEL:  # brightest first, each on the residual of the brighter ones
        order = np.argsort([-m.flux_jy if m is not None else np.inf for m in seeds],
                           kind="stable")
        for k in order:
            seeds[k] = _seed_fit(field, *pos[k], None, method, float(k_cut[k]))
            field.swap(None, seeds[k])
            prof[k] = subtract_profile(field, seeds[k])
    else:
        field.add([m for m in seeds if m is not None], [-1.0] * sum(m is not None
                                                                    for m in seeds))
    for _ in range(AUTO_SEED_SWEEPS):
        for k in order:
            restore_profile(field, prof[k])
            new = _seed_fit(field, *pos[k], seeds[k], method)
            field.swap(seeds[k], new)
            seeds[k] = new
            prof[k] = subtract_profile(field, new)
    for comps in prof:
        restore_profile(field, comps)
    field.add([m for m in seeds if m is not None], [1.0] * sum(m is not None for m in seeds))
    if profiles is not None:
        profiles[:] = prof
    return seeds
