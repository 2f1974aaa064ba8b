"""Resumable, seeded training of DeepShape's parts (``radioshear train ...``).

Every training is a loop of ``steps`` optimiser steps; step ``t`` draws its batch from
``numpy.random.default_rng([seed, t])``, so an interrupted training resumed from its
checkpoint (written every ``checkpoint_every`` steps to ``MODEL_DIR/checkpoints``)
continues exactly where it stopped.  The learning rate follows a cosine from ``lr`` to
``lr / 100``.  Each training writes ``MODEL_DIR/{kind}.pt`` (weights + provenance),
``{kind}-history.json`` and the training curve ``{kind}-curve.png``.

Augmentations, symmetries of the problem applied to image, PSF and target together: the
shape branch is exactly equivariant to 90° rotations (C8 steerable, exact on the grid
for multiples of 90° only), so it gets the mirror ``y → -y`` (array axis -2), which maps
``(e1, e2)`` to ``(e1, -e2)``; the denoiser (not equivariant) sees all eight rotations
and mirrors of its 64×64 crops (on an even crop they move the centre by up to a pixel,
which a denoiser does not mind).
"""

from __future__ import annotations

import datetime
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from ..conventions import mirror_g
from ..errors import ConfigError, DatasetError
from ..provenance import git_revision
from . import require_torch, torch_device
from .modeldir import file_sha
from .trainset import DENOISE_CROP, SHAPE_CROP, TrainSet, crop_center

torch = require_torch()

__all__ = ["DEFAULT_ARCH", "train_denoiser", "train_psf_encoder", "train_shape_net",
           "make_ensemble", "tune_schedule", "reconstruct_set", "plot_curve"]

#: Architectures of the shipped model (small enough to train on two CPU cores).
DEFAULT_ARCH = {
    "denoiser": {"nc": [16, 32, 64, 128], "nb": 1, "scale": 10.0},
    "psf-encoder": {"width": 4, "n_scalar": 8, "n_spin2": 4, "hidden": 256},
    "shape-net": {"width": 6, "n_scalar": 16, "n_spin2": 8, "hidden": 128},
}
#: Noise levels the denoiser is trained on (σ units): log-uniform, covering every
#: schedule the search may choose.
DENOISER_SIGMA_RANGE = (0.03, 12.0)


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


