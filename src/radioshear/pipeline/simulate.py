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

import json
import logging
import os
from pathlib import Path

from ..config import SimulationConfig
from ..errors import ConfigError, DatasetError
from ..io.dataset import FORMAT_NAME, FORMAT_VERSION, Dataset, DatasetWriter, write_catalogue_fits
from .executor import manifest_matches, run_tasks

__all__ = ["simulate_dataset", "simulate_shard"]

log = logging.getLogger(__name__)


def simulate_shard(root: str, k: int, first: int, count: int, seed: int, config: dict,
                   path: str, store_visibilities: bool) -> int:
    """Simulate and write shard ``k`` (sources ``first .. first+count-1``); returns k."""
    from ..simulate import simulate_source

    cfg = SimulationConfig.from_dict(config)
    observations, rows = [], []
    for i in range(first, first + count):
        obs, row = simulate_source(i, seed, cfg, path=path,
                                   keep_visibilities=store_visibilities)
        observations.append(obs)
        rows.append(row)
    DatasetWriter(Path(root)).write_shard(k, first, observations, rows,
                                          store_visibilities=store_visibilities)
    return k


def simulate_shard_task(*args):
    """Module-level indirection so tests can replace :func:`simulate_shard`."""
    return simulate_shard(*args)


def _manifest(n, seed, shard_size, cfg, path, store_visibilities, complete):
    from .. import __version__

    return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "n_sources": int(n),
            "seed": int(seed), "shard_size": int(shard_size), "path": path,
            "store_visibilities": bool(store_visibilities), "config": cfg.to_dict(),
            "radioshear_version": __version__, "complete": bool(complete)}


def _write_manifest(root: Path, manifest: dict) -> None:
    tmp = root / "manifest.json.partial"
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n", "utf-8")
    os.replace(tmp, root / "manifest.json")


def _shard_ok(path: Path, first: int, count: int) -> bool:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return (bool(f.attrs.get("complete", False)) and int(f.attrs["first"]) == first
                    and int(f.attrs["count"]) == count and f["dirty"].shape[0] == count)
    except (OSError, KeyError):
        return False


def simulate_dataset(out, *, n: int, seed: int, config: SimulationConfig | None = None,
                     shard_size: int = 32, workers: int = 1, scheduler: str | None = None,
                     path: str = "fast", store_visibilities: bool = False,
                     progress: bool = True, overwrite: bool = False) -> Dataset:
    """Simulate ``n`` sources into the dataset directory ``out``.

    Parameters
    ----------
    out : path
        Dataset directory (created).  If it holds a dataset made with the same
        ``n, seed, shard_size, config, path, store_visibilities``, the run resumes.
    n, seed : int
        Number of sources and master seed.
    shard_size : int
        Sources per shard file (and per task).
    workers : int
        Local worker processes (1: in this process).
    scheduler : str, optional
        Address of an existing Dask scheduler; overrides ``workers``.
    path : {"fast", "visibility"}
        Imaging path of :func:`radioshear.simulate.observe` (same images to ~1e-9).
    store_visibilities : bool
        Store raw visibilities in the shards (~80 MB per source at full size).

    Returns
    -------
    Dataset
    """
    from ..simulate import PATHS

    cfg = SimulationConfig() if config is None else config
    for name, value, ok, what in (
        ("--n", n, isinstance(n, int) and n >= 1, "an integer >= 1"),
        ("--seed", seed, isinstance(seed, int) and seed >= 0, "a non-negative integer"),
        ("--shard-size", shard_size, isinstance(shard_size, int) and shard_size >= 1,
         "an integer >= 1"),
        ("--workers", workers, isinstance(workers, int) and workers >= 1, "an integer >= 1"),
        ("--path", path, path in PATHS, f"one of {PATHS}"),
    ):
        if not ok:
            raise ConfigError(name, value, what)
    root = Path(out)
    manifest = _manifest(n, seed, shard_size, cfg, path, store_visibilities, complete=False)
    mpath = root / "manifest.json"
    if mpath.exists():
        same = manifest_matches(mpath, manifest, ignore=("complete", "radioshear_version"))
        if not same and not overwrite:
            raise DatasetError(f"dataset {root}: exists with different parameters; choose "
                               "another --out or pass --overwrite")
        if not same:
            import shutil

            shutil.rmtree(root / "shards", ignore_errors=True)
            (root / "catalogue.fits").unlink(missing_ok=True)
        elif json.loads(mpath.read_text("utf-8")).get("complete"):
            log.info("dataset %s is already complete", root)
            return Dataset(root)
    elif root.exists() and any(root.iterdir()) and not overwrite:
        raise DatasetError(f"dataset {root}: directory exists and is not a radioshear "
                           "dataset; choose another --out")
    root.mkdir(parents=True, exist_ok=True)
    _write_manifest(root, manifest)

    tasks = []
    for k, first in enumerate(range(0, n, shard_size)):
        count = min(shard_size, n - first)
        shard = root / "shards" / f"shard-{k:05d}.h5"
        if shard.exists() and _shard_ok(shard, first, count):
            continue
        tasks.append((str(root), k, first, count, seed, cfg.to_dict(), path, store_visibilities))
    n_shards = -(-n // shard_size)
    log.info("%d of %d shards to simulate", len(tasks), n_shards)
    run_tasks(simulate_shard_task, tasks, workers=workers, scheduler=scheduler,
              progress=progress, total=n_shards, done=n_shards - len(tasks), desc="simulate",
              unit="shard")
    ds = Dataset(root, require_complete=False)
    write_catalogue_fits(root, ds.catalogue())
    manifest["complete"] = True
    _write_manifest(root, manifest)
    return Dataset(root)
