"""Shear-recovery benchmark: M and C per method, throughput, parallel efficiency.

Each subcommand runs :func:`radioshear.pipeline.shear.run_shear` (resumable: rerunning a
command reuses its finished shards) and prints a Markdown block for
``benchmarks/RESULTS.md``.  The figures in RESULTS.md were made with (seed 2026)::

    # M and C with sigma_M <= 2e-3, paired-noise protocol (selection curves in OUT/*.png)
    taskset -c 1 .venv/bin/python benchmarks/bench_shear.py bias --method moments \
        --protocol paired-noise --fields 100 --per-field 200 --out runs/moments-pn
    .venv/bin/python benchmarks/bench_shear.py bias --method moments \
        --protocol paired-noise --fields 400 --per-field 50 --out runs/moments-pn-400
    .venv/bin/python benchmarks/bench_shear.py bias --method supercals \
        --protocol paired-noise --fields 160 --per-field 100 --out runs/supercals-pn
    # throughput of the image path + moments on one core, 1e5 galaxies; its shear.json is
    # also the pairs-protocol M and C of moments
    taskset -c 1 .venv/bin/python benchmarks/bench_shear.py throughput \
        --fields 100 --per-field 1000 --out runs/throughput
    # parallel efficiency, 1 worker (in process) against 2 Dask workers, same job
    .venv/bin/python benchmarks/bench_shear.py efficiency --fields 16 --per-field 250 \
        --bootstrap 200 --out runs/efficiency
    # Markdown of finished runs
    .venv/bin/python benchmarks/bench_shear.py markdown runs/moments-pn runs/supercals-pn

Everything runs single-threaded per worker (ducc0 ``nthreads=1``, scipy.fft ``workers=1``;
the BLAS/OpenMP thread variables are set to 1 below).  Timings depend on what else runs on
the machine; the script prints the load average before and after each run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

from radioshear.constants import REQUIREMENT_C, REQUIREMENT_M  # noqa: E402
from radioshear.pipeline.shear import ShearRun, run_shear  # noqa: E402


def _machine() -> str:
    return (f"{platform.node()} {platform.processor() or platform.machine()}, "
            f"{os.cpu_count()} cores, affinity {sorted(os.sched_getaffinity(0))}")


def _load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def _run(a, out, *, workers, protocol=None, method=None, fresh=False):
    out = Path(out)
    if fresh and out.exists():
        shutil.rmtree(out)
    load0 = _load()
    t = time.perf_counter()
    doc = run_shear(ShearRun(
        method=method or a.method, n_fields=a.fields, per_field=a.per_field, out=out,
        seed=a.seed, protocol=protocol or a.protocol, ring=a.ring, workers=workers,
        shard_size=a.shard_size, progress=not a.no_progress, n_boot=a.bootstrap,
        vis_path=a.vis_path, config=_config(a.config),
        method_options=json.loads(a.method_options) if a.method_options else None))
    wall = time.perf_counter() - t
    info = {"machine": _machine(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "load_before": load0, "load_after": _load(), "workers": workers, "wall_s": wall,
            "timing": doc["timing"], "n_images": doc["n_images"]}
    (out / "bench_info.json").write_text(json.dumps(info, indent=2) + "\n")
    return doc, info


def _config(spec):
    """The SimulationConfig of ``--config`` (None: the default)."""
    if spec is None:
        return None
    from radioshear.cli.args import load_config

    return load_config(spec)


def _e(v, err, scale, digits=2):
    if v is None:
        return "—"
    s = f"{v * scale:+.{digits}f}"
    return s if err is None else s + f" ± {err * scale:.{digits}f}"


def bias_markdown(doc: dict, info: dict | None = None) -> str:
    """Markdown block of one bias run (M, C with both bootstraps, curves listed)."""
    lines = [f"**{doc['method']}** (`vis_path` {doc.get('vis_path', 'full')}), protocol "
             f"`{doc['protocol']}`: {doc['n_fields']} fields × "
             f"{doc['per_field']} galaxies (ring {doc['ring']}) = {doc['n_galaxies']:,} "
             f"galaxies, {doc['n_images']:,} images, {doc['n_flagged']} flagged, "
             f"{doc['n_used']:,} galaxies used; estimator `{doc['estimator']}`, "
             f"{doc['bootstrap']} bootstrap resamples, seed {doc['seed']}.", "",
             "| | M [10⁻³] (fields) | ± (pairs) | C [10⁻⁴] (fields) | ± (pairs) |",
             "|---|---|---|---|---|"]
    for est_name in ("weighted", "mean"):
        r = doc["estimators"][est_name]
        for a in range(2):
            lines.append(
                f"| {est_name}, α={a + 1} | {_e(r['M'][a], r['M_err'][a], 1e3)} | "
                f"{_e(r['M_err_units'][a], None, 1e3).lstrip('+')} | "
                f"{_e(r['C'][a], r['C_err'][a], 1e4)} | "
                f"{_e(r['C_err_units'][a], None, 1e4).lstrip('+')} |")
    lines.append("")
    lines.append(f"SKA-Mid requirement: |M| ≤ {REQUIREMENT_M * 1e3:.1f}×10⁻³, "
                 f"|C| ≤ {REQUIREMENT_C * 1e4:.1f}×10⁻⁴.")
    lines.append("")
    lines.append("| cut | threshold | kept | M₁ [10⁻³] | M₂ [10⁻³] | C₁ [10⁻⁴] | C₂ [10⁻⁴] |")
    lines.append("|---|---|---|---|---|---|---|")
    for name, c in doc["curves"].items():
        for i, thr in enumerate(c["thresholds"]):
            lines.append(
                f"| {name} | {thr:.3g} | {100 * c['kept_fraction'][i]:.0f} % | "
                f"{_e(c['M'][0][i], c['M_err'][0][i], 1e3)} | "
                f"{_e(c['M'][1][i], c['M_err'][1][i], 1e3)} | "
                f"{_e(c['C'][0][i], c['C_err'][0][i], 1e4)} | "
                f"{_e(c['C'][1][i], c['C_err'][1][i], 1e4)} |")
    if info:
        t = info["timing"]
        lines.append("")
        lines.append(f"Wall {info['wall_s']:.0f} s with {info['workers']} worker(s) "
                     f"({t.get('shards_run', '?')} shards run in this call); load average "
                     f"{info['load_before']} → {info['load_after']}; {info['machine']}.")
    return "\n".join(lines) + "\n"


def throughput_markdown(doc: dict, info: dict) -> str:
    t = info["timing"]
    n = doc["n_images"]
    busy = t["total"]
    per = {k: 1e3 * t[k] / n for k in ("setup", "render", "image", "measure")}
    rate = n / busy
    lines = [f"Image path + `{doc['method']}`, protocol `{doc['protocol']}`, "
             f"{doc['n_fields']} fields × {doc['per_field']} = {n:,} galaxy images, "
             f"{info['workers']} worker(s) ({info['machine']}; load average "
             f"{info['load_before']} → {info['load_after']}).", "",
             "| stage | ms per image |", "|---|---|"]
    for k, v in per.items():
        lines.append(f"| {k} | {v:.2f} |")
    lines.append(f"| **total (shard wall time)** | **{1e3 * busy / n:.2f}** |")
    cpu = t.get("cpu")
    if cpu:
        lines.append(f"| **total (shard CPU time)** | **{1e3 * cpu / n:.2f}** |")
    lines.append("")
    lines.append(f"{rate:.1f} images/s per worker (wall), "
                 + (f"{n / cpu:.1f} per CPU-second; " if cpu else "")
                 + f"run wall {info['wall_s']:.0f} s ({n / info['wall_s']:.1f} images/s "
                 f"including start-up and statistics).  Measured extrapolation to 10⁶ "
                 f"images: {1e6 / rate / 3600:.2f} h per worker (wall)"
                 + (f", {1e6 / (n / cpu) / 3600:.2f} h per CPU core." if cpu else "."))
    return "\n".join(lines) + "\n"


def cmd_bias(a):
    doc, info = _run(a, a.out, workers=a.workers)
    print(bias_markdown(doc, info))


def cmd_throughput(a):
    doc, info = _run(a, a.out, workers=a.workers)
    print(throughput_markdown(doc, info))


def cmd_efficiency(a):
    out = Path(a.out)
    res = {}
    for w in (1, 2):
        doc, info = _run(a, out / f"w{w}", workers=w, fresh=True)
        res[w] = (doc, info)
    same = (out / "w1" / "shear.json").read_bytes() == (out / "w2" / "shear.json").read_bytes()
    t1, t2 = res[1][1]["wall_s"], res[2][1]["wall_s"]
    n = res[1][0]["n_images"]
    cpu1, cpu2 = (res[w][1]["timing"].get("cpu", float("nan")) for w in (1, 2))
    busy2 = res[2][1]["timing"]["total"]
    print(f"Parallel efficiency, {a.fields} fields × {a.per_field} galaxies ({n:,} images, "
          f"`{a.method}`, `{a.protocol}`): 1 worker (in process) {t1:.1f} s, 2 Dask workers "
          f"{t2:.1f} s (cluster start-up included): speed-up {t1 / t2:.2f}, efficiency "
          f"{t1 / (2 * t2):.0%}; shear.json identical: {same}.  Load average "
          f"{res[1][1]['load_before']} → {res[2][1]['load_after']}; {_machine()}.  CPU "
          f"per image {1e3 * cpu1 / n:.2f} ms (1 worker) and {1e3 * cpu2 / n:.2f} ms "
          f"(2 workers); the 2 workers were busy {busy2:.1f} worker-seconds in "
          f"{t2:.1f} s ({busy2 / t2:.2f} workers on average), and got "
          f"{cpu2 / busy2:.0%} of a core while busy (the rest went to other jobs).\n")
    for w in (1, 2):
        print(throughput_markdown(*res[w]))


def cmd_markdown(a):
    for d in a.runs:
        d = Path(d)
        doc = json.loads((d / "shear.json").read_text())
        info_p = d / "bench_info.json"
        info = json.loads(info_p.read_text()) if info_p.exists() else None
        print(bias_markdown(doc, info))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name, fn in (("bias", cmd_bias), ("throughput", cmd_throughput),
                     ("efficiency", cmd_efficiency)):
        p = sub.add_parser(name)
        p.set_defaults(fn=fn)
        p.add_argument("--method", default="moments")
        p.add_argument("--protocol", default="pairs" if name != "bias" else "paired-noise")
        p.add_argument("--fields", type=int, default=100)
        p.add_argument("--per-field", type=int, default=200)
        p.add_argument("--ring", type=int, default=2)
        p.add_argument("--seed", type=int, default=2026)
        p.add_argument("--workers", type=int, default=1)
        p.add_argument("--shard-size", type=int, default=1)
        p.add_argument("--bootstrap", type=int, default=1000)
        p.add_argument("--method-options", default=None)
        p.add_argument("--vis-path", default="auto", choices=("auto", "cells", "full"))
        p.add_argument("--config", default=None,
                       help="TOML file or preset name (e.g. narrow-e)")
        p.add_argument("--no-progress", action="store_true")
        p.add_argument("--out", required=True)
    p = sub.add_parser("markdown")
    p.set_defaults(fn=cmd_markdown)
    p.add_argument("runs", nargs="+")
    a = ap.parse_args()
    a.fn(a)


if __name__ == "__main__":
    main()
