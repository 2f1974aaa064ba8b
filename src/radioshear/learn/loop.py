"""The training loop every DeepShape training shares, and its parameters.

Every training is a loop of ``steps`` optimiser steps; step ``t`` draws its batch from
``numpy.random.default_rng([seed, t])``, so an interrupted training resumed from its
checkpoint (written every ``checkpoint_every`` steps to ``MODEL_DIR/checkpoints``)
continues exactly where it stopped.  The learning rate follows a cosine from ``lr`` to
``lr / 100``.  Each training writes ``MODEL_DIR/{kind}.pt`` (weights + provenance),
``{kind}-history.json`` and the training curve ``{kind}-curve.png``.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import time
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..io.atomic import atomic_path, write_json
from ..provenance import git_revision
from . import require_torch
from .trainset import TrainSet

torch = require_torch()

__all__ = ["TrainingParams", "TrainingLoop", "DEFAULT_ARCH", "DEFAULT_STEPS",
           "plot_curve", "identity", "setup"]

#: Architectures of the shipped model (small enough to train on two CPU cores).
DEFAULT_ARCH = {
    "denoiser": {"nc": [16, 32, 64, 128], "nb": 1, "scale": 10.0},
    "psf-encoder": {"width": 4, "n_scalar": 8, "n_spin2": 4, "hidden": 256},
    "shape-net": {"width": 6, "n_scalar": 16, "n_spin2": 8, "hidden": 128},
}
#: Default (steps, batch) of each training.
DEFAULT_STEPS = {"denoiser": (3000, 32), "psf-encoder": (1500, 32), "shape-net": (2000, 64)}


def _positive_int(name, value, *, optional=False):
    if optional and value is None:
        return
    if not (isinstance(value, (int, np.integer)) and not isinstance(value, bool)
            and value >= 1):
        raise ConfigError(name, value, "an integer >= 1")


@dataclasses.dataclass(frozen=True, kw_only=True)
class TrainingParams:
    """The optimiser loop's parameters, shared by every training.

    Parameters
    ----------
    steps, batch : int, optional
        Optimiser steps and batch size; None: the kind's default (:data:`DEFAULT_STEPS`).
    lr : float
        Peak learning rate (cosine decay to ``lr / 100``), > 0.
    seed : int
        Seed of the batches (step ``t`` draws from ``default_rng([seed, t])``), >= 0.
    arch : dict, optional
        Architecture arguments of :func:`radioshear.learn.networks.build`; None: the
        kind's :data:`DEFAULT_ARCH` (a finetune reads the network's own).
    checkpoint_every : int
        Steps between checkpoints (and validation losses), >= 1.
    device : str, optional
        Torch device (default: CUDA when available, else the CPU).
    threads : int, optional
        Torch CPU threads.
    progress : bool
        A progress bar on stderr.
    command : str
        The command line, recorded in the model's provenance.
    """

    steps: int | None = None
    batch: int | None = None
    lr: float = 1e-3
    seed: int = 0
    arch: dict | None = None
    checkpoint_every: int = 100
    device: str | None = None
    threads: int | None = None
    progress: bool = True
    command: str = ""

    def __post_init__(self):
        _positive_int("steps", self.steps, optional=True)
        _positive_int("batch", self.batch, optional=True)
        if not (isinstance(self.lr, (int, float)) and not isinstance(self.lr, bool)
                and math.isfinite(self.lr) and self.lr > 0):
            raise ConfigError("lr", self.lr, "a positive number")
        if not (isinstance(self.seed, (int, np.integer)) and not isinstance(self.seed, bool)
                and self.seed >= 0):
            raise ConfigError("seed", self.seed, "a non-negative integer")
        if self.arch is not None and not isinstance(self.arch, dict):
            raise ConfigError("arch", self.arch, "a mapping of architecture arguments")
        _positive_int("checkpoint_every", self.checkpoint_every)
        _positive_int("threads", self.threads, optional=True)

    def resolved(self, kind: str) -> TrainingParams:
        """A copy with the defaults of ``kind`` filled in (steps, batch, arch)."""
        steps, batch = DEFAULT_STEPS[kind]
        return dataclasses.replace(
            self, steps=steps if self.steps is None else self.steps,
            batch=batch if self.batch is None else self.batch,
            arch=dict(self.arch or DEFAULT_ARCH[kind]))


class TrainingLoop:
    """Checkpointed optimiser loop shared by every training (module docstring)."""

    def __init__(self, kind, net, weights, *, out, params: TrainingParams, device, identity,
                 ckpt_name=None):
        self.kind, self.net, self.out = kind, net, Path(out)
        self.steps, self.lr, self.seed = int(params.steps), float(params.lr), int(params.seed)
        self.every = max(1, int(params.checkpoint_every))
        self.device, self.progress = device, params.progress
        self.opt = torch.optim.Adam(weights, lr=self.lr)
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
        with atomic_path(self.ckpt) as tmp:
            torch.save({"identity": self.identity, "net": self.net.state_dict(),
                        "opt": self.opt.state_dict(), "step": step, "history": self.history,
                        "seconds": self.seconds}, tmp)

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
        write_json(out / f"{stem}-history.json", self.history, indent=1, sort_keys=False)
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
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def identity(kind: str, data, arch: dict, params: TrainingParams, extra=None) -> str:
    """The key a checkpoint is resumed by: training set, architecture, steps, batch,
    learning rate, seed (and ``extra``)."""
    return json.dumps({"kind": kind, "data": data.fingerprint, "arch": arch,
                       "steps": params.steps, "batch": params.batch, "lr": params.lr,
                       "seed": params.seed, **(extra or {})}, sort_keys=True, default=str)


def setup(params: TrainingParams):
    """Seed torch and set its CPU threads."""
    torch.manual_seed(int(params.seed))
    if params.threads:
        torch.set_num_threads(int(params.threads))


