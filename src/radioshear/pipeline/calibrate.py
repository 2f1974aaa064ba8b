"""Population-level calibration of SuperCALS on a separate simulated set.

``radioshear calibrate supercals --simulate N --seed S --out FILE`` simulates N sources with
radioshear's own simulator (a seed different from any test set), runs SuperCALS with the
source-level calibration only, fits ``ε̂_src − ε = m ε + c`` per component on the resolved
sources and writes a small versioned JSON file recording the command, seed, git revision
and configuration that made it.
"""

from __future__ import annotations

import datetime
from pathlib import Path

import numpy as np

from ..io.atomic import write_json
from ..provenance import git_revision as _git_revision

__all__ = ["calibrate_supercals", "CALIBRATION_FORMAT"]

CALIBRATION_FORMAT = 1


def calibrate_supercals(*, out, data=None, simulate=None, seed=999, work="calibration-work",
                        workers=1, progress=True, command="") -> dict:
    """Fit and write SuperCALS' population calibration; returns the written record.

    Parameters
    ----------
    out : path
        The calibration JSON file to write.
    data : path, optional
        Calibration dataset; with ``simulate`` it is created (default ``work/dataset``).
    simulate : int, optional
        Simulate this many sources with ``seed`` first.
    seed : int
        Seed of ``simulate`` (never one of a test set).
    work : path
        Scratch directory of the bench run (resumable).
    workers : int
        Local worker processes.
    command : str
        The command line that made the file, recorded in it.
    """
    from .. import __version__
    from ..io.dataset import Dataset
    from ..methods import get_method
    from ..methods.supercals import fit_population_calibration
    from .bench import load_results, run_bench
    from .runs import BenchRun

    work = Path(work)
    summary = run_bench(BenchRun(data=data, methods=("supercals",), out=work,
                                 simulate=simulate, seed=seed, workers=workers,
                                 progress=progress, figure=False,
                                 method_options={"supercals": {"population": "none"}}))
    ds = Dataset(summary["dataset"])
    t = load_results(work, "supercals", get_method("supercals", population="none").options, ds,
                     n=summary["n_sources"])
    # columns a failed source lacks (its extras) are masked after the parts are stacked
    e_true = np.stack([_values(t, "e1_true"), _values(t, "e2_true")], axis=1)
    e_src = np.stack([_values(t, "x_e1_src"), _values(t, "x_e2_src")], axis=1)
    ok = ((np.asarray(t["flag"]) == 0) & np.isfinite(_values(t, "e1"))
          & np.all(np.isfinite(e_src), axis=1))
    e_true, e_src = e_true[ok], e_src[ok]
    fit = fit_population_calibration(e_true, e_src)
    record = {"format": CALIBRATION_FORMAT, "method": "supercals", **fit,
              "n_sources": int(len(t)), "dataset_seed": ds.seed,
              "dataset_config": ds.manifest["config"], "command": command,
              "git_revision": _git_revision(), "radioshear_version": __version__,
              "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
              "source_level_metrics": summary["methods"]["supercals"]}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, record, indent=2, sort_keys=False)
    return record


def _values(table, name: str) -> np.ndarray:
    """Column ``name`` as float64, masked entries as NaN."""
    col = table[name]
    if hasattr(col, "filled"):
        col = col.filled(np.nan)
    return np.asarray(col, dtype=np.float64)
