"""Sharded HDF5 datasets of simulated sources.

Layout of a dataset directory::

    DIR/manifest.json            what made it: n, seed, shard size, configuration, version
    DIR/shards/shard-00000.h5    sources [0, shard_size), one file per shard
    DIR/catalogue.fits           all catalogue rows (written when the run completes)

Each shard holds, for its ``count`` sources starting at ``first``:

==============  ===========================  ========  ==========================
dataset         shape                        dtype     units
==============  ===========================  ========  ==========================
``true``        (count, N, N)                float64   Jy / pixel
``dirty``       (count, N, N)                float64   Jy / beam
``psf``         (count, 2N, 2N)              float32   peak 1 at [N, N]
``catalogue``   (count,) structured          mixed     see :data:`CATALOGUE_DTYPE`
``vis/…``       optional raw visibilities    --        :class:`Visibilities` fields
==============  ===========================  ========  ==========================

Visibilities.  Raw visibilities are 1,853,376 complex values per source plus uvw and
weights, about 80 MB; 2,500 of them would not fit on a small disk.  By default a dataset
stores none and :meth:`Dataset.observation` *regenerates* them on demand, bit for bit, from
the source's stored seed and the stored configuration (the simulator draws everything about
a source from that seed alone).  ``store_visibilities=True`` (``simulate --visibilities``)
stores them in the shard instead, for small sets that must travel without radioshear.

Integrity.  Every file is written atomically (:mod:`radioshear.io.atomic`), and
``manifest.json`` says ``"complete": true`` only after every shard exists, so an
interrupted run never leaves anything that looks complete; re-running the same command
resumes, skipping finished shards.  A complete manifest records the sha256 of every shard
and of ``catalogue.fits`` (``"checksums"``); a shard is verified against it (and its own
``first``/``count`` against the manifest's shard size) when first opened, and a
regenerated observation against the stored dirty image and noise RMS
(:mod:`radioshear.io.integrity`).  The shard writer refuses non-finite images.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from ..errors import DatasetError, OutputError
from .atomic import atomic_path, write_json
from .integrity import check_manifest, check_regenerated, sha256_file

__all__ = ["Dataset", "DatasetWriter", "CATALOGUE_DTYPE", "FORMAT_NAME", "FORMAT_VERSION",
           "dataset_manifest", "write_manifest", "shard_ok", "write_catalogue_fits"]

FORMAT_NAME = "radioshear-dataset"
FORMAT_VERSION = 1

#: Catalogue row of one source.  flux in Jy, sizes in arcsec, angles in rad, noise_rms in
#: Jy/beam; ``seed`` regenerates the source; ``snr`` is the visibility SNR sqrt(Σ|v|²/σ²).
CATALOGUE_DTYPE = np.dtype([
    ("index", "i8"), ("seed", "u8"), ("flux_jy", "f8"), ("hlr_arcsec", "f8"),
    ("sersic_n", "f8"), ("g1", "f8"), ("g2", "f8"), ("ra_rad", "f8"), ("dec_rad", "f8"),
    ("snr", "f8"), ("noise_rms", "f8"),
])
_UNITS = {"flux_jy": "Jy", "hlr_arcsec": "arcsec", "ra_rad": "rad", "dec_rad": "rad",
          "noise_rms": "Jy/beam"}
_VIS_FIELDS = ("uvw_m", "freq_hz", "vis", "sigma", "weight", "ant1", "ant2", "time_s", "model")


def _shard_name(k: int) -> str:
    return f"shard-{k:05d}.h5"


def dataset_manifest(*, n: int, seed: int, shard_size: int, config, path: str,
                     store_visibilities: bool, complete: bool) -> dict:
    """The ``manifest.json`` document of a dataset (``config``: a SimulationConfig)."""
    from .. import __version__

    return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "n_sources": int(n),
            "seed": int(seed), "shard_size": int(shard_size), "path": path,
            "store_visibilities": bool(store_visibilities), "config": config.to_dict(),
            "radioshear_version": __version__, "complete": bool(complete)}


def write_manifest(root, manifest: dict) -> Path:
    """Write ``root/manifest.json`` atomically (sorted keys, indent 2)."""
    return write_json(Path(root) / "manifest.json", manifest)


def shard_ok(path, first: int, count: int) -> bool:
    """Whether ``path`` is a complete shard of sources ``first .. first+count-1``."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return (bool(f.attrs.get("complete", False)) and int(f.attrs["first"]) == first
                    and int(f.attrs["count"]) == count and f["dirty"].shape[0] == count)
    except (OSError, KeyError):
        return False


