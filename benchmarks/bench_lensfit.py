"""lensfit benchmark: accuracy (both estimators), model-mismatch bias, resolved fraction and
seconds per source, on a radioshear dataset with visibilities regenerated from seed.

Run on one core (the figures for RESULTS.md were made this way)::

    taskset -c 0 .venv/bin/python benchmarks/bench_lensfit.py \\
        [--data /work/bench-data/test-1200] [--n N] [--expo-n 1000] [--timing-n 50] \\
        [--out bench-lensfit] [--json bench-lensfit/summary.json]

Stages
------
1. ``radioshear.pipeline.bench.run_bench(methods=["lensfit"], workers=1)`` on ``--data``
   (the ``radioshear bench`` path: same JSON schema, ``OUT/bench/bench.json``); the
   default estimator (ML) is in the e1/e2 columns, the posterior mean in ``x_e1_mean``/
   ``x_e2_mean`` of ``sources_lensfit.fits`` (``both=True``), so one run gives both.
   Wall time of the whole run / n = seconds per source end to end (regeneration of the
   1.85M visibilities from the seed + imaging + the fit).
2. Timing on the first ``--timing-n`` sources, per source: regeneration alone (once), and
   the fastest of ``TIMING_REPEATS`` runs of lensfit with both estimators, ML alone
   (``both=False``), posterior mean alone (the minimum discounts other jobs on the core).
3. Model mismatch and noise bias on a grid of Sérsic indices (``--bias-n`` sources each,
   the dataset's configuration with ``sersic_n`` fixed, simulated in-process): each source
   is fitted three times, on its noiseless model visibilities and on model ± the
   simulator's own noise (antithetic pair).  The noiseless fits give the model-mismatch
   m, c of the exponential fit; the pair means minus the noiseless fit give the noise bias
   (the first-order noise cancels in the pair, so its error is small); a single noisy
   fit gives the ordinary m.  Also m, c binned by Sérsic index on the dataset (noisy).
4. ``--expo-n`` sources with exponential profiles (``sersic_n`` ≈ 1, seed ``--expo-seed``)
   measured as the dataset is.

Metrics are :func:`radioshear.metrics.shape_metrics` (RMSE, Pearson ρ, ``ê - e = m e + c``
with OLS errors, resolved = flag 0).  Every stage is single-threaded (ducc0 ``nthreads=1``,
numba without ``parallel``).  A Markdown block for ``benchmarks/RESULTS.md`` is printed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from radioshear.metrics import shape_metrics  # noqa: E402

#: Sérsic-index bins of the model-mismatch table (the population draws U(0.7, 2)).
SERSIC_BINS = (0.7, 0.9, 1.1, 1.3, 1.5, 1.75, 2.0)
#: Sérsic indices of the bias stage (the population's range and the exponential).
BIAS_SERSIC = (0.7, 1.0, 1.35, 1.7, 2.0)
#: Timing: the fastest of this many runs per source and variant.
TIMING_REPEATS = 3


def wait_for(data: Path, poll_s: float = 30.0, timeout_s: float = 6 * 3600) -> None:
    """Block until ``data/manifest.json`` says ``"complete": true``."""
    t0 = time.time()
    while True:
        try:
            if json.loads((data / "manifest.json").read_text()).get("complete"):
                return
        except (OSError, ValueError):
            pass
        if time.time() - t0 > timeout_s:
            raise SystemExit(f"{data}: not complete after {timeout_s} s")
        print(f"waiting for {data} to be complete ...", flush=True)
        time.sleep(poll_s)


def metrics(true, est, flags, seconds) -> dict:
    m = shape_metrics(np.asarray(true), np.asarray(est), np.asarray(flags), np.asarray(seconds))
    return {k: m[k] for k in ("rmse", "pearson", "m", "m_err", "c", "c_err",
                              "resolved_fraction", "n_resolved", "time_per_source_s",
                              "time_mean_s")}


def estimator_columns(t) -> dict:
    """(n, 2) estimates of both estimators from a results table."""
    return {"ml": np.stack([t["x_e1_ml"], t["x_e2_ml"]], 1),
            "mean": np.stack([t["x_e1_mean"], t["x_e2_mean"]], 1)}


def rho_bound(true, err) -> float:
    """The largest ρ any estimator can reach: ``ρ² ≤ 1 - <σ²>/Var(e)`` per component with
    σ the Cramér-Rao error of each source (the exponential model's Fisher error)."""
    var = np.var(true, axis=0)
    return [float(np.sqrt(max(1 - np.mean(err[:, a] ** 2) / var[a], 0))) for a in (0, 1)]


def by_sersic(t, est, flags) -> list:
    rows = []
    true = np.stack([t["e1_true"], t["e2_true"]], 1)
    for lo, hi in zip(SERSIC_BINS[:-1], SERSIC_BINS[1:], strict=True):
        k = (np.asarray(t["sersic_n"]) >= lo) & (np.asarray(t["sersic_n"]) < hi)
        m = metrics(true[k], est[k], flags[k], np.zeros(k.sum()))
        rows.append({"n_lo": lo, "n_hi": hi, "count": int(k.sum()), **m})
    return rows


def stage_bench(data, n, out) -> tuple[dict, object, float]:
    from astropy.table import Table

    from radioshear.pipeline.bench import BenchRun, run_bench

    t0 = time.perf_counter()
    summary = run_bench(BenchRun(data=data, methods=("lensfit",), out=out, n=n, workers=1,
                                 progress=False))
    wall = time.perf_counter() - t0
    t = Table.read(Path(out) / "sources_lensfit.fits")
    return summary, t, wall


def stage_timing(data, n):
    from radioshear.io.dataset import Dataset
    from radioshear.methods.lensfit import LensFit

    ds = Dataset(data)
    methods = {"both": LensFit(), "ml": LensFit(both=False),
               "mean": LensFit(estimator="mean", both=False)}
    rec = {k: [] for k in ("regenerate", *methods)}
    parts = {k: [] for k in ("t_grid_s", "t_ml_s", "t_post_s")}
    load = [os.getloadavg()[0]]
    for i in range(n):
        t0 = time.perf_counter()
        obs = ds.observation(i, visibilities=True)
        rec["regenerate"].append(time.perf_counter() - t0)
        for name, m in methods.items():
            runs = [m.measure(obs) for _ in range(TIMING_REPEATS)]
            best = min(runs, key=lambda r: r.seconds)
            rec[name].append(best.seconds)
            if name == "both":
                for k in parts:
                    parts[k].append(min(r.extra.get(k, np.nan) for r in runs))
    load.append(os.getloadavg()[0])
    out = {k: {"median_s": float(np.median(v)), "mean_s": float(np.mean(v))}
           for k, v in {**rec, **parts}.items()}
    out["n"] = n
    out["load_average_1min"] = load
    return out


def stage_bias(data, n, seed) -> dict:
    from radioshear.io.dataset import Dataset
    from radioshear.methods.lensfit import LensFit
    from radioshear.metrics import linear_bias
    from radioshear.simulate import simulate_source

    base = Dataset(data).config
    m = LensFit()
    out = {}
    for j, sn in enumerate(BIAS_SERSIC):
        cfg = dataclasses.replace(base, population=dataclasses.replace(
            base.population, sersic_n_min=sn - 1e-4, sersic_n_max=sn + 1e-4))
        true, fits = [], {k: {"0": [], "+": [], "-": []} for k in ("ml", "mean")}
        for i in range(n):
            obs, row = simulate_source(i, seed + j, cfg, keep_visibilities=True)
            v = obs.visibilities
            noise = v.vis - v.model
            for tag, vis in (("0", v.model), ("+", v.vis), ("-", v.model - noise)):
                r = m.measure(dataclasses.replace(obs, visibilities=dataclasses.replace(
                    v, vis=vis)))
                for k in fits:
                    fits[k][tag].append((r.extra.get(f"e1_{k}", np.nan),
                                         r.extra.get(f"e2_{k}", np.nan)))
            true.append((row["g1"], row["g2"]))
        true = np.array(true)
        res = {}
        for k, f in fits.items():
            e0, ep, em = (np.array(f[t]) for t in ("0", "+", "-"))
            pair = 0.5 * (ep + em)
            res[k] = {name: [linear_bias(true[:, a], est[:, a]) for a in (0, 1)]
                      for name, est in (("noiseless", e0), ("noise_bias", true + pair - e0),
                                        ("single", ep))}
        out[str(sn)] = {"n": n, "seed": seed + j, **res}
    return out


def stage_expo(data, n, seed):
    from radioshear.io.dataset import Dataset
    from radioshear.methods.lensfit import LensFit
    from radioshear.simulate import simulate_source

    base = Dataset(data).config
    cfg = dataclasses.replace(base, population=dataclasses.replace(
        base.population, sersic_n_min=0.9999, sersic_n_max=1.0001))
    m = LensFit()
    true, est, flags, secs, err = [], {"ml": [], "mean": []}, [], [], []
    for i in range(n):
        obs, row = simulate_source(i, seed, cfg, keep_visibilities=True)
        r = m.measure(obs)
        true.append((row["g1"], row["g2"]))
        est["ml"].append((r.extra.get("e1_ml", np.nan), r.extra.get("e2_ml", np.nan)))
        est["mean"].append((r.extra.get("e1_mean", np.nan), r.extra.get("e2_mean", np.nan)))
        err.append((r.extra.get("e1_ml_err", np.nan), r.extra.get("e2_ml_err", np.nan)))
        flags.append(r.flag)
        secs.append(r.seconds)
    true = np.array(true)
    return {k: metrics(true, np.array(v), flags, secs) for k, v in est.items()} | {
        "n": n, "seed": seed, "rho_bound": rho_bound(true, np.array(err))}


def _f(x, d=3):
    return "—" if x is None or not np.isfinite(x) else f"{x:.{d}f}"


def _pm(v, e, scale, d=1):
    return f"{v * scale:+.{d}f} ± {e * scale:.{d}f}"


def markdown(res: dict) -> str:
    b, tm = res["bench"], res["timing"]
    lines = [f"### lensfit (issue 4) — {b['n']} sources of `{b['data']}`, one core", "",
             f"Command: `{res['command']}` ({res['host']}; {res['note']}).", "",
             "| Estimator | RMSE₁ | RMSE₂ | ρ₁ | ρ₂ | m₁ [10⁻³] | m₂ [10⁻³] | c₁ [10⁻⁴] | "
             "c₂ [10⁻⁴] | % resolved |", "|" + "---|" * 10]
    for name, label in (("ml", "ML (default)"), ("mean", "posterior mean")):
        r = b["metrics"][name]
        lines.append(f"| {label} | {_f(r['rmse'][0])} | {_f(r['rmse'][1])} | "
                     f"{_f(r['pearson'][0])} | {_f(r['pearson'][1])} | "
                     f"{_pm(r['m'][0], r['m_err'][0], 1e3)} | {_pm(r['m'][1], r['m_err'][1], 1e3)} "
                     f"| {_pm(r['c'][0], r['c_err'][0], 1e4)} | "
                     f"{_pm(r['c'][1], r['c_err'][1], 1e4)} | "
                     f"{100 * r['resolved_fraction']:.2f} |")
    lines += ["", f"Largest ρ any estimator reaches on these sources (Cramér-Rao, "
              f"ρ² ≤ 1 − ⟨σ²⟩/Var e): ρ₁ ≤ {_f(b['rho_bound'][0])}, "
              f"ρ₂ ≤ {_f(b['rho_bound'][1])}.", "",
              "Seconds per source (median / mean):", "",
              "| stage | median | mean |", "|---|---|---|",
              f"| end to end in `run_bench` (regenerate + both estimators), wall / n | "
              f"{_f(b['wall_per_source_s'])} | — |",
              f"| lensfit, both estimators (`seconds` column, {b['n']} sources) | "
              f"{_f(b['time_median_s'])} | {_f(b['time_mean_s'])} |"]
    for k, label in (("regenerate", "regenerate the visibilities from the seed"),
                     ("ml", "lensfit ML only (`both=False`)"),
                     ("mean", "lensfit posterior mean only"),
                     ("t_grid_s", "  of which gridding 1.85M visibilities"),
                     ("t_ml_s", "  of which ML fit"), ("t_post_s", "  of which posterior")):
        lines.append(f"| {label} ({tm['n']} sources) | {_f(tm[k]['median_s'])} | "
                     f"{_f(tm[k]['mean_s'])} |")
    lines += ["", f"Load average (1 min) during the timing: {tm['load_average_1min']}.", "",
              "Model mismatch (Sérsic n fitted with an exponential) on the dataset, binned by "
              "n (noisy, so the errors are the noise's), ê − e = m e + c per component:", "",
              "| set | estimator | count | m₁ [10⁻³] | m₂ [10⁻³] | c₁ [10⁻⁴] | c₂ [10⁻⁴] | "
              "RMSE₁ |", "|" + "---|" * 8]
    for name in ("ml", "mean"):
        for r in b["by_sersic"][name]:
            lines.append(f"| n ∈ [{r['n_lo']}, {r['n_hi']}) | {name} | {r['count']} | "
                         f"{_pm(r['m'][0], r['m_err'][0], 1e3)} | "
                         f"{_pm(r['m'][1], r['m_err'][1], 1e3)} | "
                         f"{_pm(r['c'][0], r['c_err'][0], 1e4)} | "
                         f"{_pm(r['c'][1], r['c_err'][1], 1e4)} | {_f(r['rmse'][0])} |")
    if res.get("expo"):
        e = res["expo"]
        for name in ("ml", "mean"):
            r = e[name]
            lines.append(f"| exponential (n = 1), {e['n']} sources | {name} | "
                         f"{r['n_resolved']} | {_pm(r['m'][0], r['m_err'][0], 1e3)} | "
                         f"{_pm(r['m'][1], r['m_err'][1], 1e3)} | "
                         f"{_pm(r['c'][0], r['c_err'][0], 1e4)} | "
                         f"{_pm(r['c'][1], r['c_err'][1], 1e4)} | {_f(r['rmse'][0])} |")
    if res.get("bias"):
        lines += ["", "Model mismatch (noiseless fits) and noise bias (antithetic noise pairs "
                  "minus the noiseless fit), fixed Sérsic n, ê − e = m e + c:", "",
                  "| Sérsic n | estimator | count | mismatch m₁ [10⁻³] | mismatch m₂ [10⁻³] | "
                  "mismatch c₁ [10⁻⁴] | noise-bias m₁ [10⁻³] | noise-bias m₂ [10⁻³] | "
                  "noisy m₁ [10⁻³] |", "|" + "---|" * 9]
        for sn, r in res["bias"].items():
            for k in ("ml", "mean"):
                z, nb, sg = r[k]["noiseless"], r[k]["noise_bias"], r[k]["single"]
                lines.append(f"| {sn} | {k} | {r['n']} | {_pm(z[0]['m'], z[0]['m_err'], 1e3)} "
                             f"| {_pm(z[1]['m'], z[1]['m_err'], 1e3)} | "
                             f"{_pm(z[0]['c'], z[0]['c_err'], 1e4)} | "
                             f"{_pm(nb[0]['m'], nb[0]['m_err'], 1e3)} | "
                             f"{_pm(nb[1]['m'], nb[1]['m_err'], 1e3)} | "
                             f"{_pm(sg[0]['m'], sg[0]['m_err'], 1e3)} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default="/work/bench-data/test-1200")
    ap.add_argument("--n", type=int, default=None, help="first N sources (all)")
    ap.add_argument("--out", default="bench-lensfit")
    ap.add_argument("--timing-n", type=int, default=50)
    ap.add_argument("--expo-n", type=int, default=1000)
    ap.add_argument("--expo-seed", type=int, default=2028)
    ap.add_argument("--bias-n", type=int, default=150, help="sources per Sérsic index")
    ap.add_argument("--bias-seed", type=int, default=3000)
    ap.add_argument("--json", default=None, help="summary JSON (default OUT/summary.json)")
    ap.add_argument("--note", default="", help="free text for the table (e.g. contention)")
    a = ap.parse_args(argv)
    data, out = Path(a.data), Path(a.out)
    wait_for(data)
    out.mkdir(parents=True, exist_ok=True)
    res = {"command": "taskset -c 0 .venv/bin/python benchmarks/bench_lensfit.py "
                      + " ".join(argv if argv is not None else sys.argv[1:]),
           "host": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
           "note": a.note or "other work ran on the machine's second core",
           "affinity": sorted(os.sched_getaffinity(0))}
    summary, t, wall = stage_bench(data, a.n, out / "bench")
    n = len(t)
    flags = np.asarray(t["flag"])
    true = np.stack([t["e1_true"], t["e2_true"]], 1)
    est = estimator_columns(t)
    err = np.stack([t["x_e1_ml_err"], t["x_e2_ml_err"]], 1)
    res["bench"] = {"n": n, "data": str(data), "wall_s": wall, "wall_per_source_s": wall / n,
                    "time_median_s": float(np.median(t["seconds"])),
                    "time_mean_s": float(np.mean(t["seconds"])),
                    "metrics": {k: metrics(true, v, flags, t["seconds"]) for k, v in est.items()},
                    "by_sersic": {k: by_sersic(t, v, flags) for k, v in est.items()},
                    "rho_bound": rho_bound(true[flags == 0], err[flags == 0]),
                    "flags": {str(k): int(c) for k, c in zip(*np.unique(
                        np.asarray(t["flag_name"]), return_counts=True), strict=True)},
                    "bench_json": summary["methods"]["lensfit"]}
    print(f"bench: {n} sources in {wall:.0f} s", flush=True)
    res["timing"] = stage_timing(data, min(a.timing_n, n))
    print("timing done", flush=True)
    res["bias"] = stage_bias(data, a.bias_n, a.bias_seed) if a.bias_n > 0 else None
    print("bias done", flush=True)
    res["expo"] = stage_expo(data, a.expo_n, a.expo_seed) if a.expo_n > 0 else None
    path = Path(a.json) if a.json else out / "summary.json"
    path.write_text(json.dumps(res, indent=2, default=float) + "\n")
    print(markdown(res))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