class _Loop:
    """Checkpointed optimiser loop shared by every training."""

    def __init__(self, kind, net, params, *, out, steps, lr, seed, checkpoint_every,
                 device, progress, identity, ckpt_name=None):
        self.kind, self.net, self.out = kind, net, Path(out)
        self.steps, self.lr, self.seed = int(steps), float(lr), int(seed)
        self.every = max(1, int(checkpoint_every))
        self.device, self.progress = device, progress
        self.opt = torch.optim.Adam(params, lr=self.lr)
        self.ckpt = self.out / "checkpoints" / f"{ckpt_name or kind}.ckpt"
        self.identity = identity
        self.history: list[dict] = []
        self.start = 0
        self.seconds = 0.0
        if self.ckpt.is_file():
            rec = torch.load(self.ckpt, map_location="cpu", weights_only=False)
            old = json.loads(rec.get("identity", "{}"))
            if rec.get("identity") == identity:
                from .networks import load_weights

                load_weights(net, rec["net"], where=str(self.ckpt))
                self.opt.load_state_dict(rec["opt"])
                self.start, self.history = rec["step"], rec["history"]
                self.seconds = rec.get("seconds", 0.0)
            elif rec.get("step", -1) >= old.get("steps", -2):
                # another training that ran to its end: its results are saved beside the
                # checkpoint (``finish``), so a new training may start afresh over it
                pass
            else:
                new = json.loads(identity)
                diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
                raise ConfigError(
                    str(self.ckpt), f"a checkpoint of another training (differs in "
                    f"{', '.join(diff)})", "the same training set, seed, steps, batch, "
                    "learning rate and architecture to resume an unfinished training; "
                    "delete the checkpoint to start afresh")

    def _save(self, step):
        self.ckpt.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.ckpt.with_name(self.ckpt.name + ".partial")
        torch.save({"identity": self.identity, "net": self.net.state_dict(),
                    "opt": self.opt.state_dict(), "step": step, "history": self.history,
                    "seconds": self.seconds}, tmp)
        os.replace(tmp, self.ckpt)

    def run(self, batch_loss, val_loss=None):
        """``batch_loss(rng, step) -> loss tensor``; ``val_loss() -> float``."""
        from tqdm import tqdm

        bar = tqdm(total=self.steps, initial=self.start, desc=f"train {self.kind}",
                   unit="step", disable=not self.progress)
        run_loss, n_run = 0.0, 0
        t0 = time.perf_counter()
        for step in range(self.start, self.steps):
            frac = step / max(1, self.steps - 1)
            for g in self.opt.param_groups:
                g["lr"] = self.lr * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * frac)))
            self.net.train()
            loss = batch_loss(np.random.default_rng([self.seed, step]), step)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            self.opt.step()
            run_loss += loss.detach().item()
            n_run += 1
            bar.update()
            done = step + 1
            if done % self.every == 0 or done == self.steps:
                rec = {"step": done, "train": run_loss / n_run}
                if val_loss is not None:
                    self.net.eval()
                    with torch.no_grad():
                        rec["val"] = float(val_loss())
                self.history.append(rec)
                bar.set_postfix({k: f"{v:.4g}" for k, v in rec.items() if k != "step"})
                run_loss, n_run = 0.0, 0
                self.seconds += time.perf_counter() - t0
                t0 = time.perf_counter()
                self._save(done)
        bar.close()
        self.net.eval()
        return self.history

    def finish(self, model_dir, arch, data: TrainSet, command: str, extra=None, *,
               files=None):
        """Write ``{kind}.pt`` (and the same weights under each name in ``files``), the
        history and the curve (named after the last of ``files``, else ``kind``)."""
        from .modeldir import save_component

        last = self.history[-1] if self.history else {}
        try:
            imaging = json.loads(data.attrs.get("config", "{}")).get("imaging", {})
        except ValueError:
            imaging = {}
        info = {"command": command, "trainset": str(data.path),
                "trainset_seed": int(data.attrs["seed"]),
                "trainset_size": [int(data.attrs["n_pointings"]),
                                  int(data.attrs["per_pointing"])],
                "seed": self.seed, "steps": self.steps, "lr": self.lr,
                "git_revision": git_revision(),
                "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
                "device": str(self.device), "seconds": round(self.seconds, 1),
                "final_train_loss": last.get("train"), "final_val_loss": last.get("val"),
                "image_size": imaging.get("image_size"),
                "pixel_scale_arcsec": imaging.get("pixel_scale_arcsec"), **(extra or {})}
        save_component(model_dir, self.kind, self.net, arch, info)
        out = Path(model_dir)
        for name in files or ():
            save_component(model_dir, self.kind, self.net, arch, info, name=name)
        stem = (files or [self.kind])[-1]
        (out / f"{stem}-history.json").write_text(json.dumps(self.history, indent=1))
        plot_curve(self.history, out / f"{stem}-curve.png", title=stem)
        return info


