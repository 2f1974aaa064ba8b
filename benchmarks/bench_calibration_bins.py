"""M and C of a calibrated method against SNR and size (issue 15: "M against SNR and size").

Reads the rows a calibration benchmark kept (``bench_metacal.py bias --out DIR`` writes
``DIR/rows.npz`` with FPFS's or metacal moments' ``R11 … R22``;
``bench_metacal_methods.py bias --out DIR`` writes ``DIR/rows_<method>.npz`` with
``r11 … r22``), bins the units by ``--by`` columns in equal-count bins (``--bins``), and
prints per bin M and C calibrated by the bin's own mean response, and uncalibrated
(:func:`radioshear.shear.bins.bias_in_bins`, field bootstrap).  The full sample's line is
printed first (the same estimator on every unit).

    python benchmarks/bench_calibration_bins.py --rows DIR/rows_supercals.npz \\
        --label "SuperCALS, seed 8282" --by snr hlr_arcsec --bins 4 --seed 8282

Several ``--rows`` files are concatenated (a run and its extension: their fields must not
overlap).  ``snr`` is each image's product SNR (a measured quantity: its bins select on
the noise, so their calibrated M carries a selection bias the full sample does not);
``hlr_arcsec`` and ``flux_jy`` are the truth's.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform

import numpy as np


def load_rows(paths) -> dict:
    """The rows of every file, concatenated; uppercase ``R11 … R22`` renamed ``r11 … r22``."""
    parts = [dict(np.load(p)) for p in paths]
    rows = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    for c in ("11", "12", "21", "22"):
        if f"R{c}" in rows:
            rows[f"r{c}"] = rows.pop(f"R{c}")
    return rows


def _fmt(b: dict, scale: float, key: str) -> str:
    v, e = b[key], b[f"{key}_err"]
    if v is None or v[0] is None:
        return "– | –"
    return " | ".join(f"{scale * v[i]:+.2f} ± {scale * e[i]:.2f}" for i in (0, 1))


def bins(rows: dict, by: str, n_bins: int, seed: int, n_boot: int) -> tuple[list, list]:
    """Calibrated and uncalibrated :func:`bias_in_bins` of ``by``: the full sample first,
    then ``n_bins`` equal-count bins of the units' mean ``by``."""
    from radioshear.shear.bins import bias_in_bins, quantile_edges
    from radioshear.shear.estimators import RESPONSE_COLUMNS, unit_table

    raw = {k: v for k, v in rows.items() if k not in RESPONSE_COLUMNS}
    edges = quantile_edges(unit_table(rows, ring=2, protocol="paired-noise")
                           .unit_mean(rows[by]), n_bins)
    full = [float(np.min(edges)), float(np.max(edges))]
    kw = {"n_boot": n_boot, "seed": seed}
    cal = bias_in_bins(rows, by, full, **kw) + bias_in_bins(rows, by, edges, **kw)
    unc = bias_in_bins(raw, by, full, **kw) + bias_in_bins(raw, by, edges, **kw)
    return cal, unc


def table(by: str, cal: list, unc: list) -> list[str]:
    """The Markdown table of :func:`bins`' output."""
    lines = [f"| {by} bin | median | galaxies | M₁ (1e-3) | M₂ (1e-3) | C₁ (1e-4) | "
             f"C₂ (1e-4) | uncalibrated M₁ | uncalibrated M₂ |", "|---" * 9 + "|"]
    for i, (b, u) in enumerate(zip(cal, unc, strict=True)):
        name = "all" if i == 0 else f"{b['lo']:.3g}–{b['hi']:.3g}"
        lines.append(f"| {name} | {b['median']:.3g} | {b['n_galaxies']} | {_fmt(b, 1e3, 'M')} "
                     f"| {_fmt(b, 1e4, 'C')} | {_fmt(u, 1e3, 'M')} |")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rows", nargs="+", required=True)
    p.add_argument("--label", default="")
    p.add_argument("--by", nargs="+", default=["snr", "hlr_arcsec"])
    p.add_argument("--bins", type=int, default=4)
    p.add_argument("--seed", type=int, default=0, help="the bootstrap's seed")
    p.add_argument("--bootstrap", type=int, default=1000)
    p.add_argument("--json", default=None, help="also write the bins here")
    a = p.parse_args(argv)
    rows = load_rows(a.rows)
    print(f"#### {a.label}: M and C against {', '.join(a.by)} "
          f"({platform.node()}, {datetime.date.today()})\n")
    print(f"Command: `python benchmarks/bench_calibration_bins.py --rows {' '.join(a.rows)} "
          f"--by {' '.join(a.by)} --bins {a.bins} --seed {a.seed}`; M calibrated by each "
          f"bin's own mean response; errors: field bootstrap.\n")
    doc = {}
    for by in a.by:
        cal, unc = bins(rows, by, a.bins, a.seed, a.bootstrap)
        print("\n".join(table(by, cal, unc)) + "\n")
        doc[by] = cal[1:]  # the bins, calibrated
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(doc, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
