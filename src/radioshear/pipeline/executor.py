"""Run independent tasks in this process or on Dask, with one progress bar.

Tasks are pure functions of their arguments that write their own output atomically, so
the order they finish in never matters and a killed run can be resumed by skipping the
tasks whose output exists.
"""

from __future__ import annotations

import contextlib
import logging
import os

from .threads import pinned_threads

__all__ = ["run_tasks", "local_worker_environ"]


@contextlib.contextmanager
def local_worker_environ():
    """Start local Dask workers without Dask's ``MALLOC_TRIM_THRESHOLD_=65536``.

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
                              **quiet}):
            yield
    finally:
        if saved is not None:
            os.environ[name] = saved
        else:
            os.environ.pop(name, None)


def run_tasks(fn, tasks, *, workers: int = 1, scheduler: str | None = None,
              progress: bool = True, total: int | None = None, done: int = 0,
              desc: str = "tasks", unit: str = "task"):
    """Call ``fn(*args)`` for every ``args`` in ``tasks``; return the results in order.

    ``workers = 1`` without ``scheduler`` runs here; otherwise a local Dask cluster of
    ``workers`` single-threaded processes, or the cluster at ``scheduler``.
    """
    from tqdm import tqdm

    tasks = list(tasks)
    bar = tqdm(total=len(tasks) + done if total is None else total, initial=done, unit=unit,
               disable=not progress, desc=desc, dynamic_ncols=True)
    try:
        if scheduler is None and workers == 1:
            results = []
            for t in tasks:
                results.append(_pinned_call(fn, *t))
                bar.update()
            return results
        from distributed import Client, LocalCluster, as_completed

        dlog = logging.getLogger("distributed")
        saved_level = dlog.level
        dlog.setLevel(max(saved_level, _silence_level()))
        cluster = None
        if scheduler is not None:
            client = Client(scheduler)
        else:
            # ":0": the scheduler's HTTP server on a free port, so that two local
            # clusters on one machine never collide on 8787
            with local_worker_environ():
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                       processes=True, dashboard_address=":0",
                                       silence_logs=_silence_level())
            client = Client(cluster)
        try:
            futures = [client.submit(_pinned_call, fn, *t, pure=False) for t in tasks]
            index = {f.key: i for i, f in enumerate(futures)}
            results = [None] * len(futures)
            for fut in as_completed(futures):
                results[index[fut.key]] = fut.result()
                bar.update()
            return results
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
            dlog.setLevel(saved_level)
    finally:
        bar.close()


def _silence_level() -> int:
    """Dask's log level for a local cluster: INFO only when this process logs INFO (the
    root logger's level: importing ``distributed`` resets its own logger to INFO)."""
    return logging.INFO if logging.getLogger().getEffectiveLevel() <= logging.INFO \
        else logging.WARNING


def _pinned_call(fn, *args):
    """``fn(*args)`` with one BLAS/OpenMP thread (:func:`pinned_threads`)."""
    with pinned_threads(1):
        return fn(*args)
