"""Sharded, resumable, worker-count-independent dataset simulation (Dask for scale-out).

Every source is simulated from its own seed (:func:`radioshear.simulate.source_seed`),
every shard is a pure function of ``(seed, configuration, shard index)`` and is written
atomically, so

* the same seed gives the same dataset whatever the number of workers;
* a killed run resumes: finished shards are checked and kept, the rest are made.

``workers = 1`` runs in this process; ``workers > 1`` starts a local Dask cluster of that
many single-threaded worker processes; ``scheduler`` connects to an existing cluster.
"""

from __future__ import annotations

import logging

from ..errors import ConfigError
from ..io.dataset import (
    Dataset,
    DatasetWriter,
    dataset_manifest,
    shard_ok,
    write_catalogue_fits,
    write_manifest,
)
from .executor import run_tasks
from .resume import prepare_run_dir
from .runs import SimulationRun

__all__ = ["SimulationRun", "simulate_dataset", "simulate_shard"]

log = logging.getLogger(__name__)


def simulate_shard(run: SimulationRun, k: int, first: int, count: int) -> int:
    """Simulate and write shard ``k`` of ``run`` (sources ``first .. first+count-1``);
    returns k."""
    from ..simulate import simulate_source

    observations, rows = [], []
    for i in range(first, first + count):
        obs, row = simulate_source(i, run.seed, run.config, path=run.path,
                                   keep_visibilities=run.store_visibilities)
        observations.append(obs)
        rows.append(row)
    DatasetWriter(run.out).write_shard(k, first, observations, rows,
                                       store_visibilities=run.store_visibilities)
    return k


def simulate_shard_task(*args):
    """Module-level indirection so tests can replace :func:`simulate_shard`."""
    return simulate_shard(*args)


def simulate_dataset(run: SimulationRun) -> Dataset:
    """Simulate (or resume) the dataset ``run`` describes.

    Parameters
    ----------
    run : SimulationRun
        Where, how many, seed, configuration, shard size, imaging path, stored
        visibilities, and execution (:class:`~radioshear.pipeline.runs.SimulationRun`).

    Returns
    -------
    Dataset

    Raises
    ------
    OutputError
        ``run.out`` holds another dataset or something else (and not ``run.overwrite``).
    """
    if not isinstance(run, SimulationRun):
        raise ConfigError("run", run, "a SimulationRun")
    root = run.out
    manifest = dataset_manifest(n=run.n, seed=run.seed, shard_size=run.shard_size,
                                config=run.config, path=run.path,
                                store_visibilities=run.store_visibilities, complete=False)
    old = prepare_run_dir(root, manifest, what="dataset",
                          ignore=("complete", "radioshear_version"), overwrite=run.overwrite,
                          clear=("shards", "catalogue.fits"))
    if old is not None and old.get("complete"):
        log.info("dataset %s is already complete", root)
        return Dataset(root)
    write_manifest(root, manifest)
    tasks = []
    for k, first in enumerate(range(0, run.n, run.shard_size)):
        count = min(run.shard_size, run.n - first)
        shard = root / "shards" / f"shard-{k:05d}.h5"
        if shard.exists() and shard_ok(shard, first, count):
            continue
        tasks.append((run, k, first, count))
    n_shards = -(-run.n // run.shard_size)
    log.info("%d of %d shards to simulate", len(tasks), n_shards)
    run_tasks(simulate_shard_task, tasks, workers=run.workers, scheduler=run.scheduler,
              progress=run.progress, total=n_shards, done=n_shards - len(tasks),
              desc="simulate", unit="shard")
    ds = Dataset(root, require_complete=False)
    write_catalogue_fits(root, ds.catalogue())
    manifest["complete"] = True
    write_manifest(root, manifest)
    return Dataset(root)
