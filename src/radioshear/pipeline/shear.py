"""Shear recovery at scale: sharded shear fields on Dask, resumable, worker-independent.

``run_shear`` simulates ``n_fields`` shear fields (:mod:`radioshear.simulate.fields`),
measures every galaxy image with one shape method, and fits ``M`` and ``C``
(:mod:`radioshear.shear.estimators`).

The run is described by a :class:`~radioshear.pipeline.runs.ShearRun`.  Output
directory ``OUT`` (format: :mod:`radioshear.io.shear_run`)::

    OUT/manifest.json                 the run's parameters (resume checks them)
    OUT/shards/shard-NNNNN.npz        per-image rows of fields [k*S, (k+1)*S) (resume state)
    OUT/shear.json                    M, C, errors, selection curves (schema below), last
    OUT/selection_<cut>.png           M and C against each cut, SKA requirement drawn
    OUT/shear_fit.png                 per-field residual against true shear, with the fit
    OUT/timing.json                   seconds per stage summed over shards (not reproducible)

``shear.json``::

    {"method": str, "method_options": {...} (the method's resolved options),
     "protocol": "pairs" | "paired-noise", "vis_path": "full" | "cells",
     "estimator": "weighted", "n_fields": int, "n_galaxies": int (fields x per_field),
     "n_images": int (n_galaxies x signs), "n_flagged": int, "per_field": int, "ring": int,
     "seed": int, "shear_max": float, "bootstrap": int,
     "M": [M1, M2], "M_err": [..], "C": [C1, C2], "C_err": [..],      # field bootstrap
     "M_err_units": [..], "C_err_units": [..],                        # unit (pair) bootstrap
     "M_err_ols": [..], "C_err_ols": [..], "n_used": int (galaxies in used units),
     "estimators": {"mean": {...same keys...}, "weighted": {...}},
     "requirement": {"M": 6.7e-3, "C": 8.2e-4},
     "fields": {"field": [...], "gamma": [[...], [...]], "residual": [[...], [...]],
                "n_units": [...]},
     "curves": {cut: {...}}, "config": {...}}

Reproducibility: each shard is a pure function of ``(seed, configuration, fields, method,
options, per_field, ring, protocol, shear_max)``, written atomically.  A shard holds one
array per column of :data:`radioshear.pipeline.fields.ROW_COLUMNS` (one row per galaxy
image), ``shard_fields`` and its timings ``t_setup, t_render, t_image, t_measure, t_total``
(wall seconds) and ``t_cpu`` (CPU seconds).  A killed run resumes by skipping complete
shards; rerunning with more ``n_fields`` (everything else the same) adds shards and keeps
the finished ones (with
fewer it uses the first ones).  The manifest holds the method's *resolved* options (e.g.
the population calibration SuperCALS loaded), so a run is never resumed with a method
that has changed under it.  ``shear.json`` is computed
from all shards, sorted by (field, unit, member, sign), with bootstraps from fixed seeds and
no timings or paths in it, so it is byte-identical for any ``workers`` and after a resume.
ducc0 and scipy.fft run single-threaded in each worker; parallelism is across shards.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from ..errors import ConfigError, DatasetError
from ..io import shear_run as fmt
from ..io.atomic import to_jsonable, write_json
from .executor import AUTO, resolve_shard_size, run_tasks
from .executor import local_worker_environ as _local_worker_environ  # noqa: F401
from .resume import check_telescope, prepare_run_dir, recorded, remove_output, removed_if_failed
from .runs import ShearRun

__all__ = ["ShearRun", "run_shear", "shear_shard", "load_rows", "summarise"]

log = logging.getLogger(__name__)

FORMAT_NAME = fmt.FORMAT_NAME
FORMAT_VERSION = fmt.FORMAT_VERSION
ESTIMATOR = "weighted"


def shear_shard(run: ShearRun, k: int, fields: list) -> int:
    """Simulate and measure fields ``fields`` of ``run``; write shard ``k``; return k."""
    from ..methods import get_method
    from .fields import PRODUCT_CALIBRATIONS, measure_field, measure_field_product

    t0, c0 = time.perf_counter(), time.process_time()
    m = get_method(run.method, **run.method_options)
    timing: dict = {}
    vis_path = resolved_vis_path(run)
    if run.calibration in PRODUCT_CALIBRATIONS:
        parts = [measure_field_product(f, seed=run.seed, cfg=run.config,
                                       per_field=run.per_field, ring=run.ring,
                                       protocol=run.protocol, shear_max=run.shear_max,
                                       timing=timing, calibration=run.calibration,
                                       method=run.method)
                 for f in fields]
    else:
        parts = [measure_field(f, seed=run.seed, cfg=run.config, method=m,
                               per_field=run.per_field, ring=run.ring, protocol=run.protocol,
                               shear_max=run.shear_max, timing=timing, vis_path=vis_path,
                               calibration=run.calibration)
                 for f in fields]
    rows = {c: np.concatenate([p[c] for p in parts]) for c in row_columns(run)}
    timing["total"] = time.perf_counter() - t0
    timing["cpu"] = time.process_time() - c0  # CPU seconds: robust to other jobs' load
    fmt.write_shard(fmt.shard_path(run.out, k), fields, timing, rows,
                    identity=shard_identity(run, fields))
    return k


def row_columns(run: ShearRun) -> dict:
    """The shard columns of ``run``: :data:`~.fields.ROW_COLUMNS`, plus the calibration's."""
    from .fields import ROW_COLUMNS

    if run.calibration == "self":
        from ..calibration.selfcal import SELFCAL_COLUMNS

        return dict(ROW_COLUMNS, **{c: (np.int64 if c == "cal_flag" else np.float64)
                                    for c in SELFCAL_COLUMNS})
    if run.calibration in ("metacal", "fpfs"):
        return dict(ROW_COLUMNS, **{c: np.float64 for c in ("r11", "r12", "r21", "r22",
                                                              "e1_raw", "e2_raw",
                                                              "sigma_arcsec")})
    return dict(ROW_COLUMNS)


