"""Several sources of one pointing, each fitted on its own facet (RadioLensfit's faceting).

:func:`fit_field` prepares the pointing once (:class:`~.field_samples.FieldSamples`:
samples sorted by cell, the cells by distance from the uv origin, the residual of the
field), subtracts a round model of every catalogue source when fluxes and sizes are
given, and then reduces each source's facet in one pass over the samples that hold its
signal (overlapping groups fitted jointly with ``separation="joint"``, :mod:`~.groups`);
:func:`fit_field_ms` does the same on a Measurement Set read once.  The old path
(:func:`~.field_reference.fit_field_reference`) is kept as the reference.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from ...constants import ARCSEC_TO_RAD
from ...errors import ConfigError
from ..base import ShapeResult
from .field_predict import predict_source, radec_to_lm
from .field_profiles import restore_profile, subtract_profile
from .field_samples import FieldSamples, SourceModel
from .field_seeds import auto_seeds
from .groups import check_separation
from .method import LensFit
from .params import LensfitParams

__all__ = ["fit_field", "fit_field_ms", "radec_to_lm", "predict_source"]


def field_inputs(sources, phase_centre, method, n_iter, params) -> tuple[np.ndarray, LensFit]:
    """Validated ``(l, m)`` positions (nsrc, 2) and the method of :func:`fit_field`."""
    if method is None:
        method = LensFit(params=params)
    if not isinstance(method, LensFit):
        raise ConfigError("fit_field.method", method, "a LensFit instance or None")
    if params is not None and LensfitParams.from_spec(params) != method.params:
        raise ConfigError("fit_field.params", params,
                          "None or the params of the given method (LensFit(params=...))")
    if n_iter is not None and (not isinstance(n_iter, int) or isinstance(n_iter, bool)
                               or n_iter < 1):
        raise ConfigError("fit_field.n_iter", n_iter, "an integer >= 1 or None")
    src = _positions(sources)
    if phase_centre is not None:
        l_, m_ = radec_to_lm(src[:, 0], src[:, 1], float(phase_centre[0]),
                             float(phase_centre[1]))
        src = np.stack([l_, m_], axis=1)
    return src, method


def _positions(sources) -> np.ndarray:
    try:
        src = np.asarray(sources, float)
    except (TypeError, ValueError):
        src = np.zeros((0, 0))
    if src.ndim != 2 or src.shape[1] != 2 or src.shape[0] == 0 or \
            not np.all(np.isfinite(src)):
        raise ConfigError("fit_field.sources", sources, "an (nsrc, 2) array of finite numbers")
    return src


def _seeds(src: np.ndarray, flux_jy, scale_arcsec) -> list | None:
    """Round models of the catalogue (:meth:`SourceModel.round`), or None without one."""
    if flux_jy is None and scale_arcsec is None:
        return None
    out = []
    for name, val in (("flux_jy", flux_jy), ("scale_arcsec", scale_arcsec)):
        try:
            a = np.asarray(val, float)
        except (TypeError, ValueError):
            a = np.zeros(0)
        if a.shape != (len(src),) or not np.all(np.isfinite(a) & (a > 0)):
            raise ConfigError(f"fit_field.{name}", val,
                              f"{len(src)} positive finite numbers (one per source; "
                              "flux_jy and scale_arcsec both or neither)")
        out.append(a)
    return [SourceModel.round(f, a, lm[0], lm[1]) for f, a, lm in zip(*out, src, strict=True)]


def _pixel(method: LensFit) -> float | None:
    pw = method.options["pixel_window"]
    return pw * ARCSEC_TO_RAD if isinstance(pw, (int, float)) else None


def fit_field(vis, sources, *, phase_centre=None, method: LensFit | None = None,
              n_iter: int | None = None, params: LensfitParams | dict | None = None,
              flux_jy=None, scale_arcsec=None, auto_seed: bool = True,
              extras: bool = True, separation: str = "subtract",
              threads: int = 1) -> list[ShapeResult]:
    """Fit several sources of one pointing, each on its own facet.

    RadioLensfit's faceting (Rivi et al. 2019).  The pointing is prepared once
    (:class:`~.field_samples.FieldSamples`); with a catalogue (``flux_jy`` and
    ``scale_arcsec``) a round model of every source is subtracted from the field first.
    A source's facet is the field's residual plus the source's own current model,
    phase-rotated to it (with the w-term) and reduced to cells in one pass over the
    samples.  Every sweep over the sources but the last fits each source's ML shape on its
    facet and replaces its model in the residual (Gauss-Seidel, brightest seed first:
    :data:`SWEEP_ORDER`; a bright source's exponential is replaced in the residual by its
    profile's expansion, :mod:`~.field_profiles`; the next sweep's facet is
    centred at the fitted position, so these fits are not re-gridded; a model none of
    whose ML parameters moved by ``params.field_tol`` of its error stays as it was); these
    sweeps stop early once no ML parameter moved by more than that in a sweep.  Each
    model, and each facet, covers only the cells that hold its signal
    (:meth:`~.field_samples.FieldSamples.signal_cells`).  The last sweep makes the
    reported fits (:meth:`LensFit.fit_cells`, posterior included) on the models of the
    sweep before, each facet centred at its source's fitted position, and leaves the
    residual as it is (so its fits do not depend on the order of the sources).  The models
    have no pixel window (real data) unless the method's ``pixel_window`` is a number.

    Parameters
    ----------
    vis : Visibilities
        The pointing's visibilities, ``uvw_m`` (nrow, 3) m, ``vis`` (nrow, nchan) Jy,
        ``sigma`` Jy (inf: flagged); complex64 data and float32 σ are kept as they are.
    sources : array_like, shape (nsrc, 2)
        Source positions: direction cosines ``(l, m)`` (l East, m North) without
        ``phase_centre``; ``(ra, dec)`` in radians with it.  Each facet is centred here.
    phase_centre : (float, float) or None
        ``(ra0, dec0)`` of the pointing, radians.
    method : LensFit or None
        Options of the fit (default ``LensFit(params=params)``).
    n_iter : int or None
        Most sweeps over the sources (≥ 1; None: 3, the last one the reported fits).
        ``n_iter=1`` fits every source once on the seeded residual (the fastest, but not
        converged: for 50 RadioLensfit2-like sources 80″ apart its shapes are up to
        0.8 σ from the converged ones, 2.4 σ at 40″; the default's are within 0.001 σ
        and 0.05 σ of six sweeps': ``benchmarks/RESULTS.md``, issue 14).
    params : LensfitParams, dict or None
        Accuracy settings when ``method`` is None; with a method, None or its own.
    flux_jy, scale_arcsec : array_like, shape (nsrc,), or None
        The catalogue's flux (Jy) and exponential scale length (arcsec) of each source,
        for the round seed models (both or neither).
    auto_seed : bool
        Without a catalogue's fluxes and sizes, find the seed models from the data
        (:func:`~.field_seeds.auto_seeds`: round fits, the posterior with the size prior,
        found brightest first on the residual of the brighter ones, elliptical for a
        bright source, refined in :data:`~.field_seeds.AUTO_SEED_SWEEPS` sweeps); False:
        start from an empty sky model (the behaviour before, whose first fits swallow
        close neighbours).
    extras : bool
        False: skip what only fills ``extra`` (:meth:`LensFit.fit_cells`: the posterior,
        with the ML estimator); e1, e2, errors, weight and flag are the same.
    separation : {"subtract", "facet", "joint"}
        How sources are told apart. ``"subtract"`` (default): the neighbour subtraction
        above.  ``"facet"``: RadioLensfit2's baseline, each source fitted once on its facet
        of the data with no model subtracted (no seeds, no sweeps).  ``"joint"``: as
        ``"subtract"``, then every group of overlapping sources
        (:func:`~.groups.overlap_groups`) fitted jointly in the visibility domain
        (:func:`~.groups.refit_group`); its members report the joint ML shape and its
        marginal errors (``extra["group_size"]``).
    threads : int
        numba threads of the passes over the samples (:func:`~.field_facets.
        field_threads`); the results are the same bits for any number.

    Returns
    -------
    list of ShapeResult
        One per source, in order; ``extra`` adds the fitted ``l_rad``, ``m_rad``;
        ``seconds`` is the source's reductions, fits and model updates (all sweeps).

    Raises
    ------
    ConfigError
        ``fit_field.sources``, ``.method``, ``.params``, ``.n_iter``, ``.flux_jy``,
        ``.scale_arcsec``, ``.separation``, ``threads``: not valid.
    DataError
        The visibility arrays do not match, or none is usable.
    """
    src, method = field_inputs(sources, phase_centre, method, n_iter, params)
    check_separation(separation)
    seeds = _seeds(src, flux_jy, scale_arcsec)
    from .field_facets import field_threads  # numba: imported on first use

    profiles: list = []  # the auto seeds' expansions (field_profiles)
    with field_threads(threads):
        field = FieldSamples.build(vis, method, _pixel(method))
        if seeds is None and auto_seed and separation != "facet":
            seeds = auto_seeds(field, src, method, profiles)
        return _fit_samples(field, src, method, seeds, n_iter, extras, separation, profiles)


def fit_field_ms(path, sources, *, data_column: str = "DATA", field_id: int = 0,
                 sigma: str = "column",
                 method: LensFit | None = None, n_iter: int | None = None,
                 params: LensfitParams | dict | None = None, flux_jy=None,
                 scale_arcsec=None, auto_seed: bool = True,
                 extras: bool = True, separation: str = "subtract",
                 threads: int = 1) -> list[ShapeResult]:
    """:func:`fit_field` on one field of a Measurement Set, read once.

    The MS is read by :func:`radioshear.io.ms.read_ms_lensfit` (only the columns lensfit
    needs, single precision, nothing imaged), its samples sorted into cells and the record
    released before the fits.

    Parameters
    ----------
    path : str or Path
        The MS directory.
    sources : array_like, shape (nsrc, 2)
        ``(ra, dec)`` of each source, radians (J2000, as the field's ``PHASE_DIR``).
    data_column, field_id, sigma
        As :func:`~radioshear.io.ms.read_ms` (``sigma="radiometer"`` or ``"scatter"`` for
        a Measurement Set whose noise column is zero, as RadioLensfit2's simulator writes).
    method, n_iter, params, flux_jy, scale_arcsec, auto_seed, extras, separation, threads
        As :func:`fit_field`.

    Raises
    ------
    ConfigError
        As :func:`fit_field` (checked before the MS is read).
    MeasurementSetError
        As :func:`~radioshear.io.ms.read_ms`.
    """
    from ...io.ms import read_ms_lensfit

    radec, method = field_inputs(sources, None, method, n_iter, params)
    check_separation(separation)
    seeds = _seeds(radec, flux_jy, scale_arcsec)  # validated here, placed below
    from .field_facets import field_threads  # numba: imported on first use

    profiles: list = []  # the auto seeds' expansions (field_profiles)
    with field_threads(threads):  # checked before the MS is read
        ms = read_ms_lensfit(path, data_column=data_column, field_id=field_id, sigma=sigma)
        l_, m_ = radec_to_lm(radec[:, 0], radec[:, 1], ms.ra_rad, ms.dec_rad)
        src = np.stack([l_, m_], axis=1)
        if seeds is not None:
            seeds = _seeds(src, flux_jy, scale_arcsec)
        field = FieldSamples.build(ms.visibilities, method, _pixel(method))
        del ms  # the samples hold what the fits need
        if seeds is None and auto_seed and separation != "facet":
            seeds = auto_seeds(field, src, method, profiles)
        return _fit_samples(field, src, method, seeds, n_iter, extras, separation, profiles)


#: The order of the ML sweeps over the sources: ``"flux"``, the brightest seed first
#: (peeling: a bright source's elliptical fit replaces its round seed before its
#: neighbours are fitted on the residual), or ``"catalogue"``.
SWEEP_ORDER = "flux"


def sweep_order(models) -> np.ndarray:
    """Indices of the sources in the order of an ML sweep (:data:`SWEEP_ORDER`): by
    decreasing seed flux (sources without a seed last; ties in catalogue order)."""
    n = len(models)
    if SWEEP_ORDER == "catalogue":
        return np.arange(n)
    flux = np.array([m.flux_jy if m is not None else -np.inf for m in models], float)
    return np.argsort(-flux, kind="stable")


def _fit_samples(field: FieldSamples, src: np.ndarray, method: LensFit, seeds,
                 n_iter: int | None, extras: bool = True,
                 separation: str = "subtract", profiles=None) -> list[ShapeResult]:
    """The sweeps of :func:`fit_field` over a prepared field (its docstring);
    ``profiles``: the seeds' expansions (:func:`~.field_seeds.auto_seeds`)."""
    n = len(src)
    if separation == "facet":  # the data as they are, each source once
        seeds, n_iter = None, 1
    models: list = list(seeds) if seeds is not None else [None] * n
    field.add([m for m in models if m is not None], [-1.0] * sum(m is not None for m in models))
    n_iter = 3 if n_iter is None else n_iter
    fitted = np.zeros(n, bool)
    sd = np.full(n, np.nan)  # ML error of ln α (NaN: none yet)
    spent = np.zeros(n)
    extra = list(profiles) if profiles else [[] for _ in range(n)]  # field_profiles
    for comps in extra:
        restore_profile(field, comps, -1.0)
    order = sweep_order(models)
    for _ in range(n_iter - 1):  # ML sweeps (Gauss-Seidel), until the shapes settle
        moved = 0.0
        for j in order:
            t0 = time.perf_counter()
            restore_profile(field, extra[j])
            new, step, sd_j = _ml_sweep_one(field, method, src[j], models[j], fitted[j], sd[j])
            if new is not None:
                models[j], fitted[j], sd[j] = new, True, sd_j
            extra[j] = subtract_profile(field, models[j])
            moved = max(moved, step)
            spent[j] += time.perf_counter() - t0
        if moved < method.params.field_tol:
            break
    joint = {}
    if separation == "joint":
        from .groups import joint_models

        joint = joint_models(field, method, src, models, fitted)
    fits = []
    for j in range(n):  # the full fits, on the models of the last sweep (Jacobi)
        t0 = time.perf_counter()
        restore_profile(field, extra[j])  # its own fit sees all of its data
        fr = _full_fit(field, method, _centre(src[j], models[j], fitted[j]), models[j], sd[j],
                       extras)
        restore_profile(field, extra[j], -1.0)
        spent[j] += time.perf_counter() - t0
        fits.append(dataclasses.replace(fr.result, seconds=float(spent[j])))
    if joint:
        from .groups import joint_fits

        fits = joint_fits(fits, joint, method)
    return fits


#: Smallest factor below a model's scale length at which its facet keeps the signal
#: (:meth:`FieldSamples.signal_cells`), so that a fit rarely needs more cells.
FACET_ALPHA_MARGIN = 1.25


def _need(method: LensFit, sd: float) -> float:
    """``alpha_margin`` a fit needs: its posterior's lowest α node, ``alpha_span_sigma``
    ML errors ``sd`` of ln α below the ML (1: the ML alone, for NaN)."""
    if not math.isfinite(sd):
        return 1.0
    x = method.params.alpha_span_sigma * sd
    return math.exp(x) if x < 700.0 else math.inf  # a size unconstrained: every cell


def _margin(method: LensFit, sd: float) -> float:
    """``alpha_margin`` of a facet: :func:`_need` with a fifth to spare, at least
    :data:`FACET_ALPHA_MARGIN`."""
    return max(FACET_ALPHA_MARGIN, 1.2 * _need(method, sd))


def _n_cell(field: FieldSamples, own, margin: float) -> int:
    """The facet's cells: those of ``own`` at ``margin`` (all without a model or margin)."""
    if own is None or not math.isfinite(margin):
        return field.n_cells
    return field.signal_cells(own, margin)


def _centre(catalogue, own, fitted: bool) -> tuple[float, float]:
    """The facet centre: the model's position once fitted, else the catalogue's."""
    if fitted:
        return own.l_rad, own.m_rad
    return float(catalogue[0]), float(catalogue[1])


def _start(own, l0: float, m0: float):
    """The ML start from the source's current model (None: :func:`~.fit.initial_guess`)."""
    if own is None:
        return None
    return np.array([own.flux_jy, own.ln_alpha, own.g1, own.g2, l0 - own.l_rad,
                     own.m_rad - m0])


def _model(p, cells) -> SourceModel | None:
    """The fitted model (ML parameters ``p`` on ``cells``), or None for a failed fit."""
    if not (np.all(np.isfinite(p)) and p[0] > 0):
        return None
    return SourceModel(float(p[0]), float(p[1]), float(p[2]), float(p[3]),
                       float(cells.l0 - p[4]), float(cells.m0 + p[5]))


def _ml_sweep_one(field: FieldSamples, method: LensFit, catalogue, own, fitted: bool,
                  sd: float):
    """One source of an ML sweep: its facet, the ML fit, its model swapped into the
    residual.  Returns ``(model or None, moved, sd)``, ``moved`` the largest change of an
    ML parameter in its error (inf on a first or failed fit), ``sd`` the ML error of ln α.
    A model that moved by less than ``params.field_tol`` stays as it was (not swapped).

    The facet holds the signal of the current model at :data:`FACET_ALPHA_MARGIN`; if the
    fitted model's signal needs more cells it is fitted again on those."""
    from .fit import initial_guess

    l0, m0 = _centre(catalogue, own, fitted)
    k = _n_cell(field, own, FACET_ALPHA_MARGIN)
    cells = field.cells(l0, m0, own, k)
    start = _start(own, l0, m0)
    if start is None:
        start = initial_guess(cells, params=method.params) if cells.n_cells else None
        if start is None:
            return None, np.inf, np.nan
    for _ in range(2):
        # no re-grid here: the next sweep's facet is centred at this fit's position
        fit, cells = method._fit_ml(cells, start, None, {"t_grid_s": 0.0})
        new = _model(fit.params, cells)
        if new is None:
            return None, np.inf, np.nan
        sd_new = math.sqrt(max(fit.cov[1, 1], 0.0))
        need = field.signal_cells(new)  # the ML's own cells
        if need <= k:
            break
        k = field.signal_cells(new, FACET_ALPHA_MARGIN)
        cells, start = field.cells(l0, m0, own, k), fit.params.copy()
    err = np.sqrt(np.maximum(np.diag(fit.cov), 1e-300))
    if fitted:
        moved = float(np.max(np.abs(fit.params - _start(own, l0, m0)) / err))
        if not np.isfinite(moved):
            moved = np.inf
        if moved < method.params.field_tol:  # settled: its model stays as it is
            return own, moved, sd_new
    field.swap(own, new)
    return new, np.inf if not fitted else moved, sd_new


def _full_fit(field: FieldSamples, method: LensFit, centre, own, sd: float,
              extras: bool = True):
    """The reported fit of one source (:meth:`LensFit.fit_cells`) at ``centre`` on the
    residual plus its model of the last sweep; the residual is left as it is.  The facet
    holds the model's signal at :func:`_margin` of its last ML error (every cell without
    one), fitted again on more cells if the fit's posterior needs them (:func:`_need`)."""
    l0, m0 = centre
    k = _n_cell(field, own, _margin(method, sd) if math.isfinite(sd) else math.inf)
    for _ in range(2):
        t0 = time.perf_counter()
        cells = field.cells(l0, m0, own, k)
        fr = method.fit_cells(cells, t_grid=time.perf_counter() - t0,
                              start=_start(own, l0, m0), extras=extras,
                              regrid=lambda a, b, k=k: field.cells(a, b, own, k))
        fitted = _model(fr.params, fr.cells)
        if fitted is None or k == field.n_cells:
            break
        need = field.signal_cells(fitted, _need(method, sd))
        if need <= k:
            break
        k = field.signal_cells(fitted, _margin(method, sd))
    return fr
