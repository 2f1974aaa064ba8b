"""The Table 1 benchmark: every method on the same sources, metrics, table and figure.

Output directory ``RESULTS``::

    RESULTS/bench.json                 metrics per method (schema below)
    RESULTS/table1.md                  Table 1-style Markdown, both components
    RESULTS/fig4_residuals.png         Fig. 4: ε̂₁ − ε₁ against ε₁ (KDE contours, fits)
    RESULTS/sources_<method>.fits      per-source results of each method
    RESULTS/parts/<method>-<options hash>/part-NNNNN.fits   per-chunk results (resume)

``bench.json``::

    {"n_sources": int, "dataset": str, "seed": int,
     "methods": {NAME: {"rmse": [r1, r2], "pearson": [p1, p2], "m": [m1, m2],
                        "m_err": [..], "c": [c1, c2], "c_err": [..],
                        "resolved_fraction": f, "time_per_source_s": t (median),
                        "time_mean_s": t, "n_resolved": k, "options": {...}}}}

Chunks are written atomically as they finish, so an interrupted bench resumes without
redoing finished sources.  Methods that need visibilities get them from the dataset
(stored, or regenerated bit-identically from each source's seed).
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np

from ..errors import ConfigError, DatasetError
from ..io.dataset import Dataset
from .executor import run_tasks

__all__ = ["run_bench", "measure_chunk", "load_results"]

log = logging.getLogger(__name__)

_COLUMNS = ("index", "e1_true", "e2_true", "e1", "e2", "e1_err", "e2_err", "weight", "flag",
            "seconds", "snr", "flux_jy", "hlr_arcsec", "sersic_n")


def measure_chunk(data: str, method: str, options: dict, indices: list, out: str) -> int:
    """Measure sources ``indices`` of dataset ``data`` with ``method``; write ``out``."""
    from astropy.table import Table

    from ..methods import flag_names, get_method

    ds = Dataset(data)
    m = get_method(method, **_dataset_options(method, options, ds))
    rows = {k: [] for k in _COLUMNS}
    extras: dict[str, list] = {}
    names = []
    step = max(1, int(getattr(m, "batch_size", 1))) if not m.needs_visibilities else 1
    n_done = 0
    for start in range(0, len(indices), step):
        group = indices[start:start + step]
        observations = [ds.observation(i, visibilities=m.needs_visibilities) for i in group]
        for i, obs, res in zip(group, observations, m.measure_many(observations),
                               strict=True):
            cat = obs.catalogue
            vals = {"index": i, "e1_true": cat["g1"], "e2_true": cat["g2"], "e1": res.e1,
                    "e2": res.e2, "e1_err": res.e1_err, "e2_err": res.e2_err,
                    "weight": res.weight, "flag": res.flag, "seconds": res.seconds,
                    "snr": cat["snr"], "flux_jy": cat["flux_jy"],
                    "hlr_arcsec": cat["hlr_arcsec"], "sersic_n": cat["sersic_n"]}
            for k in _COLUMNS:
                rows[k].append(vals[k])
            for k, v in res.extra.items():
                extras.setdefault(k, [np.nan] * n_done).append(float(v))
            n_done += 1
            for v in extras.values():
                if len(v) < n_done:
                    v.append(np.nan)
            names.append(flag_names(res.flag))
        del observations
    t = Table({k: np.asarray(v) for k, v in rows.items()})
    t["flag_name"] = names
    for k, v in extras.items():
        t[f"x_{k}"] = np.asarray(v, float)
    t.meta["METHOD"] = method
    outp = Path(out)
    outp.parent.mkdir(parents=True, exist_ok=True)
    tmp = outp.with_suffix(".fits.partial")
    t.write(tmp, format="fits", overwrite=True)
    os.replace(tmp, outp)
    return len(indices)


def _dataset_options(method: str, options: dict, ds: Dataset) -> dict:
    """Options of ``method`` on ``ds``: a method whose priors are the population's gets the
    dataset's population configuration unless the user gave one."""
    from ..methods.registry import method_class

    if getattr(method_class(method), "accepts_population_config", False) \
            and "population" not in options:
        return {**options, "population": ds.config.population}
    return options


def _parts_dir(out: Path, method: str, options: dict, ds: Dataset) -> Path:
    """Resume state is keyed by method, options and the dataset's seed and configuration
    (which fix every source bit for bit): anything else gives other results."""
    import hashlib

    ident = {"options": options, "seed": ds.seed, "config": ds.manifest["config"],
             "path": ds.manifest["path"]}
    key = hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode()) \
        .hexdigest()[:10]
    return Path(out) / "parts" / f"{method}-{key}"


def load_results(out: Path, method: str, options: dict | None, ds: Dataset):
    """All per-source results of ``method`` (run with ``options`` on ``ds``) under ``out``."""
    from astropy.table import Table, vstack

    parts = sorted(_parts_dir(out, method, options or {}, ds).glob("part-*.fits"))
    if not parts:
        raise DatasetError(f"bench results {out}: no results for method {method!r}")
    t = vstack([Table.read(p) for p in parts], metadata_conflicts="silent")
    t.sort("index")
    return t


def _fmt(v, scale=1.0, err=None, digits=3):
    if v is None or not np.isfinite(v):
        return "—"
    s = f"{v * scale:.{digits}f}"
    if err is not None and np.isfinite(err):
        s += f" ± {err * scale:.{digits}f}"
    return s