def resolved_vis_path(run: ShearRun) -> str:
    """``"cells"`` or ``"full"``: the data path of ``run``'s method (``"full"`` for image
    methods, which have only one; ``"cells"`` is refused for them)."""
    from ..methods.registry import method_class
    from .fields import resolve_vis_path

    return resolve_vis_path(run.vis_path, method_class(run.method))


def shard_identity(run: ShearRun, fields) -> str:
    """sha256 (hex) of what a shard of ``fields`` is made from: every parameter of the run
    that fixes its rows (not ``n_fields`` or execution), the fields, the format version."""
    import hashlib
    import json

    doc = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "method": run.method,
           "method_options": to_jsonable(run.method_options), "protocol": run.protocol,
           "per_field": int(run.per_field), "ring": int(run.ring), "seed": int(run.seed),
           "shear_max": float(run.shear_max), "config": run.config.to_dict(),
           "fields": [int(f) for f in fields]}
    if resolved_vis_path(run) != "full":  # full-path identities stay what they were
        doc["vis_path"] = resolved_vis_path(run)
    if run.calibration != "none":  # as do uncalibrated ones
        # version 2: e is the measured one (version 1 subtracted b per galaxy)
        doc["calibration"] = f"{run.calibration}-2"
    text = json.dumps(doc, sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _shear_shard_task(*args):
    """Module-level indirection so tests can replace :func:`shear_shard`."""
    return shear_shard(*args)


def load_rows(out, *, with_timing: bool = False, paths=None, columns=None):
    """Per-image rows of ``paths`` (default: every shard under ``out/shards``), sorted by
    (field, unit, member, sign); with ``with_timing`` also the shards' summed timings.
    ``columns``: the names to read (default :data:`~.fields.ROW_COLUMNS`)."""
    from .fields import ROW_COLUMNS

    columns = ROW_COLUMNS if columns is None else columns
    if paths is None:
        paths = fmt.shard_paths(out)
    if not paths:
        raise DatasetError(f"shear run {out}: no shards")
    parts, timing = fmt.read_shards(paths, columns)
    rows = {c: np.concatenate([p[c] for p in parts]) for c in columns}
    order = np.lexsort((-rows["sign"], rows["member"], rows["unit"], rows["field"]))
    rows = {c: v[order] for c, v in rows.items()}
    return (rows, timing) if with_timing else rows


def _fields_block(t, protocol):
    from ..metrics import ols
    from ..shear.estimators import field_shears

    fields, gamma, ghat, n_units = field_shears(t, ESTIMATOR)
    if protocol == "pairs":
        resid = ghat[:, 0, :] - gamma
    else:
        resid = 0.5 * (ghat[:, 0, :] - ghat[:, 1, :]) - gamma
    out = {"field": [int(f) for f in fields],
           "gamma": [[float(v) for v in gamma[:, a]] for a in range(2)],
           "ghat_plus": [[float(v) for v in ghat[:, 0, a]] for a in range(2)],
           "residual": [[float(v) for v in resid[:, a]] for a in range(2)],
           "n_units": [int(n) for n in n_units]}
    if protocol == "paired-noise":
        out["ghat_minus"] = [[float(v) for v in ghat[:, 1, a]] for a in range(2)]
    if len(fields) >= 2:
        # slope and intercept of the plotted residual (pairs: M and C; paired noise: M and
        # the intercept of the difference, ~0)
        b, a, _, _ = ols(gamma.T, resid.T)
        out["M"] = [float(v) for v in b]
        out["C_fit"] = [float(v) for v in a]
    else:
        out["M"] = out["C_fit"] = [None, None]
    return out


def summarise(rows: dict, *, method: str, method_options: dict, protocol: str, ring: int,
              per_field: int, n_fields: int, seed: int, shear_max: float, n_boot: int,
              config: dict) -> dict:
    """The ``shear.json`` document of a run's rows (module docstring)."""
    from ..constants import REQUIREMENT_C, REQUIREMENT_M
    from ..shear.estimators import ESTIMATORS, selection_curves, shear_bias, unit_table

    t = unit_table(rows, ring=ring, protocol=protocol)
    ests = {e: shear_bias(t, protocol=protocol, estimator=e, n_boot=n_boot, seed=seed)
            for e in ESTIMATORS}
    head = ests[ESTIMATOR]
    doc = {"method": method, "method_options": method_options, "protocol": protocol,
           "estimator": ESTIMATOR, "n_fields": int(n_fields),
           "n_galaxies": int(n_fields * per_field), "n_images": int(t.n_images),
           "n_flagged": int(t.n_flagged), "n_used": head["n_galaxies"],
           "per_field": int(per_field), "ring": int(ring), "seed": int(seed),
           "shear_max": float(shear_max), "bootstrap": int(n_boot),
           "estimators": ests, "requirement": {"M": REQUIREMENT_M, "C": REQUIREMENT_C},
           "fields": _fields_block(t, protocol),
           "curves": selection_curves(t, protocol=protocol, estimator=ESTIMATOR,
                                      n_boot=n_boot, seed=seed),
           "config": config}
    for key in ("M", "M_err", "C", "C_err", "M_err_units", "C_err_units", "M_err_ols",
                "C_err_ols"):
        doc[key] = head[key]
    return doc


def uncalibrated_rows(rows: dict) -> dict:
    """Calibrated rows as uncalibrated ones: no response columns, ``e`` the measured
    ``e_raw``, and the images whose calibration failed flagged (so the uncalibrated
    estimate uses the units the calibrated one uses)."""
    from ..errors import Flag
    from ..shear.estimators import RESPONSE_COLUMNS

    raw = {k: v for k, v in rows.items() if k not in RESPONSE_COLUMNS}
    raw["e1"], raw["e2"] = rows["e1_raw"], rows["e2_raw"]
    cal_flag = rows.get("cal_flag", np.zeros_like(rows["flag"]))
    raw["flag"] = np.where(cal_flag != 0, rows["flag"] | int(Flag.MEASUREMENT_FAILED),
                           rows["flag"])
    return raw


def _calibration_block(rows: dict, run: ShearRun) -> dict:
    """What calibration did: the same rows' M and C uncalibrated (``e_raw``, no response),
    the mean response and bias, the images the calibration failed on."""
    from ..shear.estimators import RESPONSE_COLUMNS, shear_bias, unit_table

    raw = uncalibrated_rows(rows)
    cal_flag = rows.get("cal_flag", np.zeros_like(rows["flag"]))
    est = shear_bias(unit_table(raw, ring=run.ring, protocol=run.protocol),
                     protocol=run.protocol, estimator=ESTIMATOR, n_boot=run.n_boot,
                     seed=run.seed)
    ok = (cal_flag == 0) & (rows["flag"] == 0)
    resp = np.stack([rows[c][ok] for c in RESPONSE_COLUMNS], axis=1)
    return {"kind": run.calibration,
            "uncalibrated": {k: est[k] for k in ("M", "M_err", "C", "C_err")},
            "response_mean": [float(v) for v in resp.mean(axis=0)] if ok.any() else None,
            "response_std": [float(v) for v in resp.std(axis=0)] if ok.any() else None,
            "bias_mean": [float(np.mean(rows["b1"][ok])), float(np.mean(rows["b2"][ok]))]
            if ok.any() and "b1" in rows else None,
            "n_failed": int((~ok).sum())}


def resolve_options(run: ShearRun) -> dict:
    """The method's resolved options (e.g. the calibration it loaded), JSON-safe.

    Bad options fail here, before any work; the resolved options key the resume state and
    are reported in ``shear.json``.
    """
    from ..methods.registry import method_class

    try:
        cls = method_class(run.method)
    except ImportError as exc:
        raise ConfigError("method", run.method, f"a method that can be imported ({exc})") \
            from None
    try:
        return to_jsonable(getattr(cls(**run.method_options), "options", {}) or {})
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:
        raise ConfigError("method_options", run.method_options,
                          f"options {run.method!r} accepts ({exc})") from None


def _manifest(run: ShearRun, resolved: dict) -> dict:
    doc = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "method": run.method,
            "method_options": to_jsonable(run.method_options), "resolved_options": resolved,
            "protocol": run.protocol, "n_fields": int(run.n_fields),
            "per_field": int(run.per_field), "ring": int(run.ring), "seed": int(run.seed),
            "shear_max": float(run.shear_max), "shard_size": int(run.shard_size),
            "vis_path": resolved_vis_path(run), "config": run.config.to_dict()}
    if run.calibration != "none":  # uncalibrated manifests stay what they were
        doc["calibration"] = run.calibration
    return doc


