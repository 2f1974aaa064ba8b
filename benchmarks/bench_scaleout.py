"""Scale-out benchmark: one shear job in process, on 2 local Dask workers, on a scheduler.

``run`` runs the same :class:`~radioshear.pipeline.runs.ShearRun` with 1 worker (in this
process), with 2 local Dask workers and, with ``--scheduler ADDR``, on that cluster, each
in a fresh directory under ``--out``; it prints a Markdown block for
``benchmarks/RESULTS.md``: wall times, the efficiency t1 / (2 t2), cluster start-up, where
the two-worker run lost time against one worker (:mod:`radioshear.pipeline.executor`'s
trace), each worker's peak memory, the bytes written per galaxy, and whether shear.json
is byte-identical.  ``overhead`` measures the CPU an idle local cluster burns, Dask's
defaults against :data:`radioshear.pipeline.executor.LOCAL_DASK_CONFIG`.

Examples (docs/scaleout.md has the figures)::

    nice -n 5 .venv/bin/python benchmarks/bench_scaleout.py run --method moments \\
        --fields 16 --per-field 100 --out runs/scaleout-short
    .venv/bin/python benchmarks/bench_scaleout.py run --method lensfit \\
        --method-options '{"...": ...}' --fields 64 --per-field 200 --shard-size auto \\
        --out runs/scaleout-lensfit          # >= 5 minutes on one worker
    .venv/bin/python benchmarks/bench_scaleout.py overhead --seconds 20

Before the timed runs, one field of the job runs untimed in a child process
(``--no-warm`` skips it): numba compiles lensfit's kernels once per machine into its
on-disk cache (≈ 10 s CPU on the tiny configuration, 09:32 UTC), and without the warm-up
the in-process run, which comes first, would pay that alone.

Options that are ShearRun fields but not flags here pass through as ``--name VALUE``
(``--shear-max 0.05``; a value is read as JSON when it parses, else as a string).
Everything runs single-threaded per worker (the BLAS/OpenMP thread variables are set to 1
below).  Timings depend on what else runs on the machine: the load average before and
after each run is printed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import shutil
import statistics
import sys
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

from radioshear.pipeline import executor  # noqa: E402
from radioshear.pipeline.shear import ShearRun, run_shear  # noqa: E402

MB = 1024 * 1024


def _machine() -> str:
    return (f"{platform.node()} {platform.processor() or platform.machine()}, "
            f"{os.cpu_count()} cores, Python {platform.python_version()}")


def _load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def _dir_bytes(root: Path) -> tuple[int, int]:
    """(bytes of every file under ``root``, bytes of its shards)."""
    total = shards = 0
    for p in root.rglob("*"):
        if p.is_file():
            n = p.stat().st_size
            total += n
            shards += n if p.parent.name == "shards" else 0
    return total, shards


def _shear_run(a, extra: dict, out: Path, **kw) -> ShearRun:
    """The benchmark's job (``kw`` overrides fields), in the fresh directory ``out``."""
    from radioshear.config import load_config

    if out.exists():
        shutil.rmtree(out)
    args = dict(method=a.method, method_options=a.method_options, n_fields=a.fields,
                per_field=a.per_field, out=out, seed=a.seed, protocol=a.protocol,
                ring=a.ring, shard_size=a.shard_size, n_boot=a.bootstrap,
                config=load_config(a.config), progress=not a.no_progress, **extra)
    return ShearRun(**{**args, **kw})


def _warm(a, extra: dict) -> None:
    """One field of the job in a child process, untimed: fills the on-disk caches (numba's
    compiled kernels, the page cache) so that the first timed run does not pay for them
    alone."""
    import pickle
    import subprocess

    run = _shear_run(a, extra, Path(a.out) / "warm", n_fields=1, workers=1, progress=False)
    path = Path(a.out) / "warm.pickle"
    path.write_bytes(pickle.dumps(run))
    code = ("import pickle, sys; from radioshear.pipeline.shear import run_shear; "
            "run_shear(pickle.loads(open(sys.argv[1], 'rb').read()))")
    subprocess.run([sys.executable, "-c", code, str(path)], check=True)


