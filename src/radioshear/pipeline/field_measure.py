"""``radioshear measure FIELD.ms --catalog|--detect``: resumable, Dask-parallel over sources.

One run measures every source of one field of a Measurement Set with every method asked
for (:func:`measure_field_run`), in two stages whose results are checkpointed in a work
directory ``WORK`` (by default ``OUT.parts`` beside the shape catalogue ``OUT``)::

    WORK/manifest.json                     what fixes the results (resume checks it)
    WORK/lensfit.fits                      lensfit's fit of the whole field
    WORK/residual-<id>.npy                 V - sum of all models ("subtract")
    WORK/parts/<method>/part-K-FIRST-LAST.fits   image methods, one chunk of sources each

1. **lensfit**, when asked for or when the image methods' neighbour subtraction needs
   models: one joint fit of the field (:func:`~radioshear.methods.lensfit.fit_field`; its
   Gauss-Seidel sweeps visit the sources in turn, so this stage runs in one process).
2. **the image methods** (moments, SuperCALS, DeepShape, ...): every source's data are
   separated from its neighbours, phase-shifted to it and imaged on the field's one plan
   (:func:`~radioshear.pipeline.field_sources.source_observations`).  Chunks of sources
   are independent tasks (:func:`~radioshear.pipeline.executor.run_tasks`: here, on a
   local Dask cluster, or on the cluster at ``scheduler``); a Dask worker reads the MS and
   the residual itself, once per process.

Every part carries the digest of what made it (:func:`radioshear.io.tables.part_identity`)
and FITS checksums; a run started again with the same arguments keeps every part that
verifies and measures only the rest.  The results are always read back from the parts,
so a fresh run, a resumed run and runs with any number of workers give bit-identical
catalogues (each source's measurement is deterministic and runs on one thread).  The
work directory is removed once the catalogue is written, unless ``keep_work``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import shutil
from pathlib import Path

import numpy as np

from ..errors import ConfigError

__all__ = ["MEASURE_FORMAT", "FieldMeasureRun", "measure_field_run", "ms_identity",
           "results_table", "table_results", "CHUNK_SOURCES"]

log = logging.getLogger(__name__)

#: ``"format"`` of a measure work directory's manifest.
MEASURE_FORMAT = "radioshear-measure"

#: Sources per image-method task when the run does not choose: each task images its
#: sources on the field's one plan (a worker builds the plan once, ~1 s for 1.85 M
#: visibilities, against ~0.1-1 s per source and method), and a part is lost at most
#: when a run is killed.
CHUNK_SOURCES = 16

#: lensfit's extras a source's exponential model is made of
#: (:func:`radioshear.pipeline.field_sources.exponential_models`).
_MODEL_KEYS = ("flux_jy", "alpha_arcsec", "e1_ml", "e2_ml", "l_rad", "m_rad")

#: The columns of a part besides the methods' ``x_<extra>`` values.
RESULT_COLUMNS = ("index", "e1", "e2", "e1_err", "e2_err", "weight", "flag", "seconds")


@dataclasses.dataclass(frozen=True)
class FieldMeasureRun:
    """One ``measure`` run of a field (module docstring).

    Attributes
    ----------
    ms : str
        The Measurement Set directory.
    radec : ndarray, shape (n, 2), float64
        (RA, Dec) of the sources, radians.
    methods : dict of str -> dict
        Method name -> constructor options (the methods are built where they run).
    imaging : ImagingConfig
        The per-source imaging of the image methods.
    work : str
        The work directory.
    separation : {"none", "subtract"}
        Neighbour separation for the image methods.
    lensfit_separation : {"subtract", "facet", "joint"}
        lensfit's (:func:`~radioshear.methods.lensfit.fit_field`).
    seeds : dict
        ``flux_jy`` and ``scale_arcsec`` arrays (n,) of catalogue seeds for lensfit, or {}.
    data_column, field_id, sigma
        As :func:`radioshear.io.ms.read_ms`.
    workers, scheduler, progress
        As :func:`radioshear.pipeline.executor.run_tasks`; lensfit's field fit runs in
        this process on ``workers`` numba threads (the same bits for any number).
    chunk : int or None
        Sources per image-method task (None: :data:`CHUNK_SOURCES`).
    overwrite : bool
        Replace a work directory made with other parameters.
    """

    ms: str
    radec: np.ndarray
    methods: dict
    imaging: object
    work: str
    separation: str = "subtract"
    lensfit_separation: str = "subtract"
    seeds: dict = dataclasses.field(default_factory=dict)
    data_column: str = "DATA"
    field_id: int = 0
    sigma: str = "column"
    workers: int = 1
    scheduler: str | None = None
    progress: bool = True
    chunk: int | None = None
    overwrite: bool = False

    @property
    def image_methods(self) -> list:
        return [n for n in self.methods if n != "lensfit"]

    @property
    def needs_lensfit(self) -> bool:
        return "lensfit" in self.methods or (self.separation == "subtract"
                                             and bool(self.image_methods))


def ms_identity(path) -> str:
    """A digest of a Measurement Set's files (path, name, size and modification time of
    every file in it): another MS, or the same one rewritten, gives another digest."""
    root = Path(path).resolve()
    h = hashlib.sha256(str(root).encode())
    for p in sorted(q for q in root.rglob("*") if q.is_file()):
        st = p.stat()
        h.update(f"{p.relative_to(root)}:{st.st_size}:{st.st_mtime_ns};".encode())
    return h.hexdigest()


def _digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(np.asarray(a, np.float64)).tobytes())
    return h.hexdigest()


def _manifest(run: FieldMeasureRun) -> dict:
    from ..io.atomic import to_jsonable

    seeds = [run.seeds[k] for k in ("flux_jy", "scale_arcsec") if k in run.seeds]
    return {"format": MEASURE_FORMAT, "version": 1, "ms": str(Path(run.ms).resolve()),
            "ms_identity": ms_identity(run.ms), "data_column": run.data_column,
            "field_id": int(run.field_id), "sigma": run.sigma,
            "methods": to_jsonable(run.methods), "separation": run.separation,
            "lensfit_separation": run.lensfit_separation,
            "imaging": to_jsonable(dataclasses.asdict(run.imaging)),
            "sources": _digest(run.radec, *seeds), "n_sources": int(len(run.radec))}


def results_table(indices, results):
    """An astropy Table of ShapeResults: :data:`RESULT_COLUMNS`, ``reason`` and
    ``x_<name>`` for every extra value (NaN where a result has none)."""
    from astropy.table import Table

    keys = sorted({k for r in results for k in r.extra})
    t = Table({"index": np.asarray(indices, np.int64),
               **{c: np.array([getattr(r, c) for r in results], float)
                  for c in ("e1", "e2", "e1_err", "e2_err", "weight", "seconds")},
               "flag": np.array([int(r.flag) for r in results], np.int64),
               "reason": np.array([r.reason or "" for r in results], dtype="U200")})
    for k in keys:
        t[f"x_{k}"] = np.array([float(r.extra.get(k, math.nan)) for r in results], float)
    return t


def table_results(t) -> list:
    """The ShapeResults of a :func:`results_table` (extras that were missing are NaN)."""
    from ..methods.base import ShapeResult

    def col(name, dtype=float):
        c = t[name]
        return np.asarray(c.filled(np.nan) if hasattr(c, "filled") and dtype is float
                          else c, dtype)

    num = {c: col(c) for c in ("e1", "e2", "e1_err", "e2_err", "weight", "seconds")}
    flags = col("flag", np.int64)
    xs = {c[2:]: col(c) for c in t.colnames if c.startswith("x_")}
    reasons = [str(r).strip() for r in t["reason"]]
    return [ShapeResult(e1=float(num["e1"][i]), e2=float(num["e2"][i]),
                        e1_err=float(num["e1_err"][i]), e2_err=float(num["e2_err"][i]),
                        weight=float(num["weight"][i]), flag=int(flags[i]),
                        seconds=float(num["seconds"][i]), reason=reasons[i],
                        extra={k: float(v[i]) for k, v in xs.items()})
            for i in range(len(t))]


def _build(name: str, options: dict):
    from ..methods import get_method

    return get_method(name, **options)


def measure_field_run(run: FieldMeasureRun, *, keep_work: bool = False) -> dict:
    """Measure every source of the field (module docstring).

    Returns
    -------
    dict of str -> list of ShapeResult
        One result per source and method, in the order of ``run.methods``.

    Raises
    ------
    ConfigError
        An unknown separation, or no method.
    OutputError
        ``run.work`` holds other results (without ``overwrite``) or cannot be written.
    MeasurementSetError
        As :func:`radioshear.io.ms.read_ms`.
    """
    from ..io.atomic import write_json
    from .resume import prepare_run_dir

    if run.separation not in ("none", "subtract"):
        raise ConfigError("separation", run.separation, "one of ('none', 'subtract')")
    if not run.methods:
        raise ConfigError("methods", run.methods, "at least one method")
    manifest = _manifest(run)
    work = Path(run.work)
    prepare_run_dir(work, manifest, what="measure run", overwrite=run.overwrite,
                    clear=("lensfit.fits", "residual-*.npy", "parts"))
    write_json(work / "manifest.json", manifest)
    ident = hashlib.sha256(json.dumps(manifest, sort_keys=True).encode()).hexdigest()
    state = {}
    fits = _lensfit_stage(run, work, ident, state) if run.needs_lensfit else None
    out = {}
    if run.image_methods:
        out = _image_stage(run, work, ident, fits, state)
    results = {n: (fits if n == "lensfit" else out[n]) for n in run.methods}
    _WORKER_STATE.clear()
    if not keep_work:
        shutil.rmtree(work, ignore_errors=True)
    return results


def _read_vis(run: FieldMeasureRun):
    from ..io.ms import read_ms

    return read_ms(run.ms, data_column=run.data_column, field_id=run.field_id,
                   sigma=run.sigma)


def _lensfit_stage(run: FieldMeasureRun, work: Path, ident: str, state: dict) -> list:
    """lensfit's field fit, from ``WORK/lensfit.fits`` when it verifies."""
    from ..errors import DatasetError
    from ..io.tables import part_identity, read_part, write_part
    from ..methods.lensfit import fit_field, fit_field_ms, radec_to_lm

    n = len(run.radec)
    path = work / "lensfit.fits"
    pid = part_identity(run=ident, stage="lensfit")
    if path.is_file():
        try:
            t = read_part(path, pid, list(range(n)))
            log.info("measure: lensfit's fit of %d sources resumed from %s", n, path)
            return table_results(t)
        except DatasetError as exc:
            log.warning("measure: %s; fitting again", exc)
    if "lensfit" in run.methods:
        method = _build("lensfit", run.methods["lensfit"])
    else:  # only the models of the neighbours to subtract: real data, no pixel window
        from ..methods.lensfit import LensFit

        method = LensFit(pixel_window=None)
    if run.progress:
        print(f"lensfit: fitting the {n} sources of the field jointly", flush=True)
    if not run.image_methods:  # the lean reader: lensfit's columns only
        res = fit_field_ms(run.ms, run.radec, data_column=run.data_column,
                           field_id=run.field_id, sigma=run.sigma, method=method,
                           extras=False, separation=run.lensfit_separation,
                           threads=max(1, int(run.workers)), **run.seeds)
    else:
        ms = state["ms"] = _read_vis(run)
        l_, m_ = radec_to_lm(run.radec[:, 0], run.radec[:, 1], ms.ra_rad, ms.dec_rad)
        res = fit_field(ms.visibilities, np.stack([l_, m_], axis=1), method=method,
                        extras=False, separation=run.lensfit_separation,
                        threads=max(1, int(run.workers)), **run.seeds)
    write_part(path, results_table(range(n), res), pid)
    return table_results(read_part(path, pid, list(range(n))))


