"""RMSE and ρ per SNR quartile from ``radioshear bench`` output tables.

Usage::

    .venv/bin/python benchmarks/snr_quartiles.py OUT/sources_deepshape.fits [more.fits ...]

Each table (``sources_<method>.fits`` of a bench run) is split at the SNR quartiles of
the first one (so the rows of runs on the same data compare like with like); prints the
per-component RMSE and Pearson ρ of resolved sources in each quartile and overall.
"""

from __future__ import annotations

import sys

import numpy as np


def main() -> None:
    from pathlib import Path

    from astropy.table import Table

    from radioshear.metrics import shape_metrics

    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for p in sys.argv[1:]:
        if not Path(p).is_file():
            sys.exit(f"snr_quartiles: {p}: no such file (expected a bench run's "
                     "sources_<method>.fits)")
    tables = [Table.read(p) for p in sys.argv[1:]]
    need = {"snr", "flag", "e1", "e2", "e1_true", "e2_true"}
    for p, t in zip(sys.argv[1:], tables, strict=True):
        if need - set(t.colnames):
            sys.exit(f"snr_quartiles: {p}: lacks the columns {sorted(need - set(t.colnames))}"
                     " (expected a bench run's sources_<method>.fits)")
    edges = np.quantile(np.asarray(tables[0]["snr"]), [0, 0.25, 0.5, 0.75, 1])
    print("SNR quartile edges:", np.round(edges, 1))
    print("| table | quartile | n | RMSE₁ | RMSE₂ | ρ₁ | ρ₂ |\n|---|---|---|---|---|---|---|")
    for path, t in zip(sys.argv[1:], tables, strict=True):
        ok = np.asarray(t["flag"]) == 0
        snr = np.asarray(t["snr"])
        q = np.clip(np.searchsorted(edges, snr, side="right") - 1, 0, 3)
        for name, sel in [*((f"Q{k + 1}", ok & (q == k)) for k in range(4)), ("all", ok)]:
            if sel.sum() < 3:
                print(f"| {path} | {name} | {sel.sum()} | – | – | – | – |")
                continue
            rows = t[sel]
            met = shape_metrics(np.stack([rows["e1_true"], rows["e2_true"]], 1),
                                np.stack([rows["e1"], rows["e2"]], 1), rows["flag"], [])
            rmse, rho = met["rmse"], met["pearson"]
            print(f"| {path} | {name} | {sel.sum()} | {rmse[0]:.4f} | {rmse[1]:.4f} | "
                  f"{rho[0]:.4f} | {rho[1]:.4f} |")


if __name__ == "__main__":
    main()
