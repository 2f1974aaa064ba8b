"""Run independent tasks in this process or on Dask, with one progress bar.

Tasks are pure functions of their arguments that write their own output atomically, so
the order they finish in never matters and a killed run can be resumed by skipping the
tasks whose output exists.
"""

from __future__ import annotations

__all__ = ["run_tasks"]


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
                results.append(fn(*t))
                bar.update()
            return results
        from distributed import Client, LocalCluster, as_completed

        cluster = None
        if scheduler is not None:
            client = Client(scheduler)
        else:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        try:
            futures = [client.submit(fn, *t, pure=False) for t in tasks]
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
    finally:
        bar.close()
