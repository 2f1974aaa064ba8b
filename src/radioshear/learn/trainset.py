"""Training sets for DeepShape, simulated with the fast image path.

A training set is ``P`` pointings with ``K`` galaxies each.  Pointing ``p`` draws its
declination, galaxies and noise from :func:`radioshear.simulate.field_streams` with
the set's seed and ``field = p`` -- the same streams as a shear field, without shear --
and images every galaxy with one :class:`~radioshear.simulate.FieldPointing` (exact PSF
convolution, exact noise tiles; ``docs/simulator.md``).  Sharing a PSF between ``K``
galaxies makes a set of 10⁴ galaxies cost minutes instead of an hour, while the ``P``
PSFs still span the declination range.

The file (``trainset.h5``) holds, with ``N`` the image size (128) and ``n = P K``:

=================  ==================  ==============================================
dataset            shape, dtype        meaning
=================  ==================  ==============================================
``true``           (n, 65, 65) f4      noiseless sky, Jy/pixel, central crop
                                       ``[N/2-32 : N/2+33]`` (galaxy centre at [32, 32])
``dirty``          (n, N, N) f4        dirty image, Jy/beam
``psf``            (P, N, N) f4        PSF cut to N×N, peak 1 at ``[N/2, N/2]``
``pointing``       (n,) i4             row of ``psf`` / ``noise_rms`` of each galaxy
``noise_rms``      (P,) f8             dirty-image noise RMS, Jy/beam
``dec_rad``        (P,) f8             declination of each pointing
``g``              (n, 2) f8           intrinsic reduced shear (the target)
``flux_jy``, ``hlr_arcsec``, ``sersic_n``, ``snr``  (n,) f8
=================  ==================  ==============================================

Attributes: ``seed``, ``n_pointings``, ``per_pointing``, ``config`` (JSON) and
``command``.  The last ``validation_fraction`` of the pointings (attribute; at least one,
at most all but one) are the validation split: no PSF or galaxy of them is trained on.

Pointing ``p`` of seed ``S`` uses the streams of shear field ``p`` of a shear run with
seed ``S``: choose training seeds different from the seeds of any test (the shipped model
used 7; the shear benchmarks 2026, the Table 1 sets 2027 and 4242 are dataset seeds,
which use other streams altogether).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from ..errors import ConfigError, DatasetError

__all__ = ["TRAINSET_FILE", "SHAPE_CROP", "DENOISE_CROP", "make_trainset", "TrainSet",
           "crop_center"]

TRAINSET_FILE = "trainset.h5"
#: Side of the shape-network input: odd, so that the galaxy centre (pixel N/2) is the
#: centre of the crop and a 90° rotation of the array is a rotation about the galaxy.
SHAPE_CROP = 65
#: Side of the denoiser's support (a multiple of 8 for DRUNet's three downsamplings);
#: the galaxies (half-light radius ≤ 1.5″ = 10.5 px) fit well inside.
DENOISE_CROP = 64


def crop_center(img, size: int):
    """Crop ``[..., N/2 - size//2 : N/2 - size//2 + size]`` on the last two axes.

    For ``size = 65`` the centre pixel ``N/2`` lands on ``[32, 32]``; for 64 it lands on
    ``[32, 32]`` as well (one more pixel below the centre than above).
    """
    n = img.shape[-1]
    lo = n // 2 - size // 2
    return img[..., lo:lo + size, lo:lo + size]


def make_trainset(out, *, n_pointings: int, per_pointing: int, seed: int, cfg=None,
                  validation_fraction: float = 0.1, command: str = "",
                  progress: bool = True) -> Path:
    """Simulate a training set into ``out/trainset.h5`` (written atomically).

    Parameters
    ----------
    out : path
        Directory (created).
    n_pointings, per_pointing : int
        ``P`` pointings × ``K`` galaxies.
    seed : int
        Master seed; the set is a pure function of (seed, P, K, configuration).
    cfg : SimulationConfig, optional
        Population, telescope and imaging (default: the reference configuration).
    validation_fraction : float
        Fraction of pointings held out for validation (at least one when P > 1).
    """
    import h5py
    from tqdm import tqdm

    from ..config import SimulationConfig
    from ..io.atomic import atomic_path
    from ..population import draw_galaxy, render_galaxy
    from ..simulate import FieldPointing, draw_pointing, field_streams

    for name, v in (("n_pointings", n_pointings), ("per_pointing", per_pointing)):
        if not isinstance(v, int | np.integer) or v < 1:
            raise ConfigError(name, v, "a positive integer")
    if not 0.0 <= validation_fraction < 1.0:
        raise ConfigError("validation_fraction", validation_fraction, "in [0, 1)")
    cfg = cfg or SimulationConfig()
    n = cfg.imaging.image_size
    if n < SHAPE_CROP + 1:
        raise ConfigError("imaging.image_size", n, f"at least {SHAPE_CROP + 1} pixels")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    total = n_pointings * per_pointing
    arr = {
        "true": np.empty((total, SHAPE_CROP, SHAPE_CROP), np.float32),
        "dirty": np.empty((total, n, n), np.float32),
        "psf": np.empty((n_pointings, n, n), np.float32),
        "pointing": np.repeat(np.arange(n_pointings, dtype=np.int32), per_pointing),
        "noise_rms": np.empty(n_pointings), "dec_rad": np.empty(n_pointings),
        "g": np.empty((total, 2)), "flux_jy": np.empty(total), "hlr_arcsec": np.empty(total),
        "sersic_n": np.empty(total), "snr": np.empty(total),
    }
    img = cfg.imaging
    bar = tqdm(total=total, desc="trainset", unit="gal", disable=not progress)
    for p in range(n_pointings):
        streams = field_streams(seed, p)
        ra, dec = draw_pointing(streams["pointing"], cfg.population)
        imager = FieldPointing(cfg, dec, n_tiles=per_pointing)
        arr["psf"][p] = crop_center(imager.psf, n)
        arr["noise_rms"][p] = imager.noise_rms
        arr["dec_rad"][p] = dec
        for k in range(per_pointing):
            i = p * per_pointing + k
            gal = dataclasses.replace(draw_galaxy(streams["galaxies"], cfg.population),
                                      ra_rad=ra, dec_rad=dec)
            model = render_galaxy(gal, image_size=n, pixel_scale_arcsec=img.pixel_scale_arcsec)
            obs, snr = imager.observe_galaxy(model, imager.next_noise(streams["noise"]))
            arr["true"][i] = crop_center(model, SHAPE_CROP)
            arr["dirty"][i] = obs.dirty
            arr["g"][i] = gal.g1, gal.g2
            arr["flux_jy"][i], arr["hlr_arcsec"][i] = gal.flux_jy, gal.hlr_arcsec
            arr["sersic_n"][i], arr["snr"][i] = gal.sersic_n, snr
            bar.update()
    bar.close()
    path = out / TRAINSET_FILE
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        for k, v in arr.items():
            f.create_dataset(k, data=v)
        f.attrs.update(seed=int(seed), n_pointings=int(n_pointings),
                       per_pointing=int(per_pointing),
                       validation_fraction=float(validation_fraction),
                       config=json.dumps(cfg.to_dict(), default=str),
                       command=command)
    return path


class TrainSet:
    """A training set read into memory (:func:`make_trainset` describes the file).

    Attributes
    ----------
    train, val : ndarray of int
        Galaxy indices of the training and validation pointings.
    """

    def __init__(self, path):
        import h5py

        p = Path(path)
        if p.is_dir():
            p = p / TRAINSET_FILE
        if not p.is_file():
            raise DatasetError(f"training set {p}: not found (make one with "
                               "`radioshear train data --out DIR`)")
        try:
            with h5py.File(p, "r") as f:
                self.data = {k: f[k][()] for k in f}
                self.attrs = dict(f.attrs)
        except (OSError, KeyError) as exc:
            raise DatasetError(f"training set {p}: unreadable ({exc})") from exc
        need = {"true", "dirty", "psf", "pointing", "noise_rms", "g"}
        if missing := need - set(self.data):
            raise DatasetError(f"training set {p}: missing datasets {sorted(missing)}")
        self.path = p.resolve()
        st = self.path.stat()
        #: identifies the file's content for resumable trainings and caches
        self.fingerprint = {"path": str(self.path), "bytes": st.st_size,
                            "mtime_ns": st.st_mtime_ns, "seed": int(self.attrs["seed"]),
                            "n": int(len(self.data["g"]))}
        n_p = int(self.attrs["n_pointings"])
        if n_p < 2:
            raise DatasetError(f"training set {p}: {n_p} pointing; training needs at least "
                               "2 (one for training, one for validation)")
        n_val = int(round(n_p * float(self.attrs["validation_fraction"])))
        n_val = min(max(1, n_val), n_p - 1)
        val_p = n_p - n_val
        pt = self.data["pointing"]
        self.train = np.flatnonzero(pt < val_p)
        self.val = np.flatnonzero(pt >= val_p)
        self.train_pointings = np.arange(val_p)

    def __len__(self) -> int:
        return len(self.data["g"])

    def sigma(self, idx) -> np.ndarray:
        """Dirty-image noise RMS (Jy/beam) of galaxies ``idx``."""
        return self.data["noise_rms"][self.data["pointing"][idx]]

    def true_sigma_units(self, idx) -> np.ndarray:
        """Noiseless sky of ``idx`` in σ units, (len(idx), 65, 65) float32."""
        return (self.data["true"][idx] / self.sigma(idx)[:, None, None]).astype(np.float32)

    def dirty_sigma_units(self, idx, crop: int | None = None) -> np.ndarray:
        """Dirty images of ``idx`` in σ units, (len(idx), N, N) float32, or their central
        ``crop``×``crop`` (:func:`crop_center`; cut before the copy, so the full images are
        never copied)."""
        d = self.data["dirty"] if crop is None else crop_center(self.data["dirty"], crop)
        return (d[idx] / self.sigma(idx)[:, None, None]).astype(np.float32)

    def psf_of(self, idx) -> np.ndarray:
        return self.data["psf"][self.data["pointing"][idx]]
