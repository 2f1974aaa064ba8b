"""Every source of a field measured by any shape method on its own data (issue 16).

A field's visibilities hold every source of the pointing.  A source ``k`` at direction
cosines ``(l_k, m_k)`` is given to a shape method as if it were isolated at the centre of
its own pointing:

1. **separation** (:data:`SEPARATIONS`): ``"none"`` keeps the data as they are (the
   neighbours stay, with their sidelobes: for the image methods this is the faceting
   baseline); ``"subtract"`` removes the models of all *other* sources,
   ``V − Σ_{j≠k} M_j`` (neighbour subtraction, with models from a first fit: lensfit's
   exponentials, :func:`exponential_models`);
2. the phase centre moved to the source (:func:`radioshear.imaging.shift.phase_shift`);
3. the standard imaging step on the field's one plan (:class:`~radioshear.imaging.imager.
   PointingImager`: the same weights, PSF and noise RMS for every source of the field —
   the PSF at the source, apart from the w-term, which the shift's docstring bounds);
4. the method's ``measure`` on that :class:`~radioshear.observation.Observation` (a failed
   measurement is a flagged row).

The sum of all models is made once per field; each source's own model is added back, so
the memory is three visibility arrays whatever the number of sources.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..errors import ConfigError, DataError

__all__ = ["SEPARATIONS", "exponential_models", "subtracted", "source_observations",
           "measure_sources", "measure_field_sources"]

#: How a source is separated from its neighbours (module docstring).
SEPARATIONS = ("none", "subtract")


def exponential_models(vis, results):
    """``model_of(k)``: the model visibilities of source ``k`` from lensfit field results.

    Parameters
    ----------
    vis : Visibilities
        The field's samples.
    results : list of ShapeResult
        lensfit's results per source (``extra``: ``flux_jy``, ``alpha_arcsec``, ``e1_ml``,
        ``e2_ml``, ``l_rad``, ``m_rad``); a flagged or incomplete result models nothing.

    Returns
    -------
    callable ``k -> ndarray (nrow, nchan) complex128 or None``
    """
    from ..constants import ARCSEC_TO_RAD
    from ..methods.lensfit import predict_source

    def model_of(k: int):
        x = results[k].extra
        try:
            flux, alpha = float(x["flux_jy"]), float(x["alpha_arcsec"])
            e1, e2 = float(x["e1_ml"]), float(x["e2_ml"])
            l0, m0 = float(x["l_rad"]), float(x["m_rad"])
        except KeyError:
            return None
        if not (flux > 0 and alpha > 0 and math.isfinite(e1 + e2 + l0 + m0)
                and math.hypot(e1, e2) < 1):
            return None
        params = np.array([flux, math.log(alpha * ARCSEC_TO_RAD), e1, e2, 0.0, 0.0])
        return predict_source(vis, params, l0, m0)

    return model_of


def _check(vis, lm, separation, model_of):
    if separation not in SEPARATIONS:
        raise ConfigError("separation", separation, f"one of {SEPARATIONS}")
    if separation == "subtract" and model_of is None:
        raise ConfigError("model_of", None, "the sources' models to subtract "
                          "(e.g. exponential_models(vis, lensfit_results))")
    lm = np.asarray(lm, float)
    if lm.ndim != 2 or lm.shape[1] != 2 or not np.isfinite(lm).all():
        raise DataError(f"source positions have shape {lm.shape}, expected finite (n, 2) "
                        "direction cosines (l, m)")
    if vis.vis.shape != (vis.uvw_m.shape[0], len(vis.freq_hz)):
        raise DataError(f"vis has shape {vis.vis.shape}, expected (nrow, nchan)")
    return lm


def subtracted(vis, n: int, model_of):
    """``V - Σ_k M_k``: the field's visibilities with the models of its ``n`` sources
    subtracted (``model_of(k)`` None subtracts nothing for ``k``)."""
    base = vis.vis.copy()
    for k in range(n):
        m = model_of(k)
        if m is not None:
            base -= m
    return base


def source_observations(vis, lm, cfg, *, separation: str = "none", model_of=None,
                        radec=None, nthreads: int = 1, indices=None, base=None,
                        imager=None):
    """Yield ``(k, Observation)`` for every source of a field (module docstring).

    Parameters
    ----------
    vis : Visibilities
        The field (``uvw_m``, ``freq_hz``, ``vis``, ``sigma``, optional ``flag``).
    lm : array_like, shape (n, 2)
        Direction cosines of the sources (l East, m North), radians.
    cfg : ImagingConfig
    separation : {"none", "subtract"}
    model_of : callable ``k -> ndarray or None``, optional
        Source ``k``'s model visibilities (needed by ``"subtract"``).
    radec : array_like, shape (n, 2), optional
        (RA, Dec) of the sources, radians, recorded in the observations.
    nthreads : int
    indices : sequence of int, optional
        Only these sources, in this order (default: all).
    base : ndarray, shape (nrow, nchan), optional
        With ``"subtract"``: :func:`subtracted` of all ``n`` sources, when the caller has
        it (it is computed here otherwise).
    imager : PointingImager, optional
        The field's imager, when the caller has it (made here otherwise).
    """
    from ..imaging.imager import PointingImager
    from ..imaging.shift import phase_shift

    lm = _check(vis, lm, separation, model_of)
    if imager is None:
        imager = PointingImager(vis.uvw_m, vis.freq_hz, vis.sigma, cfg, flag=vis.flag,
                                nthreads=nthreads)
    if separation != "subtract":
        base = vis.vis
    elif base is None:
        base = subtracted(vis, len(lm), model_of)
    elif base.shape != vis.vis.shape:
        raise DataError(f"base has shape {base.shape}, expected the field's "
                        f"{vis.vis.shape}")
    for k in (range(len(lm)) if indices is None else indices):
        l0, m0 = lm[k]
        data = base
        if separation == "subtract":
            own = model_of(k)
            data = base + own if own is not None else np.array(base)
        shifted = phase_shift(vis.uvw_m, vis.freq_hz, data, float(l0), float(m0))
        if vis.flag is not None:
            shifted[vis.flag] = 0.0
        imaged = imager.image(shifted)
        ra, dec = (radec[k] if radec is not None else (math.nan, math.nan))
        yield k, imaged.observation(visibilities=dataclasses.replace(vis, vis=shifted,
                                                                     model=None),
                                    source_id=k, ra_rad=float(ra), dec_rad=float(dec))


def measure_sources(vis, lm, methods: dict, cfg, *, separation: str = "none",
                    model_of=None, radec=None, progress=None) -> dict:
    """Every source of a field measured by every method (:func:`source_observations`).

    Parameters
    ----------
    methods : dict of str -> ShapeMethod
    progress : callable ``(k) -> None``, optional
        Called after each source.

    Returns
    -------
    dict of str -> list of ShapeResult
        One result per source and method, in the sources' order; failures are flagged.
    """
    out = {name: [] for name in methods}
    for k, obs in source_observations(vis, lm, cfg, separation=separation,
                                      model_of=model_of, radec=radec):
        for name, method in methods.items():
            out[name].append(method.measure(obs))
        if progress is not None:
            progress(k)
    return out


def measure_field_sources(vis, lm, methods: dict, cfg, *, separation: str = "subtract",
                          flux_jy=None, scale_arcsec=None, radec=None, progress=None,
                          lensfit_separation: str = "subtract") -> dict:
    """Every source of a field measured by every method, separated as asked.

    lensfit (when asked for, or when ``separation="subtract"`` needs models) fits the
    field first (:func:`~radioshear.methods.lensfit.fit_field`, its own neighbour
    subtraction, seeded with the catalogue's ``flux_jy`` and ``scale_arcsec`` when given);
    its best-fit exponentials are the models the image methods' data are cleaned of.

    Parameters
    ----------
    vis : Visibilities
    lm : array_like, shape (n, 2)
        Direction cosines of the sources, radians.
    methods : dict of str -> ShapeMethod
        ``"lensfit"`` (a :class:`~radioshear.methods.lensfit.LensFit`) and/or image
        methods.
    cfg : ImagingConfig
    separation : {"none", "subtract"}
        For the image methods.
    lensfit_separation : {"subtract", "facet", "joint"}
        lensfit's own (:func:`~radioshear.methods.lensfit.fit_field`'s ``separation``):
        Gauss-Seidel neighbour subtraction, faceting alone, or overlapping groups fitted
        jointly.
    flux_jy, scale_arcsec : array_like, shape (n,), optional
        Catalogue seeds for lensfit.
    radec, progress
        As :func:`source_observations`, :func:`measure_sources`.

    Returns
    -------
    dict of str -> list of ShapeResult
        In the order of ``methods``.
    """
    from ..methods.lensfit import LensFit, fit_field

    if separation not in SEPARATIONS:
        raise ConfigError("separation", separation, f"one of {SEPARATIONS}")
    lf = methods.get("lensfit")
    if lf is not None and not isinstance(lf, LensFit):
        raise ConfigError("methods", "lensfit", "a LensFit instance under the name 'lensfit'")
    images = {n: m for n, m in methods.items() if n != "lensfit"}
    fits = None
    if lf is not None or (separation == "subtract" and images):
        seeds = {} if flux_jy is None or scale_arcsec is None else {
            "flux_jy": np.asarray(flux_jy, float), "scale_arcsec": np.asarray(scale_arcsec,
                                                                              float)}
        fits = fit_field(vis, np.asarray(lm, float), method=lf or LensFit(pixel_window=None),
                         extras=False, separation=lensfit_separation,
                         **seeds)  # the ML fit and its diagnostics suffice
    out = {}
    done = {}
    if images:
        model_of = exponential_models(vis, fits) if separation == "subtract" else None
        done = measure_sources(vis, lm, images, cfg, separation=separation,
                               model_of=model_of, radec=radec, progress=progress)
    for name in methods:
        out[name] = fits if name == "lensfit" else done[name]
    return out
