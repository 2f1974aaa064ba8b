"""Every shape method on the galaxies of one simulated field, against truth (issue 16,
item 3: the image methods on neighbour-subtracted stamps with the field's PSF, and
DeepShape's PSF domain in a field).

``DIR`` holds ``field.ms`` and ``truth.fits`` (``radioshear simulate-field``).  Unless
``--report-only``, the sources above the field's weak-lensing cut (truth's ``is_wl``) are
written as a positions-only catalogue (no flux or size: lensfit seeds itself) and
measured by ``radioshear measure DIR/field.ms --methods ... --catalog`` (the default
separation, neighbour subtraction).  Then, per method: flagged rows and why (DeepShape's
``OUTSIDE_DOMAIN`` flag is raised when the PSF at a source is not the PSF it was trained
on), and RMSE and Pearson ρ of e against truth's g for truth flux ≥ 50 µJy and for all.

Run::

    nice -n 5 .venv/bin/python benchmarks/bench_field_methods.py DIR
        [--methods lensfit,deepshape,moments] [--report-only]
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402


def measure(a) -> None:
    from astropy.table import Table

    from radioshear.cli import main as cli

    t = Table.read(a.dir / "truth.fits")
    t[t["is_wl"]]["ra_deg", "dec_deg"].write(a.dir / "methods-cat.fits", overwrite=True)
    rc = cli(["measure", str(a.dir / "field.ms"), "--methods", a.methods, "--catalog",
              str(a.dir / "methods-cat.fits"), "--out", str(a.dir / "methods-shapes.fits"),
              "--no-progress"])
    if rc != 0:
        raise SystemExit(f"measure failed (rc {rc})")


def report(a) -> str:
    from astropy.table import Table

    from radioshear.detection import match_to_truth
    from radioshear.methods.base import flag_names

    truth = Table.read(a.dir / "truth.fits")
    truth = truth[truth["is_wl"]]
    s = Table.read(a.dir / "methods-shapes.fits")
    m = match_to_truth(s["ra_deg"], s["dec_deg"], truth["ra_deg"], truth["dec_deg"],
                       truth_flux_jy=truth["flux_jy"], radius_arcsec=0.1)
    ti = np.flatnonzero(m.truth_detected)
    si = m.truth_index[ti]
    lines = [f"### Every method on one simulated field ({datetime.date.today()})", "",
             f"Command: `python benchmarks/bench_field_methods.py {' '.join(a.argv)}`; "
             f"{len(truth)} galaxies above the field's cut, nearest ≥ 50 µJy neighbour "
             f"{np.min(m.truth_nn_arcsec):.1f}″ (min), {np.median(m.truth_nn_arcsec):.1f}″ "
             "(median); positions-only catalogue, neighbour subtraction.", "",
             "| method | flagged (why) | n ≥ 50 µJy | RMSE e1, e2 (≥ 50 µJy) | ρ1, ρ2 "
             "(≥ 50 µJy) | RMSE e1, e2 (all unflagged) |", "|---|---|---|---|---|---|"]
    bright = np.asarray(truth["flux_jy"])[ti] >= 50e-6
    for meth in a.methods.split(","):
        flag = np.asarray(s[f"flag_{meth}"])[si]
        why = sorted({flag_names(int(f)) for f in flag if f})
        cells = []
        for sel in (bright & (flag == 0), flag == 0):
            d = [np.asarray(s[f"e{c}_{meth}"])[si][sel] - np.asarray(truth[f"g{c}"])[ti][sel]
                 for c in "12"]
            rho = [np.corrcoef(np.asarray(s[f"e{c}_{meth}"])[si][sel],
                               np.asarray(truth[f"g{c}"])[ti][sel])[0, 1] for c in "12"]
            cells.append((int(sel.sum()), [float(np.sqrt(np.mean(x ** 2))) for x in d], rho))
        (nb, rb, pb), (_, ra, _) = cells
        lines.append(f"| {meth} | {int((flag != 0).sum())} ({', '.join(why) or '-'}) | {nb} | "
                     f"{rb[0]:.3f}, {rb[1]:.3f} | {pb[0]:.3f}, {pb[1]:.3f} | "
                     f"{ra[0]:.3f}, {ra[1]:.3f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dir", type=Path)
    p.add_argument("--methods", default="lensfit,deepshape,moments")
    p.add_argument("--report-only", action="store_true")
    a = p.parse_args(argv)
    a.argv = argv
    if not a.report_only:
        measure(a)
    md = report(a)
    (a.dir / "methods.md").write_text(md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