#: Per-process state of the image tasks: the MS read and the residual loaded once.
_WORKER_STATE: dict = {}


def _image_stage(run: FieldMeasureRun, work: Path, ident: str, fits, state: dict) -> dict:
    """The image methods on every source, in chunks (module docstring)."""
    from ..errors import DatasetError
    from ..io.tables import part_identity, read_part
    from .executor import run_tasks

    n = len(run.radec)
    chunk = int(run.chunk or CHUNK_SOURCES)
    if chunk < 1:
        raise ConfigError("chunk", chunk, "a positive number of sources per task")
    ms = state.get("ms") or _read_vis(run)
    residual = None
    if run.separation == "subtract":
        residual = _residual(ms, run, fits, work, ident)
    _WORKER_STATE[ident] = (ms, residual, None)  # the in-process tasks use these
    parts, todo = [], []
    for k, first in enumerate(range(0, n, chunk)):
        idx = list(range(first, min(first + chunk, n)))
        paths = {m: work / "parts" / m / f"part-{k:05d}-{first}-{idx[-1]}.fits"
                 for m in run.image_methods}
        pid = part_identity(run=ident, stage="image", indices=[first, idx[-1]])
        parts.append((paths, pid, idx))
        try:
            for p in paths.values():
                read_part(p, pid, idx)
        except DatasetError:
            todo.append((run, ident, fits_params(fits), idx,
                         {m: str(p) for m, p in paths.items()}, pid))
    if len(todo) < len(parts):
        log.info("measure: %d of %d chunks of sources resumed", len(parts) - len(todo),
                 len(parts))
    run_tasks(_image_task, todo, workers=run.workers, scheduler=run.scheduler,
              progress=run.progress, total=len(parts), done=len(parts) - len(todo),
              desc="image methods", unit="chunk")
    out = {m: [] for m in run.image_methods}
    for paths, pid, idx in parts:
        for m, p in paths.items():
            out[m].extend(table_results(read_part(p, pid, idx)))
    return out