@dataclasses.dataclass
class DatasetWriter:
    """Writes shards of a dataset; see :func:`radioshear.pipeline.simulate_dataset`."""

    root: Path

    def write_shard(self, k: int, first: int, observations, rows, *,
                    store_visibilities: bool) -> Path:
        """Write shard ``k`` atomically (:func:`radioshear.io.atomic.atomic_path`).

        Raises
        ------
        DatasetError
            A dirty image, PSF, true image or noise RMS is not finite (nothing is written).
        OutputError
            The free disk space is less than the shard's uncompressed size, or the shard
            cannot be written (read-only, permission denied): one line naming it; nothing
            of it is left.
        """
        import h5py

        _check_finite(self.root, first, observations)
        shards = self.root / "shards"
        final = shards / _shard_name(k)
        try:
            shards.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{shards}: cannot create ({exc.strerror or exc})") from None
        cat = np.zeros(len(rows), CATALOGUE_DTYPE)
        for i, row in enumerate(rows):
            for name in CATALOGUE_DTYPE.names:
                cat[name][i] = row[name]
        # HDF5 cannot fail cleanly when the disk fills under it (a cascade of errors,
        # then a crash): refuse up front a shard that may not fit, at its uncompressed size
        _check_free_space(final, _upper_size(observations, cat, store_visibilities))
        with atomic_path(final) as tmp, h5py.File(tmp, "w", track_order=True) as f:
            _fill_shard(f, first, observations, cat, store_visibilities)
        return final


def _upper_size(observations, cat, store_visibilities: bool) -> int:
    """An upper bound of a shard's size in bytes: its arrays uncompressed, plus 1 MB."""
    n = sum(o.true_image.nbytes + o.dirty.nbytes + o.psf.size * 4 for o in observations)
    if store_visibilities:
        n += sum(getattr(o.visibilities, name).nbytes for o in observations
                 for name in _VIS_FIELDS if getattr(o.visibilities, name) is not None)
    return n + cat.nbytes + 2**20


def _check_free_space(path: Path, size: int) -> None:
    """Refuse, before writing, a file of up to ``size`` bytes that the disk may not hold."""
    import shutil

    try:
        free = shutil.disk_usage(path.parent).free
    except OSError:
        return
    if size > free:
        raise OutputError(f"{path}: not enough free space (up to {size / 1e6:.3g} MB to "
                          f"write, {free / 1e6:.3g} MB free)")


def _fill_shard(f, first: int, observations, cat, store_visibilities: bool) -> None:
    """Write one shard's content into the open HDF5 file ``f`` (module docstring)."""
    opts = dict(compression="gzip", compression_opts=1, shuffle=True, track_times=False)
    f.attrs["first"] = int(first)
    f.attrs["count"] = len(cat)
    f.create_dataset("true", data=np.stack([o.true_image for o in observations]), **opts)
    f.create_dataset("dirty", data=np.stack([o.dirty for o in observations]), **opts)
    f.create_dataset("psf", data=np.stack([o.psf for o in observations])
                     .astype(np.float32), **opts)
    f.create_dataset("catalogue", data=cat, track_times=False)
    if store_visibilities:
        g = f.create_group("vis", track_order=True)
        for i, o in enumerate(observations):
            gi = g.create_group(str(i), track_order=True)
            for name in _VIS_FIELDS:
                value = getattr(o.visibilities, name)
                if value is not None:
                    gi.create_dataset(name, data=value, track_times=False)
    f.attrs["complete"] = True


def _check_finite(root, first: int, observations) -> None:
    for i, o in enumerate(observations, start=first):
        for name, value in (("dirty image", o.dirty), ("PSF", o.psf),
                            ("true image", o.true_image), ("noise RMS", o.noise_rms)):
            if value is not None and not np.all(np.isfinite(value)):
                raise DatasetError(f"dataset {root}: source {i}: the {name} is not finite "
                                   "(the configuration's values overflow; see "
                                   "docs/simulator.md)")