def markdown_table(results: dict, n_sources: int) -> str:
    """Table 1 of the reference (both components) as Markdown."""
    head = ("| Method | RMSE₁ | RMSE₂ | ρ₁ | ρ₂ | m₁ [10⁻³] | m₂ [10⁻³] | c₁ [10⁻⁴] | "
            "c₂ [10⁻⁴] | time [s] (median / mean) | % resolved |")
    lines = [f"Shape measurement on {n_sources} simulated sources.", "", head,
             "|" + "---|" * 11]
    for name, r in results.items():
        m = [_fmt(r["m"][a], 1e3, r["m_err"][a], 1) for a in (0, 1)]
        c = [_fmt(r["c"][a], 1e4, r["c_err"][a], 1) for a in (0, 1)]
        lines.append(
            f"| {name} | {_fmt(r['rmse'][0])} | {_fmt(r['rmse'][1])} | "
            f"{_fmt(r['pearson'][0])} | {_fmt(r['pearson'][1])} | {m[0]} | {m[1]} | "
            f"{c[0]} | {c[1]} | {_fmt(r['time_per_source_s'])} / {_fmt(r['time_mean_s'])} | "
            f"{100 * r['resolved_fraction']:.2f} |")
    return "\n".join(lines) + "\n"


def run_bench(*, data: str | Path | None, methods: list[str], out: str | Path,
              n: int | None = None, simulate: int | None = None, seed: int = 0,
              config=None, workers: int = 1, scheduler: str | None = None,
              chunk: int = 32, progress: bool = True, method_options: dict | None = None,
              figure: bool = True) -> dict:
    """Run ``methods`` on a dataset and write the benchmark outputs (module docstring).

    Parameters
    ----------
    data : path or None
        Dataset directory; with ``simulate`` it is created (default ``out/dataset``).
    methods : list of str
        Registry names.
    n : int, optional
        Use the first ``n`` sources (default all).
    simulate : int, optional
        Simulate this many sources with ``seed`` (and ``config``) first; resumes.
    """
    from ..methods.registry import method_class
    from .simulate import simulate_dataset

    if not methods:
        raise ConfigError("--methods", methods, "at least one method name")
    classes = {name: method_class(name) for name in methods}  # unknown names fail here
    method_options = method_options or {}
    # bad options fail before any work; resolved options (e.g. the calibration a method
    # loaded) key the resume state
    for name, cls in classes.items():
        cls(**method_options.get(name, {}))
    resolved = {}
    out = Path(out)
    if simulate is not None:
        data = out / "dataset" if data is None else Path(data)
        simulate_dataset(data, n=simulate, seed=seed, config=config, progress=progress,
                         workers=workers, scheduler=scheduler)
    if data is None:
        raise ConfigError("--data", None, "a dataset directory (or --simulate N)")
    ds = Dataset(data)
    for name, cls in classes.items():
        resolved[name] = getattr(cls(**_dataset_options(name, method_options.get(name, {}),
                                                        ds)), "options", {})
    n_use = ds.n_sources if n is None else n
    if not 1 <= n_use <= ds.n_sources:
        raise ConfigError("--n", n, f"between 1 and the dataset's {ds.n_sources} sources")
    out.mkdir(parents=True, exist_ok=True)
    tasks = []
    n_chunks = 0
    for name in methods:
        for k, first in enumerate(range(0, n_use, chunk)):
            idx = list(range(first, min(first + chunk, n_use)))
            part = _parts_dir(out, name, resolved[name], ds) / \
                f"part-{k:05d}-{first}-{idx[-1]}.fits"
            n_chunks += 1
            if part.exists():
                continue
            tasks.append((str(ds.root), name, method_options.get(name, {}), idx, str(part)))
    run_tasks(_measure_chunk_task, tasks, workers=workers, scheduler=scheduler, progress=progress,
              total=n_chunks, done=n_chunks - len(tasks), desc="bench", unit="chunk")
    from ..metrics import shape_metrics

    results, tables = {}, {}
    for name in methods:
        t = load_results(out, name, resolved[name], ds)
        t = t[t["index"] < n_use]
        tables[name] = t
        t.write(out / f"sources_{name}.fits", overwrite=True)
        et = np.stack([t["e1_true"], t["e2_true"]], axis=1)
        ee = np.stack([t["e1"], t["e2"]], axis=1)
        r = shape_metrics(et, ee, np.asarray(t["flag"]), np.asarray(t["seconds"]))
        r["options"] = resolved[name]
        results[name] = r
    summary = {"n_sources": int(n_use), "dataset": str(ds.root), "seed": ds.seed,
               "methods": results}
    tmp = out / "bench.json.partial"
    tmp.write_text(json.dumps(summary, indent=2, default=_jsonable) + "\n")
    os.replace(tmp, out / "bench.json")
    (out / "table1.md").write_text(markdown_table(results, n_use))
    if figure:
        from ..plotting import plot_residuals

        plot_residuals(tables, out / "fig4_residuals.png")
    return summary


def _jsonable(x):
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    return str(x)


def _measure_chunk_task(*args):
    """Module-level indirection (tests replace :func:`measure_chunk`)."""
    return measure_chunk(*args)