def fits_params(fits):
    """lensfit's field fits as an array (n, 6): flux Jy, α″, e1, e2 (ML), l, m rad (NaN
    where a source has none), or None."""
    if fits is None:
        return None
    return np.array([[float(r.extra.get(k, math.nan)) for k in _MODEL_KEYS] for r in fits], float)


def _model_of(vis, params):
    """``model_of(k)`` from :func:`fits_params` rows
    (:func:`radioshear.pipeline.field_sources.exponential_models`)."""
    from ..methods.base import ShapeResult
    from .field_sources import exponential_models

    results = [ShapeResult(math.nan, math.nan, extra=dict(zip(_MODEL_KEYS, row, strict=True)))
               for row in params]
    return exponential_models(vis, results)


def _residual(ms, run: FieldMeasureRun, fits, work: Path, ident: str):
    """``V - sum_j M_j`` of the field, from ``WORK/residual-<id>.npy`` when there."""
    from ..io.atomic import atomic_path
    from .field_sources import subtracted

    path = work / f"residual-{ident[:16]}.npy"
    if path.is_file():
        try:
            r = np.load(path, mmap_mode="r")
            if r.shape == ms.visibilities.vis.shape:
                return r
        except (OSError, ValueError):
            pass
    r = subtracted(ms.visibilities, len(run.radec), _model_of(ms.visibilities,
                                                             fits_params(fits)))
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.save(f, r)
    return np.load(path, mmap_mode="r")


