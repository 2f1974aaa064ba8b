"""Shear recovery at scale: sharded shear fields on Dask, resumable, worker-independent.

``run_shear`` simulates ``n_fields`` shear fields (:mod:`radioshear.simulate.fields`),
measures every galaxy image with one shape method, and fits ``M`` and ``C``
(:mod:`radioshear.shear.estimators`).

Output directory ``OUT``::

    OUT/manifest.json                 the run's parameters (resume checks them)
    OUT/shards/shard-NNNNN.npz        per-image rows of fields [k*S, (k+1)*S) (resume state)
    OUT/shear.json                    M, C, errors, selection curves (schema below)
    OUT/selection_<cut>.png           M and C against each cut, SKA requirement drawn
    OUT/shear_fit.png                 per-field residual against true shear, with the fit
    OUT/timing.json                   seconds per stage summed over shards (not reproducible)

``shear.json``::

    {"method": str, "method_options": {...} (the method's resolved options),
     "protocol": "pairs" | "paired-noise",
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
options, per_field, ring, protocol, shear_max)``, written to ``*.partial`` and renamed when
complete.  A shard holds one array per column of
:data:`radioshear.pipeline.fields.ROW_COLUMNS` (one row per galaxy image), ``shard_fields``
and its timings ``t_setup, t_render, t_image, t_measure, t_total`` (wall seconds) and
``t_cpu`` (CPU seconds).  A killed run resumes by skipping complete shards; rerunning with
more ``--fields`` (everything else the same) adds shards and keeps the finished ones (with
fewer it uses the first ones).  The manifest holds the method's *resolved* options (e.g.
the population calibration SuperCALS loaded), so a run is never resumed with a method
that has changed under it.  ``shear.json`` is computed
from all shards, sorted by (field, unit, member, sign), with bootstraps from fixed seeds and
no timings or paths in it, so it is byte-identical for any ``workers`` and after a resume.
ducc0 and scipy.fft run single-threaded in each worker; parallelism is across shards.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
import zipfile
from pathlib import Path

import numpy as np

from ..config import SimulationConfig
from ..errors import ConfigError, DatasetError
from .executor import local_worker_environ as _local_worker_environ  # noqa: F401
from .executor import manifest_matches, run_tasks

__all__ = ["run_shear", "shear_shard", "load_rows", "summarise"]

log = logging.getLogger(__name__)

FORMAT_NAME = "radioshear-shear"
FORMAT_VERSION = 1
ESTIMATOR = "weighted"


def shear_shard(root: str, k: int, fields: list, seed: int, config: dict, method: str,
                options: dict, per_field: int, ring: int, protocol: str,
                shear_max: float) -> int:
    """Simulate and measure fields ``fields``; write ``root/shards/shard-k.npz``; return k."""
    from ..methods import get_method
    from .fields import ROW_COLUMNS, measure_field

    t0, c0 = time.perf_counter(), time.process_time()
    cfg = SimulationConfig.from_dict(config)
    m = get_method(method, **options)
    timing: dict = {}
    parts = [measure_field(f, seed=seed, cfg=cfg, method=m, per_field=per_field, ring=ring,
                           protocol=protocol, shear_max=shear_max, timing=timing)
             for f in fields]
    rows = {c: np.concatenate([p[c] for p in parts]) for c in ROW_COLUMNS}
    timing["total"] = time.perf_counter() - t0
    timing["cpu"] = time.process_time() - c0  # CPU seconds: robust to other jobs' load
    out = Path(root) / "shards" / f"shard-{k:05d}.npz"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".partial")
    with open(tmp, "wb") as fh:
        np.savez(fh, shard_fields=np.asarray(fields, np.int64),
                 **{f"t_{key}": np.float64(v) for key, v in timing.items()}, **rows)
    os.replace(tmp, out)
    return k


def _shear_shard_task(*args):
    """Module-level indirection so tests can replace :func:`shear_shard`."""
    return shear_shard(*args)


def _shard_ok(path: Path, fields: list, n_rows: int) -> bool:
    try:
        with np.load(path) as z:
            return (list(z["shard_fields"]) == list(fields) and z["field"].shape == (n_rows,))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return False


def load_rows(out, *, with_timing: bool = False, paths=None):
    """Per-image rows of ``paths`` (default: every shard under ``out/shards``), sorted by
    (field, unit, member, sign); with ``with_timing`` also the shards' summed timings."""
    from .fields import ROW_COLUMNS

    if paths is None:
        paths = sorted((Path(out) / "shards").glob("shard-*.npz"))
    if not paths:
        raise DatasetError(f"shear run {out}: no shards")
    parts, timing = [], {}
    for p in paths:
        with np.load(p) as z:
            parts.append({c: z[c] for c in ROW_COLUMNS})
            for key in z.files:
                if key.startswith("t_"):
                    timing[key[2:]] = timing.get(key[2:], 0.0) + float(z[key])
    rows = {c: np.concatenate([p[c] for p in parts]) for c in ROW_COLUMNS}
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


