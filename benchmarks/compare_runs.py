"""Compare two radioshear output trees number by number (the redesign's "changes no number").

Usage::

    python benchmarks/compare_runs.py BEFORE AFTER

``BEFORE`` and ``AFTER`` each hold what ``benchmarks/reference_runs.sh`` writes: a dataset
``d200/`` (HDF5 shards, catalogue), a bench output ``bench/`` (bench.json,
sources_<method>.fits) and shear runs ``shear-*/`` (npz shards, shear.json).  Every array
and every number is compared; run-time measurements (seconds, dates, revisions, load) are
skipped.  Prints one line per file: ``identical``, or the largest absolute and relative
difference; exits 1 if any difference exceeds ``--rtol`` (default 1e-12) or a file is
missing on one side.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

import numpy as np

#: Keys (or column names) that hold measurements of the run itself, not results.
SKIP = ("seconds", "time", "date", "git", "revision", "wall", "load", "command", "version",
        "created", "host", "elapsed", "timing", "path", "dataset", "out", "root")


def _skip(key: str) -> bool:
    k = key.lower()
    # timing columns: shear shards' t_setup ... t_cpu, lensfit's x_t_grid_s ...
    return any(s in k for s in SKIP) or re.fullmatch(r"(x_)?t_\w+", k) is not None


class Diff:
    def __init__(self):
        self.abs = 0.0
        self.rel = 0.0
        self.n = 0
        self.notes: list[str] = []

    def num(self, a, b, where):
        a = np.asarray(a)
        b = np.asarray(b)
        if a.shape != b.shape:
            self.notes.append(f"{where}: shape {a.shape} vs {b.shape}")
            return
        self.n += a.size
        if a.dtype.kind in "fc" or b.dtype.kind in "fc":
            fa, fb = a.astype(np.complex128).ravel(), b.astype(np.complex128).ravel()
            both_nan = np.isnan(fa) & np.isnan(fb)
            same_inf = np.isinf(fa) & (fa == fb)
            ok = both_nan | same_inf
            d = np.where(ok, 0.0, np.abs(fa - fb))
            if np.any(np.isnan(d)):
                self.notes.append(f"{where}: NaN in one side only")
                return
            scale = np.maximum(np.abs(fa), np.abs(fb))
            rel = np.where(d > 0, d / np.where(scale > 0, scale, 1.0), 0.0)
            if d.size:
                self.abs = max(self.abs, float(d.max()))
                self.rel = max(self.rel, float(rel.max()))
        elif not np.array_equal(a, b):
            self.notes.append(f"{where}: differs")

    def obj(self, a, b, where=""):
        if _skip(where.rsplit(".", 1)[-1]):
            return
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b)):
                if _skip(str(k)):
                    continue
                if k not in a or k not in b:
                    self.notes.append(f"{where}.{k}: only in {'after' if k in b else 'before'}")
                    continue
                self.obj(a[k], b[k], f"{where}.{k}")
        elif isinstance(a, list) and isinstance(b, list):
            if len(a) != len(b):
                self.notes.append(f"{where}: length {len(a)} vs {len(b)}")
                return
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                self.obj(x, y, f"{where}[{i}]")
        elif _number(a) and _number(b):
            self.num(_f(a), _f(b), where)
        elif a != b:
            self.notes.append(f"{where}: {a!r} vs {b!r}")

    def line(self, name):
        if self.notes:
            return f"{name}: DIFFERENT ({'; '.join(self.notes[:4])})"
        if self.abs == 0.0:
            return f"{name}: identical ({self.n} values)"
        return f"{name}: max |diff| {self.abs:.3g}, max relative {self.rel:.3g} ({self.n} values)"


def _number(x):
    return x is None or (isinstance(x, (int, float)) and not isinstance(x, bool))


def _f(x):
    return math.nan if x is None else x


def compare_json(a: Path, b: Path) -> Diff:
    d = Diff()
    d.obj(json.loads(a.read_text()), json.loads(b.read_text()))
    return d


def compare_fits(a: Path, b: Path) -> Diff:
    from astropy.table import Table

    ta, tb = Table.read(a), Table.read(b)
    d = Diff()
    for name in sorted(set(ta.colnames) | set(tb.colnames)):
        if _skip(name):
            continue
        if name not in ta.colnames or name not in tb.colnames:
            d.notes.append(f"column {name}: only on one side")
            continue
        d.num(np.asarray(ta[name]), np.asarray(tb[name]), name)
    return d


def compare_npz(a: Path, b: Path) -> Diff:
    d = Diff()
    with np.load(a, allow_pickle=False) as za, np.load(b, allow_pickle=False) as zb:
        for name in sorted(set(za.files) | set(zb.files)):
            if _skip(name):
                continue
            if name not in za.files or name not in zb.files:
                d.notes.append(f"{name}: only on one side")
                continue
            d.num(za[name], zb[name], name)
    return d


def compare_h5(a: Path, b: Path) -> Diff:
    import h5py

    d = Diff()

    def walk(ga, gb, where):
        for name in sorted(set(ga.keys()) | set(gb.keys())):
            if name not in ga or name not in gb:
                d.notes.append(f"{where}/{name}: only on one side")
                continue
            xa, xb = ga[name], gb[name]
            if isinstance(xa, h5py.Group):
                walk(xa, xb, f"{where}/{name}")
            else:
                d.num(xa[()], xb[()], f"{where}/{name}")

    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        walk(fa, fb, "")
    return d


COMPARE = {".json": compare_json, ".fits": compare_fits, ".npz": compare_npz,
           ".h5": compare_h5}


def _compared(f: Path) -> bool:
    """Result files only: not bench's resume parts, not timing records."""
    return f.suffix in COMPARE and "parts" not in f.parts and not _skip(f.stem)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("before", type=Path)
    p.add_argument("after", type=Path)
    p.add_argument("--rtol", type=float, default=1e-12)
    a = p.parse_args(argv)
    files = sorted({f.relative_to(a.before) for f in a.before.rglob("*")
                    if _compared(f)}
                   | {f.relative_to(a.after) for f in a.after.rglob("*") if _compared(f)})
    bad = 0
    for rel in files:
        fa, fb = a.before / rel, a.after / rel
        if not fa.exists() or not fb.exists():
            print(f"{rel}: only in {'after' if fb.exists() else 'before'}")
            bad += 1
            continue
        d = COMPARE[rel.suffix](fa, fb)
        print(d.line(str(rel)))
        bad += bool(d.notes) or d.rel > a.rtol
    print(f"{len(files)} files compared, {bad} over tolerance (rtol {a.rtol:g})")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
