"""Shear M and C of lensfit in fields, with and without source separation (issue 16 item 4).

    PYTHONPATH=src python benchmarks/bench_field_shear.py run --seed 1616 --fields 48 \\
        --size 3 --integration-s 1200 --workers 2 --out /tmp/fsh \\
        --json benchmarks/results/fieldshear/run-1616.json \\
        --png benchmarks/results/fieldshear/m-vs-distance-1616.png
    PYTHONPATH=src python benchmarks/bench_field_shear.py sampling --seed 7 --fields 2 \\
        --size 3 --json benchmarks/results/fieldshear/sampling.json

``run``: the protocol of :mod:`radioshear.pipeline.field_shear` (four skies per field:
the field and its 90° twin at ±γ, one noise realisation; lensfit per separation on the
field and on each weak-lensing galaxy alone), then
:func:`~radioshear.pipeline.field_shear_stats.field_shear_summary`; prints a Markdown
table and writes the summary (JSON) and the figure (M against neighbour distance).
``--integration-s`` coarsens the 8 h track's time sampling (the radiometer σ of a
visibility scales as ``1/sqrt(integration)``, so every source's SNR is unchanged).

``sampling``: the check that the coarser sampling does not move the isolated M: the
isolated fits alone, **noise-free**, at 300 s and at ``--integration-s`` on the same
galaxies; M of each and the largest per-image difference of e.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import time

import numpy as np


def _run(args, integration_s: float, **extra):
    from radioshear.config import FieldConfig, SimulationConfig
    from radioshear.pipeline.field_shear import FieldShearRun

    cfg = SimulationConfig()
    cfg = dataclasses.replace(cfg, telescope=dataclasses.replace(
        cfg.telescope, integration_s=float(integration_s)))
    return FieldShearRun(seed=args.seed, n_fields=args.fields, first_field=args.first_field,
                         config=cfg, field=FieldConfig(size_arcmin=args.size),
                         shear_max=args.shear_max, fit_flux_min_ujy=args.fit_flux_min,
                         **extra)


#: Which error the tables show: "M_err" (field bootstrap; it needs a few tens of
#: fields), "M_err_units" (galaxies resampled within each field) or "M_err_ols".
ERR = {"key": "M_err"}


def _fmt(est, a, scale=1e3):
    m, e = est["M"][a], est[ERR["key"]][a]
    if m is None:
        return "–"
    return f"{m * scale:+.2f} ± {e * scale:.2f}" if e is not None else f"{m * scale:+.2f}"


def _fmt_c(est, a, scale=1e4):
    c, e = est["C"][a], est[ERR["key"].replace("M_", "C_")][a]
    if c is None:
        return "–"
    return f"{c * scale:+.2f} ± {e * scale:.2f}" if e is not None else f"{c * scale:+.2f}"


def markdown(summary: dict) -> str:
    """The summary's tables (M and ΔM in 1e-3, C in 1e-4; errors: :data:`ERR`)."""
    iso = summary["isolated"]
    lines = [f"errors: {ERR['key']}; {summary['n_fields']} fields, "
             f"{summary['n_galaxies']} weak-lensing galaxies "
             f"(each ×2 twin ×2 shear signs); density {summary['density']['wl']:.2f} "
             "arcmin⁻² before flags; "
             + ", ".join(f"{k.replace('_kept', '')} keeps {v:.2f}"
                         for k, v in summary["density"].items() if k.endswith("_kept")),
             "",
             "| variant | units | M₁ (1e-3) | M₂ (1e-3) | C₁ (1e-4) | C₂ (1e-4) "
             "| ΔM₁ = M − M_iso | ΔM₂ | ΔC₁ (1e-4) | ΔC₂ | RMSE e₁/e₂ | RMSE / iso |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|",
             f"| isolated (all its units) | {iso['n_units']} | {_fmt(iso, 0)} | {_fmt(iso, 1)} "
             f"| {_fmt_c(iso, 0)} | {_fmt_c(iso, 1)} | | | | | | |"]
    for name, b in summary["variants"].items():
        for tag, blk in [("all", b["all"]), *[(f"d_nn {x['lo']:g}–{x['hi'] or '∞'}″", x)
                                            for x in b["bins"]],
                         ("d_nn ≥ 3″", b["beyond_3arcsec"])]:
            m = blk.get("M")
            sh = blk["shape"]
            rm = "/".join(f"{v:.3f}" for v in sh["rmse"]) if sh["rmse"][0] is not None else "–"
            ra = "/".join(f"{v:.2f}±{math.nan if e is None else e:.2f}"
                          for v, e in zip(sh["ratio"], sh["ratio_err"], strict=True)) \
                if sh["ratio"][0] is not None else "–"
            d = blk["delta"]
            mm = (_fmt(m, 0), _fmt(m, 1), _fmt_c(m, 0), _fmt_c(m, 1)) if m else ("",) * 4
            lines.append(f"| {name}, {tag} | {blk['n_units']} | " + " | ".join(mm)
                         + f" | {_fmt(d, 0)} | {_fmt(d, 1)} | {_fmt_c(d, 0)} | {_fmt_c(d, 1)} "
                         f"| {rm} | {ra} |")
        if b["all"]["M_isolated"]["M"][0] is not None:
            mi = b["all"]["M_isolated"]
            lines.append(f"| isolated on {name}'s units | {b['all']['n_units']} | "
                         f"{_fmt(mi, 0)} | {_fmt(mi, 1)} | {_fmt_c(mi, 0)} | {_fmt_c(mi, 1)} "
                         "| | | | | | |")
    return "\n".join(lines)