def _clean(x):
    """JSON-safe copy: non-finite floats become None, numpy scalars Python numbers."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(json.dumps(_clean(data), indent=2, sort_keys=True, allow_nan=False) + "\n",
                   "utf-8")
    os.replace(tmp, path)


def _check(name, value, ok, what):
    if not ok:
        raise ConfigError(name, value, what)


def _is_int(v):
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def run_shear(*, method: str, n_fields: int, per_field: int, out, seed: int = 0,
              protocol: str = "pairs", ring: int = 2, shear_max: float = 0.1,
              config: SimulationConfig | None = None, workers: int = 1,
              scheduler: str | None = None, shard_size: int = 1, progress: bool = True,
              n_boot: int = 1000, method_options: dict | None = None,
              overwrite: bool = False, plots: bool = True) -> dict:
    """Run (or resume) a shear-recovery experiment and write its outputs.

    Parameters
    ----------
    method : str
        Registry name of the shape method.
    n_fields, per_field : int
        Fields, and galaxies per field (a multiple of ``ring``).
    out : path
        Output directory (module docstring); an existing run with the same parameters
        resumes, one with other parameters is refused unless ``overwrite``.
    seed : int
        Master seed.
    protocol : {"pairs", "paired-noise"}
    ring : int
        Orientations per drawn galaxy, >= 2 (2: 90° pairs).
    shear_max : float
        γ1, γ2 ~ U(-shear_max, shear_max), 0 < shear_max < 1.
    config : SimulationConfig, optional
    workers, scheduler
        Local Dask workers (1: in this process), or the address of a Dask scheduler (its
        workers write the shards, so ``out`` must be on a filesystem they share).
    shard_size : int
        Fields per shard (and per task).
    n_boot : int
        Bootstrap resamples (fields, and units), >= 2.
    method_options : dict, optional
        Keyword arguments of the method's constructor.

    Returns
    -------
    dict
        The ``shear.json`` document plus ``"timing"`` (seconds summed over shards,
        ``wall_s`` of this call, and the number of shards run now).
    """
    from ..methods import available_methods
    from ..methods.registry import method_class
    from ..simulate.fields import PROTOCOLS, signs_of

    t_start = time.perf_counter()
    _check("--method", method, isinstance(method, str) and method in available_methods(),
           f"one of {', '.join(available_methods())}")
    _check("--fields", n_fields, _is_int(n_fields) and n_fields >= 1, "an integer >= 1")
    _check("--ring", ring, _is_int(ring) and ring >= 2, "an integer >= 2")
    _check("--per-field", per_field, _is_int(per_field) and per_field >= ring
           and per_field % ring == 0,
           f"a positive multiple of --ring = {ring} (galaxies come in rotated "
           f"{'pairs' if ring == 2 else 'rings'})")
    _check("--seed", seed, _is_int(seed) and seed >= 0, "a non-negative integer")
    _check("--protocol", protocol, protocol in PROTOCOLS, f"one of {PROTOCOLS}")
    _check("--shear-max", shear_max,
           isinstance(shear_max, (int, float)) and not isinstance(shear_max, bool)
           and math.isfinite(shear_max) and 0 < shear_max < 1, "a number in (0, 1)")
    _check("--workers", workers, _is_int(workers) and workers >= 1, "an integer >= 1")
    _check("--shard-size", shard_size, _is_int(shard_size) and shard_size >= 1,
           "an integer >= 1")
    _check("--bootstrap", n_boot, _is_int(n_boot) and n_boot >= 2, "an integer >= 2")
    method_options = dict(method_options or {})
    try:
        cls = method_class(method)
    except ImportError as exc:
        raise ConfigError("--method", method, f"a method that can be imported ({exc})") \
            from None
    try:
        # bad options fail before any work; the resolved options (e.g. the calibration a
        # method loaded) key the resume state and are reported in shear.json
        resolved = _clean(getattr(cls(**method_options), "options", {}) or {})
    except TypeError as exc:
        raise ConfigError("--method-options", method_options,
                          f"options {method!r} accepts ({exc})") from None
    cfg = SimulationConfig() if config is None else config
    if cfg.imaging.wgridding:
        raise ConfigError("imaging.wgridding", True, "false for shear runs (fast image path)")
    n_signs = len(signs_of(protocol))
    root = Path(out)
    manifest = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "method": method,
                "method_options": _clean(method_options), "resolved_options": resolved,
                "protocol": protocol,
                "n_fields": int(n_fields), "per_field": int(per_field), "ring": int(ring),
                "seed": int(seed), "shear_max": float(shear_max),
                "shard_size": int(shard_size), "config": cfg.to_dict()}
    mpath = root / "manifest.json"
    if mpath.exists():
        same = manifest_matches(mpath, _clean(manifest), ignore=("n_fields",))
        if not same:  # a different n_fields only adds (or leaves out) whole shards
            if not overwrite:
                raise DatasetError(f"shear run {root}: exists with different parameters; "
                                   "choose another --out or pass --overwrite")
            import shutil

            shutil.rmtree(root / "shards", ignore_errors=True)
    elif root.exists() and any(root.iterdir()) and not overwrite:
        raise DatasetError(f"shear run {root}: directory exists and is not a radioshear "
                           "shear run; choose another --out")
    root.mkdir(parents=True, exist_ok=True)
    _write_json(mpath, manifest)

    tasks, paths = [], []
    for k, first in enumerate(range(0, n_fields, shard_size)):
        fields = list(range(first, min(first + shard_size, n_fields)))
        path = root / "shards" / f"shard-{k:05d}.npz"
        paths.append(path)
        if path.exists() and _shard_ok(path, fields, len(fields) * per_field * n_signs):
            continue
        tasks.append((str(root), k, fields, int(seed), cfg.to_dict(), method, method_options,
                      int(per_field), int(ring), protocol, float(shear_max)))
    n_shards = len(paths)
    log.info("%d of %d shards to run", len(tasks), n_shards)
    run_tasks(_shear_shard_task, tasks, workers=workers, scheduler=scheduler,
              progress=progress, total=n_shards, done=n_shards - len(tasks),
              desc="shear", unit="shard")
    rows, timing = load_rows(root, with_timing=True, paths=paths)
    doc = summarise(rows, method=method, method_options=resolved,
                    protocol=protocol, ring=ring, per_field=per_field, n_fields=n_fields,
                    seed=seed, shear_max=shear_max, n_boot=n_boot, config=cfg.to_dict())
    _write_json(root / "shear.json", doc)
    if plots:
        from ..plotting.shear import plot_field_fit, plot_selection_curves

        title = f"{method}, {protocol}, {doc['n_galaxies']:,} galaxies"
        plot_selection_curves(doc["curves"], root, title=title)
        plot_field_fit(doc["fields"], root / "shear_fit.png", title=title)
    timing["shards_run"] = len(tasks)
    timing["wall_s"] = time.perf_counter() - t_start
    _write_json(root / "timing.json", timing)
    return {**doc, "timing": timing}