class Dataset:
    """A simulated dataset on disk (read side).

    Parameters
    ----------
    root : path
        The dataset directory.
    require_complete : bool
        Raise :class:`DatasetError` if the run that made it has not finished.

    Raises
    ------
    DatasetError
        Missing directory or manifest, unknown format, incomplete run, missing or corrupt
        shard.
    """

    def __init__(self, root, *, require_complete: bool = True):
        self.root = Path(root)
        mpath = self.root / "manifest.json"
        if not self.root.is_dir():
            raise DatasetError(f"dataset {self.root}: no such directory")
        if not mpath.is_file():
            raise DatasetError(f"dataset {self.root}: no manifest.json (expected a directory "
                               "written by `radioshear simulate`)")
        try:
            self.manifest = json.loads(mpath.read_text("utf-8"))
        except (OSError, ValueError) as exc:
            raise DatasetError(f"dataset {self.root}: manifest.json is unreadable ({exc})") \
                from None
        if not isinstance(self.manifest, dict):
            check_manifest(self.manifest, self.root)
        if self.manifest.get("format") != FORMAT_NAME:
            raise DatasetError(f"dataset {self.root}: manifest format "
                               f"{self.manifest.get('format')!r}, expected {FORMAT_NAME!r}")
        if self.manifest.get("version") != FORMAT_VERSION:
            raise DatasetError(f"dataset {self.root}: format version "
                               f"{self.manifest.get('version')!r}, this radioshear reads "
                               f"{FORMAT_VERSION}")
        check_manifest(self.manifest, self.root)
        self._config = self._parse_config()
        self._verified: set[str] = set()
        if require_complete and not self.manifest.get("complete"):
            raise DatasetError(f"dataset {self.root}: incomplete (the run that wrote it did "
                               "not finish); run the same `radioshear simulate` to resume")
        self._cat = None

    # -- manifest --------------------------------------------------------------------------
    @property
    def n_sources(self) -> int:
        return int(self.manifest["n_sources"])

    @property
    def shard_size(self) -> int:
        return int(self.manifest["shard_size"])

    @property
    def seed(self) -> int:
        return int(self.manifest["seed"])

    @property
    def has_visibilities(self) -> bool:
        return bool(self.manifest.get("store_visibilities"))

    @property
    def config(self):
        """The :class:`~radioshear.config.SimulationConfig` the dataset was made with."""
        return self._config

    def _parse_config(self):
        from ..config import SimulationConfig
        from ..errors import ConfigError

        where = self.root / "manifest.json"
        try:
            return SimulationConfig.from_dict(self.manifest["config"], source=str(where))
        except ConfigError as exc:
            raise DatasetError(f"dataset {self.root}: {exc}") from None

    @property
    def checksums(self) -> dict:
        """``{file name relative to the root: sha256}`` of a complete dataset (else {})."""
        return dict(self.manifest.get("checksums") or {})

    @property
    def identity(self) -> str:
        """sha256 (hex) of what fixes every source bit for bit: the format, version, seed,
        imaging path and configuration of the manifest (not its size or shard size)."""
        import hashlib

        doc = {k: self.manifest.get(k) for k in ("format", "version", "seed", "path", "config")}
        text = json.dumps(doc, sort_keys=True, default=str)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    def rows_digest(self, indices) -> str:
        """sha256 (hex) of the catalogue rows of ``indices`` (what a result was made of)."""
        import hashlib

        return hashlib.sha256(self.catalogue()[np.asarray(indices, int)].tobytes()).hexdigest()

    def __len__(self) -> int:
        return self.n_sources

    def shard_path(self, k: int) -> Path:
        return self.root / "shards" / _shard_name(k)

    def _locate(self, i: int) -> tuple[Path, int]:
        if not 0 <= i < self.n_sources:
            raise DatasetError(f"dataset {self.root}: source {i} out of range "
                               f"[0, {self.n_sources})")
        k, j = divmod(i, self.shard_size)
        return self.shard_path(k), j

    def _missing(self, path: Path) -> DatasetError:
        return DatasetError(f"dataset {self.root}: shard {path.name} is missing (manifest.json "
                            f"says n_sources = {self.n_sources}, shard_size = "
                            f"{self.shard_size})")

    def _open(self, path: Path):
        """Open shard ``path`` (checksum verified on first use, ``first``/``count``
        checked against the manifest)."""
        import h5py

        if not path.is_file():
            raise self._missing(path)
        name = f"shards/{path.name}"
        if name not in self._verified:
            want = self.checksums.get(name)
            if want is not None and sha256_file(path) != want:
                raise DatasetError(f"dataset {self.root}: shard {path.name} is corrupt or "
                                   "truncated: it fails its checksum; rerun the `radioshear "
                                   "simulate` that made it to repair it")
        try:
            f = h5py.File(path, "r")
        except OSError as exc:
            raise DatasetError(f"dataset {self.root}: shard {path.name} is corrupt or "
                               f"truncated ({exc})") from None
        if not f.attrs.get("complete", False):
            f.close()
            raise DatasetError(f"dataset {self.root}: shard {path.name} is incomplete")
        k = int(path.stem.split("-")[-1])
        first = k * self.shard_size
        count = min(self.shard_size, self.n_sources - first)
        try:
            have = (int(f.attrs["first"]), int(f.attrs["count"]), int(f["dirty"].shape[0]))
        except (KeyError, OSError, ValueError, TypeError):
            have = None
        if have != (first, count, count):
            f.close()
            raise DatasetError(f"dataset {self.root}: shard {path.name} holds sources "
                               f"{have and (have[0], have[1])} (first, count), manifest.json "
                               f"(n_sources, shard_size) expects ({first}, {count})")
        self._verified.add(name)
        return f

    # -- data ------------------------------------------------------------------------------
    def catalogue(self) -> np.ndarray:
        """All catalogue rows, structured array of :data:`CATALOGUE_DTYPE`, shape (n,)."""
        if self._cat is None:
            n_shards = -(-self.n_sources // self.shard_size)
            parts = []
            for k in range(n_shards):
                with self._open(self.shard_path(k)) as f:
                    parts.append(self._read(f, "catalogue", k))
            self._cat = np.concatenate(parts)
        return self._cat

    def _read(self, f, name, k, index=slice(None)):
        try:
            return f[name][index]
        except (KeyError, OSError, ValueError) as exc:
            raise DatasetError(f"dataset {self.root}: shard {_shard_name(k)} has no readable "
                               f"'{name}' ({exc})") from None

    def observation(self, i: int, *, visibilities: bool = False):
        """The :class:`~radioshear.observation.Observation` of source ``i``.

        With ``visibilities=True`` the record carries the visibilities: read from the shard
        when stored, otherwise regenerated bit-identically from the source's seed.
        """
        from ..observation import Observation

        path, j = self._locate(i)
        k = i // self.shard_size
        with self._open(path) as f:
            true = self._read(f, "true", k, j)
            dirty = self._read(f, "dirty", k, j)
            psf = self._read(f, "psf", k, j).astype(np.float64)
            row = self._read(f, "catalogue", k, j)
            vis = None
            if visibilities and "vis" in f:
                vis = self._read_vis(f, j, k)
        cat = {name: row[name].item() for name in CATALOGUE_DTYPE.names}
        cfg = self.config
        if visibilities and vis is None:
            vis = self.regenerate(i).visibilities
        return Observation(source_id=i, dirty=dirty, psf=psf,
                           pixel_scale_arcsec=cfg.imaging.pixel_scale_arcsec,
                           ra_rad=cat["ra_rad"], dec_rad=cat["dec_rad"],
                           noise_rms=cat["noise_rms"], true_image=true, visibilities=vis,
                           catalogue=cat)

    def _read_vis(self, f, j, k):
        from ..observation import Visibilities

        g = f["vis"][str(j)]
        kw = {name: (g[name][()] if name in g else None) for name in _VIS_FIELDS}
        if any(kw[n] is None for n in _VIS_FIELDS if n != "model"):
            raise DatasetError(f"dataset {self.root}: shard {_shard_name(k)}: visibilities of "
                               f"entry {j} are incomplete")
        return Visibilities(**kw)

    def regenerate(self, i: int):
        """Re-simulate source ``i`` with its visibilities, from its seed (bit-identical)."""
        from ..simulate import simulate_source

        cat = self.catalogue()[i]
        obs, _ = simulate_source(i, self.seed, self.config, path=self.manifest["path"],
                                 keep_visibilities=True, seed=int(cat["seed"]))
        path, j = self._locate(i)
        with self._open(path) as f:
            dirty = self._read(f, "dirty", i // self.shard_size, j)
        check_regenerated(self.root, i, obs, dirty, cat["noise_rms"])
        return obs

    def verify(self) -> int:
        """Check the whole dataset: manifest, every shard (checksum, first/count, readable
        arrays, finite values) and ``catalogue.fits``; returns the number of files checked.

        Raises
        ------
        DatasetError
            The first problem found, naming the file.
        """
        n_shards = -(-self.n_sources // self.shard_size)
        for k in range(n_shards):
            with self._open(self.shard_path(k)) as f:
                for name in ("true", "dirty", "psf", "catalogue"):
                    a = self._read(f, name, k)
                    values = [a[c] for c in ("flux_jy", "snr", "noise_rms")] \
                        if name == "catalogue" else [a]
                    if not all(np.all(np.isfinite(v)) for v in values):
                        raise DatasetError(f"dataset {self.root}: shard "
                                           f"{_shard_name(k)}: '{name}' is not finite")
        cat = self.root / "catalogue.fits"
        want = self.checksums.get("catalogue.fits")
        if self.manifest.get("complete") and not cat.is_file():
            raise DatasetError(f"dataset {self.root}: catalogue.fits is missing")
        if want is not None and sha256_file(cat) != want:
            raise DatasetError(f"dataset {self.root}: catalogue.fits fails its checksum")
        return n_shards + 1


def write_catalogue_fits(root: Path, cat: np.ndarray) -> Path:
    """Write the consolidated catalogue as ``catalogue.fits`` with units (astropy)."""
    from astropy.table import Table

    t = Table(cat)
    for name, unit in _UNITS.items():
        t[name].unit = unit
    path = Path(root) / "catalogue.fits"
    with atomic_path(path) as tmp:
        t.write(tmp, format="fits", overwrite=True)
    return path
