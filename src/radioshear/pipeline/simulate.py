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
from ..io.integrity import sha256_file
from .executor import run_tasks
from .resume import check_telescope, prepare_run_dir, removed_if_failed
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
    _check_size(run)
    check_telescope(run.config)
    with removed_if_failed(root):
        return _simulate(run, manifest)


def _simulate(run: SimulationRun, manifest: dict) -> Dataset:
    """:func:`simulate_dataset` once ``run`` is checked: prepare ``run.out``, make the
    missing or damaged shards, then the catalogue and the complete manifest."""
    root = run.out
    old = prepare_run_dir(root, manifest, what="dataset",
                          ignore=("complete", "radioshear_version", "checksums"),
                          overwrite=run.overwrite, clear=("shards", "catalogue.fits"))
    sums = (old or {}).get("checksums") or {} if (old or {}).get("complete") else {}
    tasks = _shards_to_make(run, sums)
    if old is not None and old.get("complete") and not tasks and _catalogue_ok(root, sums):
        log.info("dataset %s is already complete", root)
        return Dataset(root)
    write_manifest(root, manifest)
    n_shards = -(-run.n // run.shard_size)
    log.info("%d of %d shards to simulate", len(tasks), n_shards)
    run_tasks(simulate_shard_task, tasks, workers=run.workers, scheduler=run.scheduler,
              progress=run.progress, total=n_shards, done=n_shards - len(tasks),
              desc="simulate", unit="shard")
    ds = Dataset(root, require_complete=False)
    cat = write_catalogue_fits(root, ds.catalogue())
    checksums = {f"shards/{ds.shard_path(k).name}": sha256_file(ds.shard_path(k))
                 for k in range(n_shards)}
    checksums["catalogue.fits"] = sha256_file(cat)
    manifest["checksums"] = checksums
    manifest["complete"] = True
    write_manifest(root, manifest)
    return Dataset(root)


def _shards_to_make(run: SimulationRun, sums: dict) -> list:
    """Tasks of the shards that are missing or fail verification (their own ``first``,
    ``count`` and completeness; the checksum a complete manifest recorded): a damaged
    shard of a complete dataset is rebuilt, with one log line."""
    tasks = []
    for k, first in enumerate(range(0, run.n, run.shard_size)):
        count = min(run.shard_size, run.n - first)
        shard = run.out / "shards" / f"shard-{k:05d}.h5"
        want = sums.get(f"shards/{shard.name}")
        if shard.exists():
            if shard_ok(shard, first, count) and (want is None or sha256_file(shard) == want):
                continue
            log.warning("dataset %s: shard %s fails verification; simulating it again",
                        run.out, shard.name)
        tasks.append((run, k, first, count))
    return tasks


def _catalogue_ok(root, sums: dict) -> bool:
    cat = root / "catalogue.fits"
    return cat.is_file() and sums.get("catalogue.fits") in (None, sha256_file(cat))


#: Sizes refused up front: a run of more sources than this cannot finish.
MAX_SOURCES = 10**9


def _check_size(run: SimulationRun) -> None:
    """Refuse, before anything is written, a dataset that cannot finish: more than
    :data:`MAX_SOURCES` sources, or an estimated size beyond the free disk space."""
    import shutil

    n_pix = run.config.imaging.image_size ** 2
    # at least: dirty (float64, N², noise: incompressible) + psf (float32, 4N²); the true
    # image is mostly zeros and compresses away
    per_source = 8 * n_pix + 4 * 4 * n_pix + (80e6 if run.store_visibilities else 0)
    estimate = run.n * per_source
    if run.n > MAX_SOURCES:
        raise ConfigError("n", run.n, f"at most {MAX_SOURCES:.0e} sources (this run would "
                          f"write about {estimate / 1e12:.3g} TB and take years)")
    parent = run.out
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    try:
        free = shutil.disk_usage(parent).free
    except OSError:
        return
    if estimate > free:
        raise ConfigError("n", run.n, f"a dataset that fits the free disk space: at least "
                          f"{estimate / 1e9:.3g} GB, "
                          f"{free / 1e9:.3g} GB free under {parent}")