def _one(a, extra: dict, name: str, **execution) -> dict:
    """Run the job once in ``a.out / name`` (fresh) and return what it measured."""
    out = Path(a.out) / name
    run = _shear_run(a, extra, out, **execution)
    load0 = _load()
    with executor.traced() as traces:
        t0, c0 = time.perf_counter(), time.process_time()
        doc = run_shear(run)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    (trace,) = traces
    if trace.mode == "local":  # worker processes started in this run: all their CPU
        cpu += sum(trace.process_cpu_s.values())
    elif trace.mode == "scheduler":  # long-lived workers: their CPU is not this run's
        cpu = float("nan")
    total, shards = _dir_bytes(out)
    manifest = json.loads((out / "manifest.json").read_text())
    return {"name": name, "wall_s": wall, "cpu_s": cpu, "trace": trace,
            "n_galaxies": doc["n_galaxies"], "n_images": doc["n_images"], "bytes": total,
            "shard_bytes": shards,
            "shard_size": manifest["shard_size"], "load": (load0, _load()), "out": out}


def decompose(r1: dict, r2: dict) -> dict:
    """Where ``2 t2 - t1`` goes (worker-seconds), ``r1`` in process, ``r2`` on workers.

    ``2 t2 - t1 = serial + startup + close + idle (head, gaps, tail, other) + slowdown +
    inline``, each term in worker-seconds (divide by ``2 t2`` for its share of the loss):
    ``serial`` is run_shear's own work outside the tasks (set-up, statistics, figures; a
    serial part both runs have, which two workers pay twice), ``startup`` and ``close``
    the cluster's, ``idle`` the workers' time without a task between start-up and the end
    of the last task, ``slowdown`` the extra task time on the workers (busy2 - busy1:
    worker imports, two processes sharing the machine), ``inline`` the in-process loop's
    own overhead (busy1 - R1, <= 0).
    """
    t1, t2, tr1, tr2 = r1["wall_s"], r2["wall_s"], r1["trace"], r2["trace"]
    w = max(1, tr2.workers)
    busy1 = sum(t.end_s - t.start_s for t in tr1.tasks)
    busy2 = sum(t.end_s - t.start_s for t in tr2.tasks)
    end = max((t.end_s for t in tr2.tasks), default=tr2.startup_s)
    by_worker: dict = {}
    for t in tr2.tasks:
        by_worker.setdefault(t.worker, []).append(t)
    head = gaps = tail = 0.0
    for ts in by_worker.values():
        ts.sort(key=lambda t: t.start_s)
        head += ts[0].start_s - tr2.startup_s
        gaps += sum(b.start_s - a.end_s for a, b in zip(ts, ts[1:], strict=False))
        tail += end - ts[-1].end_s
    tail += (w - len(by_worker)) * (end - tr2.startup_s)  # workers that got no task
    compute = tr2.wall_s - tr2.startup_s - tr2.close_s
    other = w * compute - busy2 - head - gaps - tail
    terms = {"serial": w * (t2 - tr2.wall_s) - (t1 - tr1.wall_s),
             "startup": w * tr2.startup_s, "close": w * tr2.close_s,
             "idle_head": head, "idle_gaps": gaps, "idle_tail": tail, "idle_other": other,
             "slowdown": busy2 - busy1, "inline": busy1 - tr1.wall_s}
    return terms


def _first_and_rest(trace) -> tuple[float, float, float, float]:
    """Mean wall and CPU seconds of each worker's first task and of the other tasks."""
    by_worker: dict = {}
    for t in trace.tasks:
        by_worker.setdefault(t.worker, []).append(t)
    first, rest = [], []
    for ts in by_worker.values():
        ts.sort(key=lambda t: t.start_s)
        first.append(ts[0])
        rest.extend(ts[1:])

    def mean(xs, f):
        return statistics.fmean(f(t) for t in xs) if xs else float("nan")

    return (mean(first, lambda t: t.end_s - t.start_s), mean(first, lambda t: t.cpu_s),
            mean(rest, lambda t: t.end_s - t.start_s), mean(rest, lambda t: t.cpu_s))