def cmd_run(args) -> dict:
    from radioshear.io.atomic import write_json
    from radioshear.pipeline.field_shear import finished_fields, read_field_rows, run_field_shear
    from radioshear.pipeline.field_shear_stats import field_shear_summary
    from radioshear.plotting.field_shear import plot_m_against_distance

    run = _run(args, args.integration_s)
    t0, c0 = time.perf_counter(), time.process_time()
    if args.summary_only:  # the fields finished so far (a run stopped early)
        fields = finished_fields(run, args.out)
        rows, timing = read_field_rows(run, args.out, fields)
    else:
        fields = list(run.fields)
        rows, timing = run_field_shear(run, args.out, workers=args.workers,
                                       progress=not args.no_progress)
    wall = time.perf_counter() - t0
    summary = field_shear_summary(rows, variants=run.separations, n_fields=len(fields),
                                  area_arcmin2=args.size**2, n_boot=args.boot,
                                  seed=args.seed, flux_min_ujy=args.wl_flux_min)
    doc = {"summary": summary, "fields": fields, "timing": timing, "wall_s": wall,
           "main_cpu_s": time.process_time() - c0, "machine": platform.processor() or
           platform.machine(), "cpus": os.cpu_count(), "load_avg": os.getloadavg(),
           "args": vars(args)}
    if args.json:
        write_json(args.json, doc)
    if args.png:
        plot_m_against_distance(summary, args.png)
    print(markdown(summary))
    print(f"\nfields: {timing.get('total', 0):.0f} s wall, {timing.get('cpu', 0):.0f} s CPU "
          f"summed; run wall {wall:.0f} s; {timing.get('n_sources', 0):.0f} sources, "
          f"{timing.get('n_fitted', 0):.0f} fitted, {timing.get('n_wl', 0):.0f} WL")
    return doc


def cmd_sampling(args) -> dict:
    from radioshear.io.atomic import write_json
    from radioshear.pipeline.field_shear import run_field_shear
    from radioshear.pipeline.field_shear_stats import field_shear_summary

    out = {}
    rows_by = {}
    for integ in (300.0, args.integration_s):
        run = _run(args, integ, separations=(), noise_free=True)
        c0 = time.process_time()
        rows, timing = run_field_shear(run, f"{args.out}/sampling-{integ:g}",
                                       progress=not args.no_progress)
        s = field_shear_summary(rows, variants=(), n_fields=run.n_fields,
                                area_arcmin2=args.size**2, n_boot=args.boot, seed=args.seed)
        rows_by[integ] = rows
        out[f"{integ:g}"] = {"isolated": s["isolated"], "cpu_s": time.process_time() - c0,
                             "timing": timing, "snr_median": float(np.median(rows["snr"]))}
    a, b = rows_by[300.0], rows_by[args.integration_s]
    ok = (a["flag_isolated"] == 0) & (b["flag_isolated"] == 0)
    de = np.stack([a["e1_isolated"] - b["e1_isolated"], a["e2_isolated"] - b["e2_isolated"]])
    out["max_abs_de"] = float(np.max(np.abs(de[:, ok]))) if ok.any() else None
    out["rms_de"] = float(np.sqrt(np.mean(de[:, ok] ** 2))) if ok.any() else None
    out["snr_ratio"] = float(np.median(b["snr"] / a["snr"]))
    out["n_images"] = int(ok.sum())
    if args.json:
        write_json(args.json, {**out, "args": vars(args)})
    print(json.dumps(out, indent=1, default=str))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("command", choices=("run", "sampling"))
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--fields", type=int, default=4)
    p.add_argument("--first-field", type=int, default=0)
    p.add_argument("--size", type=float, default=3.0, help="field side, arcmin")
    p.add_argument("--integration-s", type=float, default=1200.0)
    p.add_argument("--shear-max", type=float, default=0.05)
    p.add_argument("--fit-flux-min", type=float, default=5.0, help="µJy")
    p.add_argument("--wl-flux-min", type=float, default=0.0,
                   help="run: summarise only galaxies at least this bright, µJy (0: all of "
                        "the weak-lensing sample, ≥ 18.2 µJy)")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--boot", type=int, default=1000)
    p.add_argument("--out", required=True, help="folder of the shards (resumable)")
    p.add_argument("--json")
    p.add_argument("--png")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--summary-only", action="store_true",
                   help="run: summarise the fields finished so far, compute nothing")
    p.add_argument("--errors", choices=("fields", "units", "ols"), default="fields",
                   help="run: the error the tables show (field bootstrap, unit bootstrap, "
                        "OLS); the JSON holds all three")
    args = p.parse_args(argv)
    ERR["key"] = {"fields": "M_err", "units": "M_err_units", "ols": "M_err_ols"}[args.errors]
    return cmd_run(args) if args.command == "run" else cmd_sampling(args)


if __name__ == "__main__":
    main()