def run_shear(run: ShearRun) -> dict:
    """Run (or resume) a shear-recovery experiment and write its outputs.

    Parameters
    ----------
    run : ShearRun
        Every parameter of the run (:class:`~radioshear.pipeline.runs.ShearRun`).

    Returns
    -------
    dict
        The ``shear.json`` document plus ``"timing"`` (seconds summed over shards,
        ``wall_s`` of this call, and the number of shards run now).

    Raises
    ------
    ConfigError
        The method cannot be imported or refuses its options (before any work).
    OutputError
        ``run.out`` holds another run or something else (and not ``run.overwrite``).
    """
    if not isinstance(run, ShearRun):
        raise ConfigError("run", run, "a ShearRun")
    t_start = time.perf_counter()
    run = _with_shard_size(run)
    resolved = resolve_options(run)
    resolved_vis_path(run)  # a method without a fast path refuses vis_path="cells" here
    check_telescope(run.config)
    with removed_if_failed(run.out):
        return _run_shear(run, resolved, t_start)


def _with_shard_size(run: ShearRun) -> ShearRun:
    """``run`` with an automatic shard size resolved: the size the run in ``run.out``
    recorded (a resumed run keeps its shards), else 16 shards per worker."""
    import dataclasses

    if run.shard_size != AUTO:
        return run
    size = resolve_shard_size(AUTO, n_items=run.n_fields, workers=run.workers,
                              scheduler=run.scheduler,
                              recorded=recorded(run.out, "shard_size", fmt=FORMAT_NAME))
    return dataclasses.replace(run, shard_size=size)


