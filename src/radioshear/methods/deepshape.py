"""``deepshape``: plug-and-play deconvolution + E(2)-equivariant shape network.

Section 3.1.3 of the reference.  For each source:

1. the dirty image and the PSF (cut to N×N) are put in units of the source's noise RMS σ;
2. HQS with the trained DRUNet denoiser reconstructs the sky
   (:func:`radioshear.learn.hqs.reconstruct`, schedule from the model's ``hqs.json``);
3. the 65×65 crops of the reconstruction (and, for a network with more input channels,
   of HQS's last data-consistent image and of the dirty image:
   :data:`radioshear.learn.networks.INPUT_CHANNELS`) and of the PSF go through the shape
   network
   (:class:`radioshear.learn.networks.ShapeNet`, or the mean of an ensemble of them,
   :class:`~radioshear.learn.networks.ShapeNetEnsemble`), which returns ``(e1, e2)`` --
   a reduced shear in radioshear's convention, trained with an MSE loss (so, like any
   regression, an estimate of the posterior mean of g under the training population).

The model is the one shipped in ``radioshear/methods/data/deepshape`` (see its
``manifest.json``) unless ``model=DIR`` names another (``radioshear bench --methods
deepshape --model DIR``).  :meth:`DeepShape.measure_many` runs whole batches; the
``seconds`` of each row is its share of the batch.  The weight is 1 for every resolved
source (the network gives no per-source error).

A source whose dirty peak exceeds ``max_peak_snr`` σ (the brightest source of the
training set, recorded with the model) is normalised as if its noise were
``peak / max_peak_snr``: the networks are never evaluated beyond their training range.

Flags: ``BAD_INPUT`` when the image size or pixel scale differs from the model's training
set or σ is not positive; ``NO_SIGNAL`` when the dirty image does not reach
:data:`DETECTION_SNR` σ in the central support (or the reconstruction has no positive
pixel); ``OUTSIDE_DOMAIN`` (values kept) when the observation lies outside the model's
validated domain (:attr:`DeepShape.domain`, from the ``"domain"`` key of the model's
``manifest.json``: the training declinations, and the training PSFs' main-lobe size and
ellipticity and sidelobe RMS at the observation's declination,
:mod:`radioshear.methods.domain`).  A 4 h track's PSF has sidelobes 30-35 % above the
8 h training track's and is flagged; so is a PSF of another array, weighting or pixel
scale.  The noise level is not part of the domain: the networks see the image in units of
σ, and the SNR range is enforced by ``NO_SIGNAL`` below and ``max_peak_snr`` above.
"""

from __future__ import annotations

import functools
import logging
import math
import time

import numpy as np

from ..conventions import d4_g_signs
from ..errors import ConfigError, Flag
from .base import ShapeMethod, ShapeResult
from .domain import Domain, PSFReference
from .registry import register

__all__ = ["DeepShape"]

log = logging.getLogger(__name__)

#: A source is detected when its dirty image peaks above this many σ inside the
#: reconstruction support.  The faintest of the 10⁴ sources of the shipped model's
#: training set peaks at 8.7σ (0.1 % below 10.8σ); pure noise over the 64² support
#: reaches ≈ 4σ.  Below it the networks would be asked to shape noise: NO_SIGNAL.
DETECTION_SNR = 5.0
#: Rotations averaged by default (see :class:`DeepShape`).
DEFAULT_ROTATIONS = 4


@functools.lru_cache(maxsize=4)
def _load_model(model, device, model_id):
    """One loaded model per (directory, device, weights hash) and process: the networks
    are read-only at inference, so every DeepShape instance can share them."""
    from ..learn.modeldir import DeepShapeModel

    return DeepShapeModel(model, device)


@functools.lru_cache(maxsize=4)
def _load_domain(model, model_id) -> Domain:
    """The validated domain recorded in a model directory's ``manifest.json`` (key
    ``"domain"``, :func:`radioshear.methods.domain.record_deepshape_domain`); an unknown
    domain (nothing to check) when it records none, or one made for other weights."""
    import json
    from pathlib import Path

    from ..learn.modeldir import SHIPPED_MODEL, file_sha

    d = Path(model) if model else SHIPPED_MODEL
    try:
        rec = json.loads((d / "manifest.json").read_text("utf-8")).get("domain")
    except (OSError, ValueError, AttributeError):
        rec = None
    if rec:
        stale = [c for c, sha in rec.get("weights", {}).items()
                 if not (d / f"{c}.pt").is_file() or file_sha(d / f"{c}.pt") != sha]
        if not stale:
            return Domain(trained=True, description=rec.get("description", ""),
                          image_size=rec.get("image_size"),
                          pixel_scale_arcsec=rec.get("pixel_scale_arcsec"),
                          declination_deg=tuple(rec["declination_deg"]),
                          psf=PSFReference.from_dict(rec["psf"]),
                          peak_snr=tuple(rec.get("peak_snr") or ()) or None)
        log.warning("deepshape: model %s: the domain in manifest.json was recorded for other "
                    "weights (%s); results are not checked against a domain", d,
                    ", ".join(stale))
    return Domain(trained=True, description=f"unknown: {d}/manifest.json records no "
                  "domain for these weights (python -m radioshear.methods.domain MODEL)")