def plot_curve(history, path, *, title=""):
    """Training (and validation) loss against step, log scale, written as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    steps = [h["step"] for h in history]
    ax.plot(steps, [h["train"] for h in history], label="training")
    if history and "val" in history[0]:
        ax.plot(steps, [h["val"] for h in history], label="validation")
    ax.set(xlabel="step", ylabel="loss", yscale="log", title=title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _identity(kind, data, arch, steps, batch, lr, seed, extra=None):
    return json.dumps({"kind": kind, "data": data.fingerprint, "arch": arch, "steps": steps,
                       "batch": batch, "lr": lr, "seed": seed, **(extra or {})},
                      sort_keys=True, default=str)


def _setup(seed, threads):
    torch.manual_seed(int(seed))
    if threads:
        torch.set_num_threads(int(threads))


# --------------------------------------------------------------------------- denoiser
def train_denoiser(data, out, *, steps=3000, batch=32, lr=1e-3, seed=0, arch=None,
                   checkpoint_every=100, device=None, threads=None, progress=True,
                   command="") -> dict:
    """Train the DRUNet denoiser on noiseless sky images + Gaussian noise (L1 loss).

    Clean images: the 64×64 support of training-set galaxies in σ units, in one of the
    eight rotations/mirrors and scaled by ``U(0.7, 1.4)`` (the amplitude the HQS passes
    in is not exactly the sky's); noise σ log-uniform in :data:`DENOISER_SIGMA_RANGE`.
    """
    from .networks import build

    data = data if isinstance(data, TrainSet) else TrainSet(data)
    arch = dict(arch or DEFAULT_ARCH["denoiser"])
    _setup(seed, threads)
    dev = torch_device(device)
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

    loop = _Loop("denoiser", net, net.parameters(), out=out, steps=steps, lr=lr, seed=seed,
                 checkpoint_every=checkpoint_every, device=dev, progress=progress,
                 identity=_identity("denoiser", data, arch, steps, batch, lr, seed))
    loop.run(batch_loss, val_loss)
    return loop.finish(out, arch, data, command,
                       {"batch": batch, "sigma_range": list(DENOISER_SIGMA_RANGE)})


# ------------------------------------------------------------------------ PSF encoder
def train_psf_encoder(data, out, *, steps=1500, batch=32, lr=1e-3, seed=0, arch=None,
                      checkpoint_every=100, device=None, threads=None, progress=True,
                      command="") -> dict:
    """Train the PSF autoencoder on the training set's PSFs (65×65 crops, MSE loss),
    each in one of the eight rotations/mirrors."""
    from .networks import build

    data = data if isinstance(data, TrainSet) else TrainSet(data)
    arch = dict(arch or DEFAULT_ARCH["psf-encoder"])
    _setup(seed, threads)
    dev = torch_device(device)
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

    loop = _Loop("psf-encoder", net, net.parameters(), out=out, steps=steps, lr=lr,
                 seed=seed, checkpoint_every=checkpoint_every, device=dev, progress=progress,
                 identity=_identity("psf-encoder", data, arch, steps, batch, lr, seed))
    loop.run(batch_loss, val_loss)
    return loop.finish(out, arch, data, command, {"batch": batch})


# -------------------------------------------------------------------------- schedule
def reconstruct_set(data: TrainSet, idx, denoiser, schedule, *, batch=64, device=None,
                    progress=False, data_step=False):
    """HQS reconstructions (65×65 crops, σ units, float32) of training-set galaxies:
    (n, 65, 65), or with ``data_step`` (n, 2, 65, 65), the reconstruction and the last
    data-consistent image (:func:`radioshear.learn.hqs.reconstruct`)."""
    from tqdm import tqdm

    from .hqs import reconstruct

    dev = torch_device(device)
    shape = (len(idx), 2, SHAPE_CROP, SHAPE_CROP) if data_step else \
        (len(idx), SHAPE_CROP, SHAPE_CROP)
    out = np.empty(shape, np.float32)
    for s in tqdm(range(0, len(idx), batch), desc="reconstruct", unit="batch",
                  disable=not progress):
        b = idx[s:s + batch]
        d = torch.from_numpy(data.dirty_sigma_units(b)).to(dev)
        p = torch.from_numpy(data.psf_of(b).astype(np.float32)).to(dev)
        with torch.no_grad():
            r = reconstruct(d, p, denoiser, schedule, return_data_step=data_step)
        if data_step:
            out[s:s + len(b)] = np.stack([crop_center(t, SHAPE_CROP).cpu().numpy()
                                          for t in r], axis=1)
        else:
            out[s:s + len(b)] = crop_center(r, SHAPE_CROP).cpu().numpy()
    return out


def tune_schedule(data, model_dir, *, n_val=200, lams=(0.03, 0.1, 0.3, 1.0),
                  sigma_mins=(0.1, 0.3, 1.0), sigma_max=5.0, n_iters=(8, 16, 30),
                  base_iter=16, device=None, threads=None, progress=True,
                  command="") -> dict:
    """Choose the HQS schedule by a two-stage grid search on validation galaxies.

    Stage 1: every ``(λ, σ_min)`` at ``base_iter`` iterations; stage 2: the best pair at
    each of ``n_iters``.  The score is the normalised reconstruction error
    ``Σ (ẑ - i)² / Σ i²`` over the 65×65 crops of ``n_val`` validation galaxies; the
    smallest number of iterations within 2 % of the best score wins (inference time is
    proportional to it).  The table goes to ``hqs.json`` with the schedule.
    """
    from tqdm import tqdm

    from .hqs import HQSSchedule
    from .modeldir import load_component, save_schedule

    data = data if isinstance(data, TrainSet) else TrainSet(data)
    _setup(0, threads)
    dev = torch_device(device)
    den, den_info, _ = load_component(model_dir, "denoiser", device=dev)
    idx = data.val[np.linspace(0, len(data.val) - 1, min(n_val, len(data.val))).astype(int)]
    truth = data.true_sigma_units(idx)
    norm = float(np.sum(truth.astype(np.float64) ** 2))

    def score(s):
        rec = reconstruct_set(data, idx, den, s, device=dev)
        return float(np.sum((rec.astype(np.float64) - truth) ** 2) / norm)

    table = []
    grid = [(lam, smin) for lam in lams for smin in sigma_mins if smin <= sigma_max]
    for lam, smin in tqdm(grid, desc="schedule (λ, σ_min)", disable=not progress):
        s = HQSSchedule(n_iter=base_iter, lam=lam, sigma_max=sigma_max, sigma_min=smin)
        table.append({**s.to_dict(), "score": score(s)})
    best = min(table, key=lambda r: r["score"])
    for n in tqdm([n for n in n_iters if n != base_iter], desc="schedule (n_iter)",
                  disable=not progress):
        s = HQSSchedule(n_iter=n, lam=best["lam"], sigma_max=sigma_max,
                        sigma_min=best["sigma_min"])
        table.append({**s.to_dict(), "score": score(s)})
    same = [r for r in table if r["lam"] == best["lam"] and r["sigma_min"] == best["sigma_min"]]
    top = min(r["score"] for r in same)
    pick = min((r for r in same if r["score"] <= 1.02 * top), key=lambda r: r["n_iter"])
    sched = HQSSchedule(**{k: pick[k] for k in ("n_iter", "lam", "sigma_max", "sigma_min")})
    info = {"command": command, "trainset": str(data.path),
            "trainset_seed": int(data.attrs["seed"]), "n_val": len(idx),
            "score": pick["score"], "git_revision": git_revision(),
            "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")}
    save_schedule(model_dir, sched, table, info)
    return {"schedule": sched.to_dict(), "search": table, **info}


def cached_reconstructions(data: TrainSet, model_dir, *, batch=64, device=None,
                           progress=True, data_step=False):
    """HQS reconstructions of the whole training set with the model directory's denoiser
    and schedule, cached in ``MODEL_DIR/checkpoints/reconstructions[-2ch].npy`` (keyed
    by the training set, the schedule and the denoiser's weights); with ``data_step``
    also the last data-consistent images, (n, 2, 65, 65)."""
    from .modeldir import load_component, load_schedule

    dev = torch_device(device)
    den, _, _ = load_component(model_dir, "denoiser", device=dev)
    sched = load_schedule(model_dir)
    ckpt = Path(model_dir) / "checkpoints"
    stem = "reconstructions-2ch" if data_step else "reconstructions"
    cache, key = ckpt / f"{stem}.npy", ckpt / f"{stem}.json"
    ident = {"data": data.fingerprint, "schedule": sched.to_dict(),
             "denoiser": file_sha(Path(model_dir) / "denoiser.pt")}
    if cache.is_file() and key.is_file() and json.loads(key.read_text()) == ident:
        return np.load(cache), sched
    images = reconstruct_set(data, np.arange(len(data)), den, sched, batch=batch,
                             device=dev, progress=progress, data_step=data_step)
    ckpt.mkdir(parents=True, exist_ok=True)
    np.save(cache.with_name(f"{stem}.partial.npy"), images)
    os.replace(cache.with_name(f"{stem}.partial.npy"), cache)
    key.write_text(json.dumps(ident))
    return images, sched


# ------------------------------------------------------------------------ shape net
def train_shape_net(data, out, *, stage="noiseless", steps=2000, batch=64, lr=1e-3, seed=0,
                    arch=None, checkpoint_every=100, device=None, threads=None,
                    progress=True, command="", recon_batch=64,
                    init="shape-net-noiseless", in_channels=None) -> dict:
    """Train the shape network.

    ``stage="noiseless"``: from scratch on the noiseless sky images (σ units) with their
    PSFs.  ``stage="finetune"``: starting from the model directory's ``shape-net.pt``, on
    (HQS reconstruction, PSF) pairs; the reconstructions use the directory's denoiser and
    schedule and are cached in ``MODEL_DIR/checkpoints``.  MSE loss on (e1, e2).
    ``init`` names the weights a finetune starts from: ``shape-net-noiseless`` (default)
    or ``shape-net`` (another cosine cycle on the current network).  ``in_channels``
    (``arch["in_channels"]`` in the noiseless stage) 2 gives the network HQS's last
    data-consistent image beside the reconstruction, 3 also the dirty image
    (:data:`~radioshear.learn.networks.INPUT_CHANNELS`; the noiseless stage shows it the
    sky image in every channel); a finetune with more channels than the network it
    starts from starts from it exactly
    (:meth:`~radioshear.learn.networks.ShapeNet.load_fewer_channels`).
    """
    from .modeldir import load_component
    from .networks import INPUT_CHANNELS, build, shape_inputs

    if stage not in ("noiseless", "finetune"):
        raise ConfigError("--stage", stage, "noiseless or finetune")
    data = data if isinstance(data, TrainSet) else TrainSet(data)
    _setup(seed, threads)
    dev = torch_device(device)
    ae, ae_info, _ = load_component(out, "psf-encoder")
    peaks = data.data["dirty"].max(axis=(1, 2)) / data.sigma(np.arange(len(data)))
    extra = {"stage": stage, "psf_encoder_seconds": ae_info.get("seconds"),
             # inference never extrapolates beyond the brightest training source
             "max_peak_snr": float(np.max(peaks))}
    chans = range(1, len(INPUT_CHANNELS) + 1)
    if in_channels is not None and int(in_channels) not in chans:
        raise ConfigError("--in-channels", in_channels, f"1 to {len(INPUT_CHANNELS)}")
    if stage == "noiseless":
        arch = dict(arch or DEFAULT_ARCH["shape-net"])
        if in_channels is not None:
            arch["in_channels"] = int(in_channels)
        if arch.get("in_channels", 1) not in chans:
            raise ConfigError("--arch in_channels", arch["in_channels"],
                              f"1 to {len(INPUT_CHANNELS)}")
        net = build("shape-net", arch, psf_encoder=ae.encoder).to(dev)
        images = data.true_sigma_units(np.arange(len(data)))
        if arch.get("in_channels", 1) > 1:
            images = np.stack([images] * arch["in_channels"], axis=1)
    else:
        if init not in ("shape-net-noiseless", "shape-net"):
            raise ConfigError("--init", init, "shape-net-noiseless or shape-net")
        net, prev, arch = load_component(out, "shape-net", psf_encoder=ae.encoder, device=dev,
                                         name=init)
        if "members" in arch:
            raise ConfigError("--init", init, f"a single shape network ({out}/{init}.pt is "
                              "an ensemble: fine-tune its members, then `train ensemble`)")
        if in_channels is not None and int(in_channels) != arch.get("in_channels", 1):
            if int(in_channels) < arch.get("in_channels", 1):
                raise ConfigError("--in-channels", in_channels,
                                  f"at least {arch['in_channels']}, the channels of "
                                  f"{init}.pt")
            arch = {**arch, "in_channels": int(in_channels)}
            wider = build("shape-net", arch, psf_encoder=ae.encoder)
            wider.load_fewer_channels(net.state_dict())
            net = wider.to(dev)
        extra["previous_stage"] = prev
        extra["init"] = {"file": f"{init}.pt", "sha256": file_sha(Path(out) / f"{init}.pt")}
        images, sched = cached_reconstructions(data, out, batch=recon_batch, device=dev,
                                               progress=progress,
                                               data_step=arch.get("in_channels", 1) >= 2)
        if arch.get("in_channels", 1) == 3:  # the dirty image: a crop, nothing to cache
            images = np.concatenate(
                (images, data.dirty_sigma_units(np.arange(len(data)), crop=SHAPE_CROP)[:, None]),
                axis=1)
        extra["schedule"] = sched.to_dict()
        extra["denoiser_sha256"] = file_sha(Path(out) / "denoiser.pt")
    # the shape network's file does not hold the frozen PSF encoder: record which one
    extra["psf_encoder_sha256"] = file_sha(Path(out) / "psf-encoder.pt")
    extra["in_channels"] = int(arch.get("in_channels", 1))
    psfs = crop_center(data.data["psf"], SHAPE_CROP).astype(np.float32)
    pt = data.data["pointing"]
    g = data.data["g"].astype(np.float32)
    net.to(dev)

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

    params = [p for p in net.parameters() if p.requires_grad]
    kind = "shape-net"
    loop = _Loop(kind, net, params, out=out, steps=steps, lr=lr, seed=seed,
                 checkpoint_every=checkpoint_every, device=dev, progress=progress,
                 identity=_identity(kind, data, arch, steps, batch, lr, seed,
                                    {"stage": stage, "schedule": extra.get("schedule"),
                                     "denoiser": extra.get("denoiser_sha256"),
                                     "init": extra.get("init"),
                                     "in_channels": arch.get("in_channels", 1)}),
                 ckpt_name=f"shape-net-{stage}" + ("-continued" if init == "shape-net" else ""))
    loop.run(batch_loss, val_loss)
    # the noiseless stage is also kept as shape-net-noiseless.pt, where every finetune
    # starts from (so a repeated finetune never starts from an already finetuned net)
    name = f"shape-net-{stage}" + ("-continued" if init == "shape-net" else "")
    return loop.finish(out, arch, data, command, {**extra, "batch": batch}, files=[name])


# ------------------------------------------------------------------------- ensemble
#: Files every member of an ensemble must share byte for byte (and that the ensemble's
#: directory gets from the first member).
SHARED_PARTS = ("denoiser.pt", "psf-encoder.pt", "hqs.json")


def make_ensemble(members, out, *, command="") -> dict:
    """Combine the shape networks of model directories ``members`` into ``out``.

    The members must share the denoiser, the PSF encoder and the HQS schedule (the same
    files, byte for byte: the same reconstructions and PSF features); their shape
    networks typically differ in seed or training data.  ``out`` gets the shared parts,
    ``shape-net.pt`` (a :class:`~radioshear.learn.networks.ShapeNetEnsemble`, the mean of
    the members' estimates) and the first member's manifest with the ensemble's entry.
    """
    import shutil

    from .modeldir import check_trained_with, load_component, save_component

    dirs = [Path(m) for m in members]
    if len(dirs) < 2:
        raise ConfigError("--members", ",".join(map(str, members)),
                          "two or more model directories")
    o = Path(out)
    if any(o.resolve() == d.resolve() for d in dirs):
        raise ConfigError("--out", str(out), "a directory that is not one of the members "
                          "(their shape-net.pt would be overwritten)")
    for d in dirs:
        for part in SHARED_PARTS:
            if not (d / part).is_file():
                raise DatasetError(f"ensemble member {d}: {part} not found")
    ref = {part: file_sha(dirs[0] / part) for part in SHARED_PARTS}
    for d in dirs[1:]:
        for part in SHARED_PARTS:
            if file_sha(d / part) != ref[part]:
                raise DatasetError(f"ensemble member {d}: {part} differs from {dirs[0]}'s "
                                   "(members must share the denoiser, PSF encoder and "
                                   "schedule)")
    ae, _, _ = load_component(dirs[0], "psf-encoder")
    nets, infos, archs = [], [], []
    for d in dirs:
        net, info, arch = load_component(d, "shape-net", psf_encoder=ae.encoder)
        if "members" in arch:
            raise DatasetError(f"ensemble member {d}: shape-net.pt is itself an ensemble")
        check_trained_with(d, info, f"ensemble member {d}")
        if archs and arch.get("in_channels", 1) != archs[0].get("in_channels", 1):
            raise DatasetError(f"ensemble member {d}: in_channels "
                               f"{arch.get('in_channels', 1)}, {dirs[0]} has "
                               f"{archs[0].get('in_channels', 1)}")
        nets.append(net)
        infos.append({**info, "model_dir": str(d), "sha256": file_sha(d / "shape-net.pt")})
        archs.append(arch)
    from .networks import build, load_weights

    ens = build("shape-net", {"members": archs}, psf_encoder=ae.encoder)
    for dst, src in zip(ens.members, nets, strict=True):
        load_weights(dst, src.state_dict(), kind="shape-net", where="ensemble member")
    ens.eval()
    o.mkdir(parents=True, exist_ok=True)
    for part in (*SHARED_PARTS, "manifest.json"):
        if (dirs[0] / part).is_file():  # (a member without a manifest gets a new one)
            shutil.copyfile(dirs[0] / part, o / part)
    first = infos[0]
    info = {"command": command, "stage": "ensemble", "members": infos,
            "git_revision": git_revision(),
            "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
            **{k: first.get(k) for k in ("schedule", "image_size", "pixel_scale_arcsec",
                                         "in_channels")},
            "denoiser_sha256": ref["denoiser.pt"],
            "psf_encoder_sha256": ref["psf-encoder.pt"]}
    for k in ("schedule", "image_size", "pixel_scale_arcsec"):
        if any(i.get(k) != first.get(k) for i in infos):
            raise DatasetError(f"ensemble members disagree on {k}: "
                               f"{[i.get(k) for i in infos]}")
    caps = [i["max_peak_snr"] for i in infos if i.get("max_peak_snr")]
    info["max_peak_snr"] = min(caps) if caps else None  # never beyond any member's set
    save_component(o, "shape-net", ens, {"members": archs}, info)  # updates the manifest
    return info
