"""Cluster mode: a real ``dask scheduler`` and two ``dask worker`` processes on this machine,
and the automatic shard size (:mod:`radioshear.pipeline.executor`).

The cluster tests start the processes with the venv's ``dask`` command (skipped with the
reason when it is absent), wait until both workers are connected, run a tiny shear run
through the library (``scheduler=``) and through the command line (``--scheduler``), and
compare ``shear.json`` byte for byte with the in-process run.  The processes are always
stopped, whatever the test does.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

import radioshear
from radioshear.errors import ConfigError
from radioshear.pipeline import executor
from radioshear.pipeline.shear import ShearRun, run_shear

DASK = Path(sys.executable).parent / "dask"
needs_dask_cli = pytest.mark.skipif(
    not (DASK.is_file() and os.access(DASK, os.X_OK)),
    reason=f"the cluster test starts `dask scheduler` and `dask worker` from {DASK}, which "
           "is not there (install distributed into this environment)")

#: Seconds the scheduler and both workers get to start and connect.
START_TIMEOUT = 60.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env() -> dict:
    """The environment of the cluster processes: :data:`executor.WORKER_DASK_ENV`, and
    this radioshear first on the path (the workers import the code under test)."""
    src = str(Path(radioshear.__file__).resolve().parents[1])
    env = {**os.environ, **executor.WORKER_DASK_ENV}
    env["PYTHONPATH"] = os.pathsep.join([src, *filter(None, [env.get("PYTHONPATH")])])
    return env


def _stop(procs) -> None:
    """Stop every process of ``procs`` (and the processes each one started: its own
    process group): SIGTERM, then SIGKILL after 10 s."""
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + 10.0
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=10.0)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """``(address, processes)`` of a scheduler and two single-threaded workers."""
    from distributed import Client

    log_dir = tmp_path_factory.mktemp("dask-cluster")
    addr = f"tcp://127.0.0.1:{_free_port()}"
    procs = []

    def start(name, *args):
        log = open(log_dir / f"{name}.log", "wb")  # the child keeps its own descriptor
        procs.append(subprocess.Popen([str(DASK), *args], stdout=log, stderr=subprocess.STDOUT,
                                      env=_env(), cwd=log_dir, start_new_session=True))
        log.close()

    try:
        start("scheduler", "scheduler", "--host", "127.0.0.1", "--port", addr.rsplit(":", 1)[1],
              "--no-dashboard")
        for i in range(2):
            start(f"worker{i}", "worker", addr, "--nthreads", "1", "--nworkers", "1",
                  "--name", f"w{i}", "--no-dashboard", "--local-directory", str(log_dir))
        with Client(addr, timeout=START_TIMEOUT) as client:
            client.wait_for_workers(2, timeout=START_TIMEOUT)
            assert sum(client.nthreads().values()) == 2
        yield addr, procs
    except Exception as exc:
        logs = "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-2000:]}"
                         for p in sorted(log_dir.glob("*.log")))
        raise RuntimeError(f"the Dask cluster did not start ({exc}); its logs:\n{logs}") \
            from exc
    finally:
        _stop(procs)


def _run(out, tiny_cfg, **kw):
    args = dict(method="moments", n_fields=4, per_field=4, seed=11, config=tiny_cfg,
                progress=False, n_boot=20, plots=False)
    args.update(kw)
    return run_shear(ShearRun(out=out, **args))


@pytest.fixture(scope="module")
def reference(tmp_path_factory, tiny_cfg) -> bytes:
    """shear.json of the tiny run in this process."""
    out = tmp_path_factory.mktemp("ref") / "w1"
    _run(out, tiny_cfg, workers=1)
    return (out / "shear.json").read_bytes()


@needs_dask_cli
def test_library_on_a_real_scheduler(cluster, reference, tmp_path, tiny_cfg):
    addr, procs = cluster
    with executor.traced() as traces:
        doc = _run(tmp_path / "lib", tiny_cfg, scheduler=addr)
    assert (tmp_path / "lib" / "shear.json").read_bytes() == reference
    assert doc["timing"]["shards_run"] == 4
    (trace,) = traces
    assert trace.mode == "scheduler" and trace.workers == 2
    assert len(trace.tasks) == 4 and all(t.end_s >= t.start_s for t in trace.tasks)
    # one task per worker at a time (worker-saturation 1.0 from WORKER_DASK_ENV): the first
    # two tasks go to the two idle workers
    assert len({t.worker for t in trace.tasks}) == 2
    assert all(t.worker.startswith(socket.gethostname() + ":") for t in trace.tasks)
    assert all(50e6 < v < 4e9 for v in trace.peak_rss.values())
    assert all(p.poll() is None for p in procs)  # the cluster outlives the run


@needs_dask_cli
def test_cli_on_a_real_scheduler_with_auto_shards(cluster, reference, tmp_path):
    addr, _ = cluster
    cfg = tmp_path / "tiny.toml"
    cfg.write_text("[telescope]\nduration_h = 1.0\nintegration_s = 600.0\n"
                   "hour_angle_start_h = -0.5\n[imaging]\nimage_size = 64\n")
    out = tmp_path / "cli"
    argv = [sys.executable, "-m", "radioshear", "shear", "--method", "moments", "--fields",
            "4", "--per-field", "4", "--seed", "11", "--config", str(cfg), "--out", str(out),
            "--bootstrap", "20", "--no-progress", "--scheduler", addr, "--shard-size", "auto"]
    r = subprocess.run(argv, env=_env(), capture_output=True, text=True, timeout=120,
                       check=False)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "shear.json" in r.stdout
    assert (out / "shear.json").read_bytes() == reference
    # auto: 4 fields over 2 connected workers -> 1 field per shard, recorded as a number
    assert json.loads((out / "manifest.json").read_text())["shard_size"] == 1


def test_unreachable_scheduler_is_a_config_error():
    with pytest.raises(ConfigError, match="scheduler"):
        executor.connected_workers(f"tcp://127.0.0.1:{_free_port()}", timeout=1.0)


# --- the automatic shard size --------------------------------------------------------------

@pytest.mark.parametrize("n, workers, size", [
    (1, 1, 1), (15, 1, 1), (16, 1, 1), (32, 1, 2), (100, 2, 3), (10**5, 64, 97), (5, 99, 1)])
def test_auto_shard_size_gives_each_worker_sixteen_shards(n, workers, size):
    assert executor.auto_shard_size(n, workers) == size
    if size > 1:  # the largest size with at least 16 shards per worker
        assert n // size >= 16 * workers > n // (size + 1)


@pytest.mark.parametrize("bad", [0, -2, 1.5, "4", True, None])
def test_shard_size_must_be_a_positive_integer_or_auto(bad, tiny_cfg, tmp_path):
    with pytest.raises(ConfigError, match="shard_size"):
        executor.resolve_shard_size(bad, n_items=10)
    with pytest.raises(ConfigError, match="shard_size"):
        ShearRun(out=tmp_path / "x", method="moments", n_fields=4, per_field=4,
                 config=tiny_cfg, shard_size=bad)


def test_resolve_shard_size_keeps_a_recorded_size():
    assert executor.resolve_shard_size(7, n_items=1000, workers=4) == 7
    assert executor.resolve_shard_size("auto", n_items=1000, workers=4) == 15
    assert executor.resolve_shard_size("auto", n_items=1000, workers=4, recorded=3) == 3
    assert executor.resolve_shard_size("auto", n_items=1000, workers=4, recorded="x") == 15


def test_auto_resumes_with_the_recorded_layout(tmp_path, tiny_cfg, reference):
    out = tmp_path / "run"
    _run(out, tiny_cfg, shard_size=3)  # shards of fields [0, 1, 2] and [3]
    assert (out / "shear.json").read_bytes() == reference  # shard layout changes no bit
    doc = _run(out, tiny_cfg, shard_size="auto", workers=1)
    assert doc["timing"]["shards_run"] == 0  # resumed: auto took the recorded 3
    assert json.loads((out / "manifest.json").read_text())["shard_size"] == 3
    fresh = tmp_path / "fresh"
    _run(fresh, tiny_cfg, shard_size="auto")
    assert json.loads((fresh / "manifest.json").read_text())["shard_size"] == 1
    assert (fresh / "shear.json").read_bytes() == reference


def test_cli_shard_size_auto_and_its_errors(tmp_path, capsys):
    from radioshear.cli import main

    base = ["shear", "--method", "moments", "--fields", "2", "--per-field", "4",
            "--no-progress", "--out", str(tmp_path / "o")]
    assert main([*base, "--shard-size", "many"]) == 2
    err = capsys.readouterr().err
    assert "--shard-size" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_run_tasks_traces_in_process():
    with executor.traced() as traces:
        assert executor.run_tasks(pow, [(2, 3), (3, 2)], progress=False) == [8, 9]
    (trace,) = traces
    assert trace.mode == "in-process" and trace.workers == 1 and len(trace.tasks) == 2
    assert trace.tasks[0].end_s <= trace.tasks[1].start_s <= trace.wall_s
    assert list(trace.peak_rss) == list(trace.process_cpu_s) == [executor._process_name()]
    assert executor.run_tasks(pow, [(2, 2)], progress=False) == [4]  # outside: no trace
    assert len(traces) == 1


def _worker_settings():
    import dask

    return (dask.config.get("distributed.worker.profile.enabled"),
            dask.config.get("distributed.admin.tick.interval"),
            os.environ.get("OMP_NUM_THREADS"), os.environ.get("MALLOC_TRIM_THRESHOLD_"))


def test_local_clusters_run_without_dask_periodic_overhead():
    from distributed import Client

    cluster = executor.start_local_cluster(1)
    try:
        with Client(cluster) as client:
            (settings,) = client.run(_worker_settings).values()
            saturation = client.run_on_scheduler(
                lambda dask_scheduler: dask_scheduler.WORKER_SATURATION)
    finally:
        cluster.close()
    assert settings == (False, "1s", "1", None)
    assert saturation == 1.0
    defaults = executor.start_local_cluster(1, dask_config={})  # Dask's own, for comparison
    try:
        with Client(defaults) as client:
            (settings,) = client.run(_worker_settings).values()
    finally:
        defaults.close()
    import dask

    assert settings == (dask.config.get("distributed.worker.profile.enabled"),
                        dask.config.get("distributed.admin.tick.interval"), "1", None)


def test_run_tasks_traces_local_workers():
    with executor.traced() as traces:
        assert executor.run_tasks(pow, [(2, k) for k in range(6)], workers=2,
                                  progress=False) == [2**k for k in range(6)]
    (trace,) = traces
    assert trace.mode == "local" and trace.workers == 2 and len(trace.tasks) == 6
    assert 0 < trace.startup_s <= min(t.start_s for t in trace.tasks)
    assert max(t.end_s for t in trace.tasks) <= trace.wall_s - trace.close_s + 1e-3
    assert set(trace.peak_rss) == set(trace.process_cpu_s) and len(trace.peak_rss) == 2
    assert all(t.worker != executor._process_name() for t in trace.tasks)  # not here
