"""DeepShape's trainings: the denoiser, the PSF encoder and the shape network.

Each is a :class:`~radioshear.learn.loop.TrainingLoop` (seeded, checkpointed, resumable)
with its parameters in one :class:`~radioshear.learn.loop.TrainingParams`.  The HQS
schedule search is in :mod:`radioshear.learn.schedule`, ensembles in
:mod:`radioshear.learn.ensemble` (both re-exported here).

Augmentations, symmetries of the problem applied to image, PSF and target together: the
shape branch is exactly equivariant to 90° rotations (C8 steerable, exact on the grid
for multiples of 90° only), so it gets the mirror ``y → -y`` (array axis -2), which maps
``(e1, e2)`` to ``(e1, -e2)``; the denoiser (not equivariant) sees all eight rotations
and mirrors of its 64×64 crops (on an even crop they move the centre by up to a pixel,
which a denoiser does not mind).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..conventions import mirror_g
from ..errors import ConfigError
from . import require_torch, torch_device
from .ensemble import SHARED_PARTS, make_ensemble
from .loop import DEFAULT_ARCH, TrainingLoop, TrainingParams, identity, plot_curve, setup
from .modeldir import file_sha
from .schedule import cached_reconstructions, reconstruct_set, tune_schedule
from .trainset import DENOISE_CROP, SHAPE_CROP, TrainSet, crop_center

torch = require_torch()

__all__ = ["DEFAULT_ARCH", "TrainingParams", "TrainingLoop", "train_denoiser",
           "train_psf_encoder", "train_shape_net", "make_ensemble", "tune_schedule",
           "reconstruct_set", "cached_reconstructions", "plot_curve", "SHARED_PARTS"]

#: Noise levels the denoiser is trained on (σ units): log-uniform, covering every
#: schedule the search may choose.
DENOISER_SIGMA_RANGE = (0.03, 12.0)
#: Shape-net training stages, and the weights a finetune may start from.
STAGES = ("noiseless", "finetune")
INITS = ("shape-net-noiseless", "shape-net")


def _d4(x, k: int):
    """The k-th of the 8 rotations/mirrors of the last two axes (numpy)."""
    if k >= 4:
        x = x[..., ::-1, :]
    return np.rot90(x, k % 4, axes=(-2, -1))


def _mirror_y(img, e, flip):
    """Mirror y → -y where ``flip`` (bool array): images flipped on axis -2, ``e`` by
    :func:`radioshear.conventions.mirror_g`."""
    img = img.copy()
    img[flip] = img[flip][..., ::-1, :]
    e = e.copy()
    e[flip] = np.stack(mirror_g(e[flip, 0], e[flip, 1]), axis=-1)
    return img, e


# --------------------------------------------------------------------------- denoiser
def train_denoiser(data, out, params: TrainingParams | None = None) -> dict:
    """Train the DRUNet denoiser on noiseless sky images + Gaussian noise (L1 loss).

    Clean images: the 64×64 support of training-set galaxies in σ units, in one of the
    eight rotations/mirrors and scaled by ``U(0.7, 1.4)`` (the amplitude the HQS passes
    in is not exactly the sky's); noise σ log-uniform in :data:`DENOISER_SIGMA_RANGE`.
    ``params``: :class:`~radioshear.learn.loop.TrainingParams` (default 3000 steps of 32).
    Returns the model's ``info`` (provenance, losses, seconds).
    """
    from .networks import build

    data = data if isinstance(data, TrainSet) else TrainSet(data)
    params = (params or TrainingParams()).resolved("denoiser")
    arch, seed, batch = params.arch, params.seed, params.batch
    setup(params)
    dev = torch_device(params.device)
    net = build("denoiser", arch).to(dev)
    clean_all = data.true_sigma_units(np.arange(len(data)))[:, :DENOISE_CROP, :DENOISE_CROP]
    lo, hi = np.log(DENOISER_SIGMA_RANGE[0]), np.log(DENOISER_SIGMA_RANGE[1])

    def sample(rng, idx_pool, n):
        idx = rng.choice(idx_pool, size=n)
        k = rng.integers(0, 8)
        clean = np.ascontiguousarray(_d4(clean_all[idx], int(k)))
        clean = clean * rng.uniform(0.7, 1.4, size=(n, 1, 1)).astype(np.float32)
        sig = np.exp(rng.uniform(lo, hi, size=n)).astype(np.float32)
        noisy = clean + sig[:, None, None] * rng.standard_normal(clean.shape,
                                                                 dtype=np.float32)
        t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(dev)  # noqa: E731
        return t(noisy[:, None]), t(sig), t(clean[:, None])

    val = sample(np.random.default_rng([seed, 2**32 - 1]), data.val, 256)

    def batch_loss(rng, step):
        noisy, sig, clean = sample(rng, data.train, batch)
        return (net(noisy, sig) - clean).abs().mean()

    def val_loss():
        return (net(val[0], val[1]) - val[2]).abs().mean()

    loop = TrainingLoop("denoiser", net, net.parameters(), out=out, params=params, device=dev,
                        identity=identity("denoiser", data, arch, params))
    loop.run(batch_loss, val_loss)
    return loop.finish(out, arch, data, params.command,
                       {"batch": batch, "sigma_range": list(DENOISER_SIGMA_RANGE)})


# ------------------------------------------------------------------------ PSF encoder
def train_psf_encoder(data, out, params: TrainingParams | None = None) -> dict:
    """Train the PSF autoencoder on the training set's PSFs (65×65 crops, MSE loss),
    each in one of the eight rotations/mirrors (default 1500 steps of 32)."""
    from .networks import build

    data = data if isinstance(data, TrainSet) else TrainSet(data)
    params = (params or TrainingParams()).resolved("psf-encoder")
    arch, batch = params.arch, params.batch
    setup(params)
    dev = torch_device(params.device)
    net = build("psf-encoder", arch).to(dev)
    psfs = crop_center(data.data["psf"], SHAPE_CROP).astype(np.float32)
    n_p = len(psfs)
    tr = data.train_pointings
    va = np.setdiff1d(np.arange(n_p), tr)
    if len(va) == 0:
        va = tr

    def sample(rng, pool, n):
        idx = rng.choice(pool, size=n)
        ks = rng.integers(0, 8, size=n)
        x = np.stack([_d4(psfs[i], int(k)) for i, k in zip(idx, ks, strict=True)])
        return torch.from_numpy(np.ascontiguousarray(x[:, None])).to(dev)

    val = torch.from_numpy(np.ascontiguousarray(
        np.concatenate([_d4(psfs[va], k) for k in range(8)])[:, None])).to(dev)

    side = net.side

    def batch_loss(rng, step):
        x = sample(rng, tr, batch)
        return (net(x) - crop_center(x, side)).pow(2).mean()

    def val_loss():
        return (net(val) - crop_center(val, side)).pow(2).mean()

    loop = TrainingLoop("psf-encoder", net, net.parameters(), out=out, params=params,
                        device=dev, identity=identity("psf-encoder", data, arch, params))
    loop.run(batch_loss, val_loss)
    return loop.finish(out, arch, data, params.command, {"batch": batch})



# ------------------------------------------------------------------------ shape net
def _noiseless_start(data, params, in_channels, ae, dev, chans):
    """The fresh network of the noiseless stage and its input images (sky, σ units)."""
    from .networks import build

    arch = dict(params.arch)
    if in_channels is not None:
        arch["in_channels"] = int(in_channels)
    if arch.get("in_channels", 1) not in chans:
        raise ConfigError("arch.in_channels", arch["in_channels"], f"1 to {len(chans)}")
    net = build("shape-net", arch, psf_encoder=ae.encoder).to(dev)
    images = data.true_sigma_units(np.arange(len(data)))
    if arch.get("in_channels", 1) > 1:
        images = np.stack([images] * arch["in_channels"], axis=1)
    return net, arch, images


def _finetune_start(data, out, params, init, in_channels, recon_batch, ae, dev, extra):
    """The network a finetune starts from and its inputs (HQS reconstructions, cached;
    the dirty image as a third channel); records what it started from in ``extra``."""
    from .modeldir import load_component
    from .networks import build

    if init not in INITS:
        raise ConfigError("init", init, " or ".join(INITS))
    net, prev, arch = load_component(out, "shape-net", psf_encoder=ae.encoder, device=dev,
                                     name=init)
    if "members" in arch:
        raise ConfigError("init", init, f"a single shape network ({out}/{init}.pt is "
                          "an ensemble: fine-tune its members, then `train ensemble`)")
    if in_channels is not None and int(in_channels) != arch.get("in_channels", 1):
        if int(in_channels) < arch.get("in_channels", 1):
            raise ConfigError("in_channels", in_channels,
                              f"at least {arch['in_channels']}, the channels of {init}.pt")
        arch = {**arch, "in_channels": int(in_channels)}
        wider = build("shape-net", arch, psf_encoder=ae.encoder)
        wider.load_fewer_channels(net.state_dict())
        net = wider.to(dev)
    extra["previous_stage"] = prev
    extra["init"] = {"file": f"{init}.pt", "sha256": file_sha(Path(out) / f"{init}.pt")}
    images, sched = cached_reconstructions(data, out, batch=recon_batch, device=dev,
                                           progress=params.progress,
                                           data_step=arch.get("in_channels", 1) >= 2)
    if arch.get("in_channels", 1) == 3:  # the dirty image: a crop, nothing to cache
        images = np.concatenate(
            (images, data.dirty_sigma_units(np.arange(len(data)), crop=SHAPE_CROP)[:, None]),
            axis=1)
    extra["schedule"] = sched.to_dict()
    extra["denoiser_sha256"] = file_sha(Path(out) / "denoiser.pt")
    return net, arch, images


def _shape_losses(net, data, images, dev, batch):
    """``batch_loss(rng, step)`` and ``val_loss()`` of the shape network (MSE on e)."""
    from .networks import shape_inputs

    psfs = crop_center(data.data["psf"], SHAPE_CROP).astype(np.float32)
    pt = data.data["pointing"]
    g = data.data["g"].astype(np.float32)

    def tensors(idx, flip):
        img, e = _mirror_y(images[idx], g[idx], flip)
        psf, _ = _mirror_y(psfs[pt[idx]], g[idx], flip)
        t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).to(dev)  # noqa: E731
        x, ex = shape_inputs(t(img)) if img.ndim == 3 else \
            shape_inputs(*(t(img[:, c]) for c in range(img.shape[1])))
        return x, t(psf[:, None]), ex, t(e)

    vi = data.val
    val = tensors(vi, np.zeros(len(vi), bool))

    def batch_loss(rng, step):
        idx = rng.choice(data.train, size=batch)
        x, p, ex, e = tensors(idx, rng.random(batch) < 0.5)
        return (net(x, p, ex) - e).pow(2).sum(dim=1).mean()

    def val_loss():
        out_e = torch.cat([net(val[0][s:s + 256], val[1][s:s + 256], val[2][s:s + 256])
                           for s in range(0, len(vi), 256)])
        return (out_e - val[3]).pow(2).sum(dim=1).mean()

    return batch_loss, val_loss


def train_shape_net(data, out, params: TrainingParams | None = None, *,
                    stage: str = "noiseless", init: str = "shape-net-noiseless",
                    in_channels: int | None = None, recon_batch: int = 64) -> dict:
    """Train the shape network (``params``: default 2000 steps of 64).

    ``stage="noiseless"``: from scratch on the noiseless sky images (σ units) with their
    PSFs.  ``stage="finetune"``: starting from the model directory's ``shape-net.pt``, on
    (HQS reconstruction, PSF) pairs; the reconstructions use the directory's denoiser and
    schedule and are cached in ``MODEL_DIR/checkpoints`` (made ``recon_batch`` at a time).
    MSE loss on (e1, e2).  ``init`` names the weights a finetune starts from:
    ``shape-net-noiseless`` (default) or ``shape-net`` (another cosine cycle on the
    current network).  ``in_channels`` (``arch["in_channels"]`` in the noiseless stage) 2
    gives the network HQS's last data-consistent image beside the reconstruction, 3 also
    the dirty image (:data:`~radioshear.learn.networks.INPUT_CHANNELS`; the noiseless stage
    shows it the sky image in every channel); a finetune with more channels than the
    network it starts from starts from it exactly
    (:meth:`~radioshear.learn.networks.ShapeNet.load_fewer_channels`).
    """
    from .modeldir import load_component
    from .networks import INPUT_CHANNELS

    if stage not in STAGES:
        raise ConfigError("stage", stage, " or ".join(STAGES))
    params = (params or TrainingParams()).resolved("shape-net")
    data = data if isinstance(data, TrainSet) else TrainSet(data)
    setup(params)
    dev = torch_device(params.device)
    ae, ae_info, _ = load_component(out, "psf-encoder")
    peaks = data.data["dirty"].max(axis=(1, 2)) / data.sigma(np.arange(len(data)))
    extra = {"stage": stage, "psf_encoder_seconds": ae_info.get("seconds"),
             # inference never extrapolates beyond the brightest training source
             "max_peak_snr": float(np.max(peaks))}
    chans = range(1, len(INPUT_CHANNELS) + 1)
    if in_channels is not None and int(in_channels) not in chans:
        raise ConfigError("in_channels", in_channels, f"1 to {len(INPUT_CHANNELS)}")
    if stage == "noiseless":
        net, arch, images = _noiseless_start(data, params, in_channels, ae, dev, chans)
    else:
        net, arch, images = _finetune_start(data, out, params, init, in_channels,
                                            recon_batch, ae, dev, extra)
    # the shape network's file does not hold the frozen PSF encoder: record which one
    extra["psf_encoder_sha256"] = file_sha(Path(out) / "psf-encoder.pt")
    extra["in_channels"] = int(arch.get("in_channels", 1))
    net.to(dev)
    batch_loss, val_loss = _shape_losses(net, data, images, dev, params.batch)
    # the noiseless stage is also kept as shape-net-noiseless.pt, where every finetune
    # starts from (so a repeated finetune never starts from an already finetuned net)
    name = f"shape-net-{stage}" + ("-continued" if init == "shape-net" else "")
    kind = "shape-net"
    loop = TrainingLoop(kind, net, [p for p in net.parameters() if p.requires_grad],
                        out=out, params=params, device=dev,
                        identity=identity(kind, data, arch, params,
                                          {"stage": stage, "schedule": extra.get("schedule"),
                                           "denoiser": extra.get("denoiser_sha256"),
                                           "init": extra.get("init"),
                                           "in_channels": arch.get("in_channels", 1)}),
                        ckpt_name=name)
    loop.run(batch_loss, val_loss)
    return loop.finish(out, arch, data, params.command, {**extra, "batch": params.batch},
                       files=[name])