def _run_shear(run: ShearRun, resolved: dict, t_start: float) -> dict:
    """:func:`run_shear` once ``run`` is checked: prepare ``run.out``, run the missing or
    damaged shards, write the results (``shear.json`` last: a run directory holding it
    holds every output of its run)."""
    from ..simulate.fields import signs_of

    n_signs = len(signs_of(run.protocol))
    root = run.out
    manifest = _manifest(run, resolved)
    # a different n_fields only adds (or leaves out) whole shards
    prepare_run_dir(root, manifest, what="shear run", ignore=("n_fields",),
                    overwrite=run.overwrite, clear=("shards",))
    write_json(root / "manifest.json", manifest)
    tasks, paths = [], []
    for k, first in enumerate(range(0, run.n_fields, run.shard_size)):
        fields = list(range(first, min(first + run.shard_size, run.n_fields)))
        path = fmt.shard_path(root, k)
        paths.append(path)
        if path.exists():
            if fmt.shard_ok(path, fields, len(fields) * run.per_field * n_signs,
                            identity=shard_identity(run, fields)):
                continue
            log.warning("shear run %s: shard %s fails verification; running it again",
                        root, path.name)
        tasks.append((run, k, fields))
    n_shards = len(paths)
    log.info("%d of %d shards to run", len(tasks), n_shards)
    run_tasks(_shear_shard_task, tasks, workers=run.workers, scheduler=run.scheduler,
              progress=run.progress, total=n_shards, done=n_shards - len(tasks),
              desc="shear", unit="shard")
    rows, timing = load_rows(root, with_timing=True, paths=paths, columns=row_columns(run))
    doc = summarise(rows, method=run.method, method_options=resolved,
                    protocol=run.protocol, ring=run.ring, per_field=run.per_field,
                    n_fields=run.n_fields, seed=run.seed, shear_max=run.shear_max,
                    n_boot=run.n_boot, config=run.config.to_dict())
    doc["vis_path"] = resolved_vis_path(run)
    if run.calibration != "none":
        doc["calibration"] = _calibration_block(rows, run)
    remove_output(root / "shear.json")  # until every output of this run is written
    if run.plots:
        from ..plotting.shear import plot_field_fit, plot_selection_curves

        title = f"{run.method}, {run.protocol}, {doc['n_galaxies']:,} galaxies"
        plot_selection_curves(doc["curves"], root, title=title)
        plot_field_fit(doc["fields"], root / "shear_fit.png", title=title)
    timing["shards_run"] = len(tasks)
    timing["wall_s"] = time.perf_counter() - t_start
    write_json(root / "timing.json", timing)
    write_json(root / "shear.json", doc)
    return {**doc, "timing": timing}