def _image_task(run: FieldMeasureRun, ident: str, params, idx, paths: dict, pid) -> int:
    """One chunk of sources through every image method; its parts written atomically."""
    from ..io.tables import write_part
    from ..methods.lensfit import radec_to_lm
    from .field_sources import source_observations
    from .threads import pinned_threads

    with pinned_threads():
        if ident not in _WORKER_STATE:  # a Dask worker: read once per process
            _WORKER_STATE.clear()
            ms = _read_vis(run)
            res = None
            if run.separation == "subtract":
                res = np.load(Path(run.work) / f"residual-{ident[:16]}.npy", mmap_mode="r")
            _WORKER_STATE[ident] = (ms, res, None)
        ms, residual, imager = _WORKER_STATE[ident]
        vis = ms.visibilities
        if imager is None:  # the field's one plan, made once per process
            from ..imaging.imager import PointingImager

            imager = PointingImager(vis.uvw_m, vis.freq_hz, vis.sigma, run.imaging,
                                    flag=vis.flag)
            _WORKER_STATE[ident] = (ms, residual, imager)
        l_, m_ = radec_to_lm(run.radec[:, 0], run.radec[:, 1], ms.ra_rad, ms.dec_rad)
        lm = np.stack([l_, m_], axis=1)
        methods = {m: _build(m, run.methods[m]) for m in paths}
        model_of = _model_of(vis, params) if run.separation == "subtract" else None
        got = {m: [] for m in paths}
        for _, obs in source_observations(vis, lm, run.imaging, separation=run.separation,
                                          model_of=model_of, radec=run.radec,
                                          indices=idx, base=residual, imager=imager):
            for m, method in methods.items():
                got[m].append(method.measure(obs))
    for m, p in paths.items():
        write_part(p, results_table(idx, got[m]), pid)
    return len(idx)