def markdown(a, results: list, same: dict) -> str:
    """The Markdown block of one ``run`` (``results[0]`` in process)."""
    r1 = results[0]
    t1, n, ng = r1["wall_s"], r1["n_images"], r1["n_galaxies"]
    lines = [f"Scale-out, `{a.method}` (`{a.protocol}`), {a.fields} fields × {a.per_field} "
             f"galaxies = {ng:,} galaxies, {n:,} images, shard size {r1['shard_size']} "
             f"({-(-a.fields // r1['shard_size'])} shards); {_machine()}; "
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.", "",
             f"`{' '.join([Path(sys.executable).name, *sys.argv])}`", "",
             "| run | wall s | efficiency | start-up s | close s | serial s | busy "
             "worker-s | CPU s (tasks) | main CPU s | workers' other CPU s | all CPU s (CPU "
             "efficiency) | peak RSS per worker (MB) | load before → after |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        tr = r["trace"]
        w = max(1, tr.workers)
        eff = t1 / (w * r["wall_s"])
        busy = sum(t.end_s - t.start_s for t in tr.tasks)
        cpu = sum(t.cpu_s for t in tr.tasks)
        rss = ", ".join(f"{v / MB:.0f}" for v in sorted(tr.peak_rss.values()))
        other = sum(tr.process_cpu_s.values()) - cpu if tr.mode == "local" else 0.0
        lines.append(f"| {r['name']} ({tr.mode}, {w} worker{'s' if w > 1 else ''}) | "
                     f"{r['wall_s']:.1f} | {eff:.1%} | {tr.startup_s:.2f} | {tr.close_s:.2f}"
                     f" | {r['wall_s'] - tr.wall_s:.1f} | {busy:.1f} | {cpu:.1f} | "
                     f"{tr.main_cpu_s:.1f} | {other:.1f} | {r['cpu_s']:.1f} "
                     f"({r1['cpu_s'] / r['cpu_s']:.1%}) | {rss} | "
                     f"{r['load'][0]} → {r['load'][1]} |")
    lines.append("")
    lines.append("Efficiency t1 / (w tw); serial: run_shear outside the tasks (set-up, "
                 "statistics, figures); main CPU: this process while the tasks ran; workers' "
                 "other CPU: worker processes outside tasks (start-up, imports of Dask, "
                 "Dask's own work); all CPU: everything, CPU efficiency = all CPU of w1 / "
                 "of this run (robust to other jobs' load, blind to idle time).")
    lines.append("")
    for r in results[1:]:
        d = decompose(r1, r)
        w = max(1, r["trace"].workers)
        whole = w * r["wall_s"]
        parts = ", ".join(f"{k} {v:.1f} ({v / whole:.1%})" for k, v in d.items())
        f_w, f_c, o_w, o_c = _first_and_rest(r["trace"])
        g_w, g_c, h_w, h_c = _first_and_rest(r1["trace"])
        lines.append(f"Loss of `{r['name']}` against one worker, {w} t{w} − t1 = "
                     f"{whole - t1:.1f} worker-s of {whole:.1f} ({1 - t1 / whole:.1%}): "
                     f"{parts}.  Task wall / CPU s: first "
                     f"task per worker {f_w:.2f} / {f_c:.2f}, others {o_w:.2f} / {o_c:.2f} "
                     f"(in process: {g_w:.2f} / {g_c:.2f}, {h_w:.2f} / {h_c:.2f}); "
                     f"shear.json identical to in process: {same[r['name']]}.")
        lines.append("")
    lines.append(f"Output per galaxy: {r1['bytes'] / ng:.0f} bytes written in all "
                 f"({r1['shard_bytes'] / ng:.0f} in shards, read back once by the "
                 f"statistics; {r1['bytes'] / 1e6:.2f} MB for the run); no input is read "
                 "(fields are simulated).")
    return "\n".join(lines) + "\n"


def _extra_options(rest: list) -> dict:
    """``--name VALUE`` pairs of ShearRun fields not given by this script's flags."""
    fields = {f.name for f in dataclasses.fields(ShearRun)}
    own = {"out", "method", "method_options", "n_fields", "per_field", "seed", "protocol",
           "ring", "shard_size", "n_boot", "config", "progress", "workers", "scheduler"}
    extra, i = {}, 0
    while i < len(rest):
        key = rest[i]
        name = key[2:].replace("-", "_") if key.startswith("--") else None
        if name is None or name not in fields - own or i + 1 >= len(rest):
            raise SystemExit(f"bench_scaleout: unknown or incomplete option {key!r} "
                             f"(ShearRun fields: {', '.join(sorted(fields - own))})")
        try:
            extra[name] = json.loads(rest[i + 1])
        except ValueError:
            extra[name] = rest[i + 1]
        i += 2
    return extra


def cmd_run(a, rest) -> None:
    extra = _extra_options(rest)
    Path(a.out).mkdir(parents=True, exist_ok=True)
    if not a.no_warm:
        _warm(a, extra)
    results = [_one(a, extra, "w1", workers=1)]
    results.append(_one(a, extra, f"w{a.workers}", workers=a.workers))
    if a.compare_defaults:  # the same local run with Dask's own settings (as before)
        saved = executor.LOCAL_DASK_CONFIG
        executor.LOCAL_DASK_CONFIG = {}
        try:
            results.append(_one(a, extra, f"w{a.workers}-dask-defaults", workers=a.workers))
        finally:
            executor.LOCAL_DASK_CONFIG = saved
    if a.scheduler:
        results.append(_one(a, extra, "scheduler", scheduler=a.scheduler))
    ref = (results[0]["out"] / "shear.json").read_bytes()
    same = {r["name"]: (r["out"] / "shear.json").read_bytes() == ref for r in results}
    text = markdown(a, results, same)
    print(text)
    (Path(a.out) / "scaleout.md").write_text(text)


def _idle_cpu(cluster, seconds: float) -> tuple[float, list]:
    """Percent of a core this process and each worker process use in ``seconds``."""
    import psutil

    me = psutil.Process()
    kids = [p for p in me.children(recursive=True) if "python" in p.name().lower()]
    time.sleep(2.0)  # past the start-up
    c0, k0 = me.cpu_times(), [k.cpu_times() for k in kids]
    time.sleep(seconds)
    c1, k1 = me.cpu_times(), [k.cpu_times() for k in kids]

    def pct(x, y):
        return 100 * (y.user + y.system - x.user - x.system) / seconds

    return pct(c0, c1), [pct(x, y) for x, y in zip(k0, k1, strict=True) if pct(x, y) > 0.05]


def cmd_overhead(a, rest) -> None:
    if rest:
        raise SystemExit(f"bench_scaleout overhead: unknown options {rest}")
    from distributed import Client

    rows = []
    for name, config in (("Dask defaults", {}), ("LOCAL_DASK_CONFIG", None)):
        t0 = time.perf_counter()
        cluster = executor.start_local_cluster(a.workers, dask_config=config)
        client = Client(cluster)
        start = time.perf_counter() - t0
        main, kids = _idle_cpu(cluster, a.seconds)
        client.close()
        cluster.close()
        rows.append(f"| {name} | {start:.2f} | {main:.2f} | "
                    f"{', '.join(f'{k:.2f}' for k in kids)} | {main + sum(kids):.2f} |")
    print(f"Idle local cluster of {a.workers} workers, CPU over {a.seconds:.0f} s "
          f"(% of one core); {_machine()}; load {_load()}; "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.\n")
    print("| configuration | start-up s | main process | each worker | all |")
    print("|---|---|---|---|---|")
    print("\n".join(rows))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("run", help="the same shear job in process and on Dask workers")
    p.set_defaults(fn=cmd_run)
    p.add_argument("--method", default="moments")
    p.add_argument("--method-options", type=json.loads, default=None)
    p.add_argument("--protocol", default="pairs")
    p.add_argument("--fields", type=int, default=16)
    p.add_argument("--per-field", type=int, default=100)
    p.add_argument("--ring", type=int, default=2)
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--shard-size", type=lambda s: s if s == "auto" else int(s), default=1)
    p.add_argument("--bootstrap", type=int, default=200)
    p.add_argument("--config", default=None, help="TOML simulation configuration")
    p.add_argument("--workers", type=int, default=2, help="local Dask workers (2)")
    p.add_argument("--scheduler", default=None, help="also run on this Dask scheduler")
    p.add_argument("--compare-defaults", action="store_true",
                   help="also run the local workers with Dask's default settings")
    p.add_argument("--no-warm", action="store_true",
                   help="skip the untimed one-field run in a child process that fills "
                        "numba's on-disk cache first")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--out", required=True)
    q = sub.add_parser("overhead", help="CPU of an idle local cluster")
    q.set_defaults(fn=cmd_overhead)
    q.add_argument("--workers", type=int, default=2)
    q.add_argument("--seconds", type=float, default=20.0)
    a, rest = ap.parse_known_args(argv)
    a.fn(a, rest)


if __name__ == "__main__":
    main()
