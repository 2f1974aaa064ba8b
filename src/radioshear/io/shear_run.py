"""The on-disk format of a shear run (``radioshear shear``): manifest, shards, results.

Layout of ``OUT``::

    OUT/manifest.json            the run's parameters (resume checks them)
    OUT/shards/shard-NNNNN.npz   per-image rows of fields [k*S, (k+1)*S) (resume state)
    OUT/shear.json               M, C, errors, selection curves
    OUT/timing.json              seconds per stage summed over shards (not reproducible)

A shard (``numpy.savez``, uncompressed) holds one array per row column (one row per galaxy
image; :data:`radioshear.pipeline.fields.ROW_COLUMNS`), ``shard_fields`` (int64, the fields it
covers), ``run_id`` (the hash of what it was made from, checked on resume) and its
timings ``t_<stage>`` (float64 scalars: ``t_setup, t_render, t_image, t_measure,
t_total`` wall seconds, ``t_cpu`` CPU seconds).  Every file is written atomically
(:mod:`radioshear.io.atomic`); on resume a shard is read in full (a bad CRC fails) and
its ``run_id`` compared.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from ..errors import DatasetError, OutputError
from .atomic import atomic_path, write_json

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "shard_path", "write_shard", "shard_ok",
           "shard_paths", "read_shards", "write_json"]

FORMAT_NAME = "radioshear-shear"
FORMAT_VERSION = 1


def _make_parent(path: Path) -> None:
    """Create ``path``'s folder; an ``OSError`` is an ``OutputError`` naming it."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{path.parent}: cannot create ({exc.strerror or exc})") from None


def shard_path(root, k: int) -> Path:
    """``root/shards/shard-{k:05d}.npz``."""
    return Path(root) / "shards" / f"shard-{k:05d}.npz"


def write_shard(path, fields, timing: dict, rows: dict, *, identity: str = "") -> Path:
    """Write one shard atomically.

    Parameters
    ----------
    path : path
        The shard file (its folder is created).
    fields : list of int
        The fields the shard covers.
    timing : dict
        ``{stage: seconds}``, stored as ``t_<stage>`` float64 scalars.
    rows : dict
        ``{column: (n_images,) array}``.
    identity : str
        What the shard is made from (a hash), stored as ``run_id`` and checked on resume.
    """
    path = Path(path)
    _make_parent(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, shard_fields=np.asarray(fields, np.int64), run_id=np.str_(identity),
                 **{f"t_{key}": np.float64(v) for key, v in timing.items()}, **rows)
    return path


def shard_ok(path, fields, n_rows: int, *, identity: str | None = None) -> bool:
    """Whether ``path`` is a complete shard of ``fields`` with ``n_rows`` rows, made from
    ``identity`` (when given): every array is read in full, so a bad CRC or a truncated
    member fails."""
    try:
        with np.load(path) as z:
            arrays = {name: z[name] for name in z.files}
        if identity is not None and str(arrays.get("run_id", "")) != identity:
            return False
        return (list(arrays["shard_fields"]) == list(fields)
                and arrays["field"].shape == (n_rows,)
                and all(a.shape[:1] == (n_rows,) for name, a in arrays.items()
                        if name not in ("shard_fields", "run_id") and not name.startswith("t_")))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return False


def shard_paths(root) -> list[Path]:
    """Every shard under ``root/shards``, sorted."""
    return sorted((Path(root) / "shards").glob("shard-*.npz"))


def read_shards(paths, columns) -> tuple[list[dict], dict]:
    """The rows of each shard in ``paths`` and their timings summed over shards.

    Returns
    -------
    parts : list of dict
        ``{column: array}`` per shard, for ``columns``.
    timing : dict
        ``{stage: seconds}`` summed over the shards.

    Raises
    ------
    DatasetError
        A shard is missing, truncated or lacks a column.
    """
    parts, timing = [], {}
    for p in paths:
        try:
            with np.load(p) as z:
                parts.append({c: z[c] for c in columns})
                for key in z.files:
                    if key.startswith("t_"):
                        timing[key[2:]] = timing.get(key[2:], 0.0) + float(z[key])
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise DatasetError(f"shear run shard {p}: unreadable ({exc})") from None
    return parts, timing
