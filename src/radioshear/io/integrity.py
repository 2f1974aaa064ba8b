"""Integrity of a dataset: file checksums, the manifest's schema, regenerated observations.

* :func:`sha256_file` is the checksum recorded in a complete dataset's manifest
  (``"checksums": {"shards/shard-00000.h5": hex, ..., "catalogue.fits": hex}``) and
  verified when a shard is first opened (:class:`radioshear.io.dataset.Dataset`).
* :func:`check_manifest` validates a manifest's keys and types, so that a hand-edited
  manifest gives one :class:`~radioshear.errors.DatasetError` naming ``manifest.json`` and
  the key, never a ``KeyError`` or ``ZeroDivisionError`` later.
* :func:`check_regenerated` compares a regenerated observation with the stored one: the
  dirty image to :data:`REGEN_RTOL` of its peak and the noise RMS to :data:`REGEN_RTOL`
  (regeneration is bit-identical, so any difference means an edited seed or
  configuration).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np

from ..errors import DatasetError

__all__ = ["sha256_file", "check_manifest", "check_regenerated", "REGEN_RTOL"]

#: Relative tolerance of :func:`check_regenerated` (float64 images agree to ~1e-16; the
#: stored PSF is float32, which the dirty image does not depend on).
REGEN_RTOL = 1e-9


def sha256_file(path) -> str:
    """The sha256 (hex) of the file ``path`` (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_manifest(manifest, root) -> None:
    """Raise :class:`DatasetError` naming ``ROOT/manifest.json`` and the key unless
    ``manifest`` is a dataset manifest of the right shape (keys and types; the
    configuration is checked by :class:`~radioshear.config.SimulationConfig`)."""
    where = f"dataset {root}: {Path(root) / 'manifest.json'}"
    if not isinstance(manifest, dict):
        raise DatasetError(f"{where}: expected a JSON object, found "
                           f"{type(manifest).__name__}")
    checks = (("n_sources", lambda v: _int(v) and v >= 1, "an integer >= 1"),
              ("seed", lambda v: _int(v) and v >= 0, "an integer >= 0"),
              ("shard_size", lambda v: _int(v) and v >= 1, "an integer >= 1"),
              ("path", lambda v: v in ("fast", "visibility"), "'fast' or 'visibility'"),
              ("store_visibilities", lambda v: isinstance(v, bool), "true or false"),
              ("config", lambda v: isinstance(v, dict), "a JSON object of sections"),
              ("complete", lambda v: isinstance(v, bool), "true or false"))
    for key, ok, expected in checks:
        if key not in manifest:
            raise DatasetError(f"{where}: key {key!r} is missing")
        if not ok(manifest[key]):
            raise DatasetError(f"{where}: {key} = {manifest[key]!r}: expected {expected}")
    sums = manifest.get("checksums")
    if sums is not None and not (isinstance(sums, dict) and all(
            isinstance(k, str) and isinstance(v, str) for k, v in sums.items())):
        raise DatasetError(f"{where}: checksums: expected an object of file names to sha256")


def check_regenerated(root, i: int, regenerated, stored_dirty, stored_noise_rms) -> None:
    """Raise :class:`DatasetError` unless the regenerated observation ``regenerated`` of
    source ``i`` has the stored dirty image ((N, N) float64, Jy/beam) and noise RMS
    (Jy/beam) to :data:`REGEN_RTOL`."""
    dirty = np.asarray(regenerated.dirty)
    stored = np.asarray(stored_dirty)
    peak = float(np.max(np.abs(stored))) if stored.size else 0.0
    diff = float(np.max(np.abs(dirty - stored))) if dirty.shape == stored.shape else math.inf
    noise_ok = math.isclose(float(regenerated.noise_rms), float(stored_noise_rms),
                            rel_tol=REGEN_RTOL, abs_tol=0.0)
    if not (diff <= REGEN_RTOL * peak and noise_ok):
        raise DatasetError(
            f"dataset {root}: source {i} regenerated from its seed differs from the stored "
            f"one (dirty image by {diff / peak if peak else math.inf:.3g} of its peak, noise "
            f"RMS {float(regenerated.noise_rms):.6g} vs {float(stored_noise_rms):.6g} Jy/beam):"
            " the seed or the configuration in manifest.json was edited")