@register("deepshape")
class DeepShape(ShapeMethod):
    """DeepShape shape measurement.

    Parameters
    ----------
    model : path, optional
        Model directory (``radioshear train``); default: the shipped model.
    device : str, optional
        Torch device; default CUDA when available, else CPU.
    batch_size : int
        Sources reconstructed together (8: with the four rotations, 32 images per
        DRUNet call, the fastest on one CPU core; larger batches are slower there, see
        ``benchmarks/RESULTS.md``; on a GPU use more).
    threads : int, optional
        Torch CPU threads (default: leave PyTorch's setting).
    rotations : {1, 4}
        4: average the estimate over the four 90° rotations of the input about the phase
        centre, ``ê = ¼ Σ_k R_k⁻¹ ê(R_k i_D, R_k h)``.  The shape network is exactly
        equivariant already, the DRUNet denoiser is not: the group average makes the
        whole method exactly equivariant to 90° rotations and averages the denoiser's
        orientation-dependent errors, for 4× the reconstruction time.
    mirror : bool
        Also average over the mirror images (y → −y, ``e2`` → −``e2``,
        :func:`radioshear.conventions.d4_g_signs`): the group D4 with
        ``rotations=4`` (exact equivariance to mirrors as well), for 2× the time.
    """

    needs_visibilities = False

    def __init__(self, model=None, device=None, batch_size: int = 8, threads=None,
                 rotations: int = DEFAULT_ROTATIONS, mirror: bool = False):
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ConfigError("deepshape.batch_size", batch_size, "a positive integer")
        if rotations not in (1, 4):
            raise ConfigError("deepshape.rotations", rotations, "1 or 4")
        if not isinstance(mirror, bool):
            raise ConfigError("deepshape.mirror", mirror, "true or false")
        self.rotations = rotations
        self.mirror = mirror
        from ..learn.modeldir import model_id

        self.batch_size = batch_size
        # model_id (a hash of the weights and schedule) keys resumable bench/shear runs,
        # so that retrained weights are never mixed with results of the old ones
        self.options = {"model": None if model is None else str(model), "device": device,
                        "batch_size": batch_size, "rotations": rotations, "mirror": mirror,
                        "model_id": model_id(model)}
        self._threads = threads
        self._model = None

    @property
    def domain(self) -> Domain:
        """Where the model is validated (module docstring; no torch needed)."""
        return _load_domain(self.options["model"], self.options["model_id"])

    @property
    def model(self):
        if self._model is None:
            if self._threads:
                import torch

                torch.set_num_threads(int(self._threads))
            self._model = _load_model(self.options["model"], self.options["device"],
                                      self.options["model_id"])
            info = self._model.shape_info
            self._image_size = info.get("image_size")
            self._pixel_scale = info.get("pixel_scale_arcsec")
            self._max_peak_snr = info.get("max_peak_snr")
        return self._model

    def _problem(self, obs) -> str | None:
        problem = self._check(obs)
        if problem:
            return problem
        m = self.model  # noqa: F841 - loads the model, sets the expected geometry
        if self._image_size and obs.image_size != self._image_size:
            return f"image size {obs.image_size}, model trained on {self._image_size}"
        if self._pixel_scale and not math.isclose(obs.pixel_scale_arcsec, self._pixel_scale,
                                                  rel_tol=1e-6):
            return (f"pixel scale {obs.pixel_scale_arcsec}″, model trained on "
                    f"{self._pixel_scale}″")
        if not (math.isfinite(obs.noise_rms) and obs.noise_rms > 0):
            return f"noise_rms {obs.noise_rms} is not a positive number"
        return None

    def measure(self, obs) -> ShapeResult:
        return self.measure_many([obs])[0]

    def measure_many(self, observations) -> list[ShapeResult]:
        out: list[ShapeResult | None] = [None] * len(observations)
        good = []
        for k, obs in enumerate(observations):
            problem = self._problem(obs)
            if problem is None:
                good.append(k)
            else:
                log.debug("deepshape: source %s: %s", getattr(obs, "source_id", "?"), problem)
                out[k] = ShapeResult.failed(Flag.BAD_INPUT)
        for s in range(0, len(good), self.batch_size):
            idx = good[s:s + self.batch_size]
            t0 = time.perf_counter()
            try:
                res = self._batch([observations[k] for k in idx])
            except Exception as exc:  # noqa: BLE001 - a failed batch is flagged rows
                log.debug("deepshape: batch failed: %s", exc)
                res = [ShapeResult.failed(Flag.MEASUREMENT_FAILED)] * len(idx)
            dt = (time.perf_counter() - t0) / len(idx)
            for k, r in zip(idx, res, strict=True):
                out[k] = self._in_domain(self._finish(r, dt), observations[k])
        return out

    def _sigma_eff(self, obs) -> float:
        """The noise level the networks see: ``noise_rms``, raised for a source brighter
        (dirty peak / σ) than the brightest of the training set so that its input stays
        within what the networks were trained on (noise-free tests, very bright sources).
        """
        cap = self._max_peak_snr
        peak = float(np.max(obs.dirty))
        if cap and peak / obs.noise_rms > cap:
            return peak / cap
        return float(obs.noise_rms)

    def _batch(self, observations) -> list[ShapeResult]:
        import torch

        from ..learn.hqs import mirror_about_centre, reconstruct, rotate_about_centre
        from ..learn.networks import shape_inputs
        from ..learn.trainset import DENOISE_CROP, SHAPE_CROP, crop_center

        m = self.model
        dev = m.device
        sig = np.array([self._sigma_eff(o) for o in observations])
        dirty = np.stack([o.dirty / s for o, s in zip(observations, sig, strict=True)])
        dirty = dirty.astype(np.float32)
        n = observations[0].image_size
        psf2 = np.stack([o.psf for o in observations]).astype(np.float32)
        nb = len(observations)
        with torch.no_grad():
            d = torch.from_numpy(dirty).to(dev)
            p2 = torch.from_numpy(psf2).to(dev)
            # all rotations in one batch, k-major.  The PSF is rotated on its 2N grid and
            # then cut to N×N: the N×N cut holds offsets -N/2 … N/2-1, which a rotation
            # does not map to itself, so rotating the cut would not be the PSF of the
            # rotated sky (it differs in the sidelobes N/2 away)
            group = [(k, f) for f in ((False, True) if self.mirror else (False,))
                     for k in range(self.rotations)]

            def act(x, k, f):  # mirror first, then rotate
                return rotate_about_centre(mirror_about_centre(x) if f else x, k)

            d = torch.cat([act(d, k, f) for k, f in group])
            p = torch.cat([crop_center(act(p2, k, f), n) for k, f in group])
            if m.shape_net.in_channels >= 2:
                z, xk = (crop_center(t, SHAPE_CROP) for t in
                         reconstruct(d, p, m.denoiser, m.schedule, return_data_step=True))
                more = (xk, crop_center(d, SHAPE_CROP))[:m.shape_net.in_channels - 1]
                x, extra = shape_inputs(z, *more)
            else:
                z = crop_center(reconstruct(d, p, m.denoiser, m.schedule), SHAPE_CROP)
                x, extra = shape_inputs(z)
            pc = crop_center(p, SHAPE_CROP)[:, None]
            e_all = m.shape_net(x, pc, extra).cpu().numpy().astype(float)
            # a 90° rotation turns a spin-2 quantity by 180°, (-1)^k; a mirror negates e2
            sign = np.repeat([d4_g_signs(k, f) for k, f in group], nb, axis=0)
            e = (sign * e_all).reshape(len(group), nb, 2).mean(axis=0)
            peak = z[:nb].amax(dim=(-2, -1)).cpu().numpy().astype(float)
            flux = z[:nb].sum(dim=(-2, -1)).cpu().numpy().astype(float)
        det = crop_center(dirty, DENOISE_CROP).max(axis=(-2, -1))
        res = []
        for k in range(len(observations)):
            extra_k = {"recon_peak": peak[k] * sig[k], "recon_flux": flux[k] * sig[k],
                       "dirty_peak_snr": float(det[k])}
            if not (det[k] >= DETECTION_SNR and peak[k] > 0):
                res.append(ShapeResult.failed(Flag.NO_SIGNAL, **extra_k))
            else:
                res.append(ShapeResult(e1=float(e[k, 0]), e2=float(e[k, 1]), weight=1.0,
                                       extra=extra_k))
        return res
