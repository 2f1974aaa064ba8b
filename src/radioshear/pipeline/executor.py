"""Run independent tasks in this process or on Dask, with one progress bar.

Tasks are pure functions of their arguments that write their own output atomically, so
the order they finish in never matters and a killed run can be resumed by skipping the
tasks whose output exists.

Three modes (:func:`run_tasks`): ``workers = 1`` runs here; ``workers > 1`` starts a
local cluster of single-threaded worker processes (:func:`start_local_cluster`);
``scheduler`` uses an existing Dask cluster (``dask scheduler`` / ``dask worker``,
dask-jobqueue).  Where a two-worker run loses time against one worker, and what is done
about it, is measured in ``docs/scaleout.md``:

* the Dask machinery's own periodic work (the workers' statistical profiler, 20 ms event
  loop ticks, memory monitors) took 17 % of one core on an idle two-worker cluster;
  local clusters run with :data:`LOCAL_DASK_CONFIG` (2 %), and :data:`WORKER_DASK_ENV` is
  the same for ``dask worker`` processes started by hand or by a batch system;
* tasks are submitted in their order with decreasing priority and handed out one per
  worker thread (``worker-saturation`` 1.0: no task waits on a busy worker while another
  idles at the end of a run); callers list their largest task first;
* :func:`auto_shard_size` gives every worker :data:`SHARDS_PER_WORKER` shards, so the
  idle tail at the end of a run is a few per cent.

:func:`traced` records what a run did (start-up, each task's worker and times, this
process's CPU, each worker's peak memory) for the benchmarks.
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import logging
import numbers
import os
import time

from ..errors import ConfigError
from .threads import pinned_threads

__all__ = ["run_tasks", "local_worker_environ", "start_local_cluster", "auto_shard_size",
           "resolve_shard_size", "connected_workers", "traced", "RunTrace", "TaskTime",
           "AUTO", "SHARDS_PER_WORKER", "LOCAL_DASK_CONFIG", "WORKER_DASK_ENV"]

#: The shard size that :func:`resolve_shard_size` chooses (``--shard-size auto``).
AUTO = "auto"

#: Shards per worker of an automatic shard size.  The last shards of a run end at
#: different times; the workers that finish first idle for about half a shard each, so
#: the tail costs about 1 / (2 x SHARDS_PER_WORKER) of the run: 3 %.
SHARDS_PER_WORKER = 16

#: Dask settings of the local clusters :func:`run_tasks` starts (docs/scaleout.md has the
#: measurements): no statistical profiler in the workers (it samples every thread's stack
#: every 10 ms), event-loop health ticks every second instead of every 20 ms, system and
#: memory monitors every few seconds, no active memory manager (tasks return a shard
#: number: there is nothing to move), and at most one task per worker thread.
LOCAL_DASK_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.scheduler.active-memory-manager.start": False,
    "distributed.scheduler.worker-saturation": 1.0,
}

#: :data:`LOCAL_DASK_CONFIG` as environment variables (with one BLAS/OpenMP thread), for
#: ``dask scheduler`` and ``dask worker`` processes started outside radioshear.
WORKER_DASK_ENV = {
    "DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED": "False",
    "DASK_DISTRIBUTED__ADMIN__TICK__INTERVAL": "1s",
    "DASK_DISTRIBUTED__ADMIN__SYSTEM_MONITOR__INTERVAL": "5s",
    "DASK_DISTRIBUTED__WORKER__MEMORY__MONITOR_INTERVAL": "1s",
    "DASK_DISTRIBUTED__SCHEDULER__ACTIVE_MEMORY_MANAGER__START": "False",
    "DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION": "1.0",
    "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
}


@dataclasses.dataclass(frozen=True)
class TaskTime:
    """Where and when one task ran (seconds from the start of :func:`run_tasks`)."""

    worker: str  #: ``host:pid`` of the process that ran it
    start_s: float
    end_s: float
    cpu_s: float  #: CPU seconds of the task's process while it ran


@dataclasses.dataclass
class RunTrace:
    """What one :func:`run_tasks` call did (filled in while :func:`traced` is active).

    ``mode`` is ``"in-process"``, ``"local"`` or ``"scheduler"``; ``startup_s`` the
    seconds until tasks could be submitted (cluster start and connection); ``wall_s`` the
    whole call, ``close_s`` of which closing the client and cluster; ``main_cpu_s`` this
    process's CPU seconds in the call; ``tasks`` one :class:`TaskTime` per task, in task
    order; ``peak_rss`` the peak resident memory (bytes, ``ru_maxrss``) and
    ``process_cpu_s`` the CPU seconds since it started of every worker process (of this
    process in process), asked after the last task.
    """

    mode: str
    workers: int = 0
    startup_s: float = 0.0
    wall_s: float = 0.0
    close_s: float = 0.0
    main_cpu_s: float = 0.0
    tasks: list = dataclasses.field(default_factory=list)
    peak_rss: dict = dataclasses.field(default_factory=dict)
    process_cpu_s: dict = dataclasses.field(default_factory=dict)


_TRACES: contextvars.ContextVar = contextvars.ContextVar("radioshear_traces", default=None)


@contextlib.contextmanager
def traced():
    """Record every :func:`run_tasks` call of the block: yields a list that receives one
    :class:`RunTrace` per call."""
    traces: list = []
    token = _TRACES.set(traces)
    try:
        yield traces
    finally:
        _TRACES.reset(token)


def auto_shard_size(n_items: int, workers: int, *, per_worker: int = SHARDS_PER_WORKER) -> int:
    """Items per shard so that each of ``workers`` gets ``per_worker`` shards: the
    largest size with at least ``workers * per_worker`` shards, at least 1."""
    return max(1, int(n_items) // (max(1, int(workers)) * max(1, int(per_worker))))


def resolve_shard_size(requested, *, n_items: int, workers: int = 1,
                       scheduler: str | None = None, recorded=None) -> int:
    """The shard size of a run: ``requested`` itself, or for :data:`AUTO` the size an
    existing run recorded (``recorded``: a resumed run keeps its shard layout whatever
    its worker count now) or else :func:`auto_shard_size` for ``workers`` local workers,
    or for the workers connected to ``scheduler`` when there are more.

    Raises
    ------
    ConfigError
        ``requested`` is neither an integer >= 1 nor ``"auto"`` (named ``shard_size``).
    """
    if requested != AUTO:
        if isinstance(requested, bool) or not isinstance(requested, numbers.Integral) \
                or requested < 1:
            raise ConfigError("shard_size", requested, f"an integer >= 1 or {AUTO!r}")
        return int(requested)
    if isinstance(recorded, int) and not isinstance(recorded, bool) and recorded >= 1:
        return recorded
    n = workers if scheduler is None else max(workers, connected_workers(scheduler))
    return auto_shard_size(n_items, n)


def connected_workers(scheduler: str, *, timeout: float = 30.0) -> int:
    """Worker threads connected to the Dask scheduler at ``scheduler`` now."""
    with _quiet_distributed():
        client = _connect(scheduler, timeout=timeout)
        try:
            return int(sum(client.nthreads().values()))
        finally:
            client.close()


def _connect(scheduler: str, *, timeout: float = 30.0):
    """A ``distributed.Client`` of the scheduler at ``scheduler``.

    Raises
    ------
    ConfigError
        No scheduler answers at ``scheduler`` within ``timeout`` seconds (named
        ``scheduler``).
    """
    from distributed import Client

    try:
        return Client(scheduler, timeout=timeout)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise ConfigError("scheduler", scheduler, "the address of a running Dask scheduler "
                          f"(tcp://HOST:PORT; {type(exc).__name__}: {exc})") from None


@contextlib.contextmanager
def local_worker_environ(dask_config: dict | None = None):
    """Start local Dask workers with ``dask_config`` (default :data:`LOCAL_DASK_CONFIG`),
    one BLAS/OpenMP thread and without Dask's ``MALLOC_TRIM_THRESHOLD_=65536``.

    With that variable glibc stops adapting its mmap threshold, so every array above 128 kB
    (each galaxy's 2N x 2N FFT buffers, noise tiles) is a fresh mmap with page faults: it
    cost 26 % more CPU per galaxy image here (10.9 -> 13.7 ms, moments, the same job in one
    process with and without the variable).  Dask sets it through its config and, once a
    local cluster has started, in this process's ``os.environ`` (which later clusters
    inherit); both are undone for the workers this run starts, and restored afterwards.
    A value set to something else by the user is left alone.
    """
    import dask
    import distributed  # noqa: F401 - registers the distributed.* config

    from .threads import WORKER_ENV

    name = "MALLOC_TRIM_THRESHOLD_"
    default = dask.config.get(f"distributed.nanny.pre-spawn-environ.{name}", default=None)
    saved = os.environ.get(name)
    if saved is not None and default is not None and saved == str(default):
        del os.environ[name]
    try:
        # None unsets a variable (distributed.nanny._get_env_variables)
        # workers: one BLAS/OpenMP thread (radioshear.pipeline.threads), and Dask's own
        # INFO lines only with --verbose (the workers read their levels from the config)
        env = {f"distributed.nanny.pre-spawn-environ.{k}": v for k, v in WORKER_ENV.items()}
        quiet = {}
        if _silence_level() > logging.INFO:
            levels = dict(dask.config.get("logging", default={}) or {})
            levels.update({k: "warning" for k in (
                "distributed", "distributed.nanny", "distributed.scheduler",
                "distributed.worker", "distributed.core", "distributed.http.proxy")})
            quiet = {"logging": levels}
        with dask.config.set({f"distributed.nanny.pre-spawn-environ.{name}": None, **env,
                              **(LOCAL_DASK_CONFIG if dask_config is None else dask_config),
                              **quiet}):
            yield
    finally:
        if saved is not None:
            os.environ[name] = saved
        else:
            os.environ.pop(name, None)


def start_local_cluster(workers: int, *, dask_config: dict | None = None):
    """A ``distributed.LocalCluster`` of ``workers`` single-threaded worker processes,
    started under :func:`local_worker_environ` with ``dask_config`` (default
    :data:`LOCAL_DASK_CONFIG`; ``{}``: Dask's defaults, for comparison); close it when
    done."""
    from distributed import LocalCluster

    # ":0": the scheduler's HTTP server on a free port, so that two local clusters on one
    # machine never collide on 8787
    with local_worker_environ(dask_config):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            dashboard_address=":0", silence_logs=_silence_level())


def run_tasks(fn, tasks, *, workers: int = 1, scheduler: str | None = None,
              progress: bool = True, total: int | None = None, done: int = 0,
              desc: str = "tasks", unit: str = "task"):
    """Call ``fn(*args)`` for every ``args`` in ``tasks``; return the results in order.

    ``workers = 1`` without ``scheduler`` runs here; otherwise a local Dask cluster of
    ``workers`` single-threaded processes (:func:`start_local_cluster`), or the cluster
    at ``scheduler``.  Tasks start in their order (list the largest first); each runs
    with one BLAS/OpenMP thread.  Inside :func:`traced` the call is recorded.
    """
    from tqdm import tqdm

    tasks = list(tasks)
    mode = "in-process" if scheduler is None and workers == 1 else \
        "local" if scheduler is None else "scheduler"
    trace = RunTrace(mode=mode)
    t0, c0 = time.perf_counter(), time.process_time()
    bar = tqdm(total=len(tasks) + done if total is None else total, initial=done, unit=unit,
               disable=not progress, desc=desc, dynamic_ncols=True)
    try:
        if mode == "in-process":
            return _run_here(fn, tasks, bar, trace, t0)
        return _run_dask(fn, tasks, workers, scheduler, bar, trace, t0)
    finally:
        bar.close()
        trace.wall_s = time.perf_counter() - t0
        trace.main_cpu_s = time.process_time() - c0
        traces = _TRACES.get()
        if traces is not None:
            traces.append(trace)


def _run_here(fn, tasks, bar, trace: RunTrace, t0: float) -> list:
    """The in-process mode of :func:`run_tasks`."""
    trace.workers = 1
    results = []
    for t in tasks:
        value, timing = _timed_call(fn, *t)
        results.append(value)
        trace.tasks.append(_task_time(timing, t0))
        bar.update()
    trace.peak_rss, trace.process_cpu_s = _split({_process_name(): _usage()})
    return results


def _run_dask(fn, tasks, workers, scheduler, bar, trace: RunTrace, t0: float) -> list:
    """The Dask modes of :func:`run_tasks`: a local cluster, or the one at ``scheduler``."""
    from distributed import Client, as_completed

    with _quiet_distributed():
        cluster = None
        if scheduler is not None:
            client = _connect(scheduler)
        else:
            cluster = start_local_cluster(workers)
            client = Client(cluster)
        try:
            trace.startup_s = time.perf_counter() - t0
            # the first task first: the scheduler hands tasks out by priority
            futures = [client.submit(_timed_call, fn, *t, pure=False, priority=-i)
                       for i, t in enumerate(tasks)]
            index = {f.key: i for i, f in enumerate(futures)}
            results, times = [None] * len(futures), [None] * len(futures)
            for fut in as_completed(futures):
                i = index[fut.key]
                results[i], timing = fut.result()
                times[i] = _task_time(timing, t0)
                bar.update()
            trace.tasks = times
            trace.peak_rss, trace.process_cpu_s = _split(client.run(_usage))
            trace.workers = len(trace.peak_rss)
            return results
        finally:
            t_close = time.perf_counter()
            client.close()
            if cluster is not None:
                cluster.close()
            trace.close_s = time.perf_counter() - t_close


@contextlib.contextmanager
def _quiet_distributed():
    """The ``distributed`` logger at :func:`_silence_level` or above in the block."""
    dlog = logging.getLogger("distributed")
    saved_level = dlog.level
    dlog.setLevel(max(saved_level, _silence_level()))
    try:
        yield
    finally:
        dlog.setLevel(saved_level)


def _silence_level() -> int:
    """Dask's log level for a local cluster: INFO only when this process logs INFO (the
    root logger's level: importing ``distributed`` resets its own logger to INFO)."""
    return logging.INFO if logging.getLogger().getEffectiveLevel() <= logging.INFO \
        else logging.WARNING


def _timed_call(fn, *args):
    """``(fn(*args), (process, wall start, wall end, CPU seconds))`` with one BLAS/OpenMP
    thread (:func:`pinned_threads`); wall times are ``time.time()`` (one clock for every
    process on a machine)."""
    start, cpu = time.time(), time.process_time()
    with pinned_threads(1):
        value = fn(*args)
    return value, (_process_name(), start, time.time(), time.process_time() - cpu)


def _task_time(timing, t0: float) -> TaskTime:
    """A :class:`TaskTime` from :func:`_timed_call`'s timing, relative to ``t0``
    (``time.perf_counter`` of this process)."""
    name, start, end, cpu = timing
    offset = time.time() - time.perf_counter() + t0  # t0 on the time.time() clock
    return TaskTime(worker=name, start_s=start - offset, end_s=end - offset, cpu_s=cpu)


def _process_name() -> str:
    import socket

    return f"{socket.gethostname()}:{os.getpid()}"


def _usage() -> tuple[int, float]:
    """This process's peak resident memory in bytes (``ru_maxrss``, KiB on Linux) and its
    CPU seconds so far."""
    import resource
    import sys

    use = resource.getrusage(resource.RUSAGE_SELF)
    peak = use.ru_maxrss if sys.platform == "darwin" else use.ru_maxrss * 1024
    return int(peak), float(use.ru_utime + use.ru_stime)


def _split(usage: dict) -> tuple[dict, dict]:
    """``{process: (rss, cpu)}`` as ``({process: rss}, {process: cpu})``."""
    return ({k: v[0] for k, v in usage.items()}, {k: v[1] for k, v in usage.items()})
