"""``radioshear train``: simulate DeepShape's training set and train its parts.

The order (each step reads what the previous ones wrote into ``MODEL_DIR``)::

    radioshear train data        --out TRAIN --pointings 250 --per-pointing 40 --seed 7
    radioshear train denoiser    --data TRAIN --out MODEL_DIR
    radioshear train psf-encoder --data TRAIN --out MODEL_DIR
    radioshear train schedule    --data TRAIN --out MODEL_DIR    # HQS parameter search
    radioshear train shape-net   --data TRAIN --out MODEL_DIR --stage noiseless
    radioshear train shape-net   --data TRAIN --out MODEL_DIR --stage finetune
    radioshear train ensemble    --members DIR_A,DIR_B --out MODEL_DIR    # optional

Every step shows progress, checkpoints, resumes when run again with the same arguments,
and uses the GPU when PyTorch sees one (``--device cpu`` forces the CPU).
"""

from __future__ import annotations

import json

from ..errors import ConfigError
from .args import command, int_arg, json_object, load_config

__all__ = ["add_parsers", "STEPS"]

STEPS = ("data", "denoiser", "psf-encoder", "schedule", "shape-net", "ensemble")


def add_parsers(sub) -> None:
    """Register ``train``."""
    t = command(sub, "train", _train, aliases={"n_pointings": "--pointings"},
                help="DeepShape: training set, denoiser, PSF encoder, HQS schedule, "
                     "shape network")
    t.add_argument("what", choices=STEPS, help="what to make")
    t.add_argument("--data", help="training-set directory (from `radioshear train data`)")
    t.add_argument("--out", required=True, help="training-set directory (data) or model "
                   "directory (everything else)")
    t.add_argument("--seed", type=int_arg(0), default=None,
                   help="seed of the training set (data, default 7) or of the training (0)")
    t.add_argument("--config", help="TOML simulation configuration (data)")
    t.add_argument("--pointings", type=int_arg(1), default=250, help="data: pointings (250)")
    t.add_argument("--per-pointing", type=int_arg(1), default=40,
                   help="data: galaxies per pointing (40)")
    t.add_argument("--steps", type=int_arg(1), help="optimiser steps")
    t.add_argument("--batch", type=int_arg(1), help="batch size")
    t.add_argument("--lr", type=float, help="learning rate (cosine decay to lr/100)")
    t.add_argument("--arch", type=json_object,
                   help="JSON object of architecture arguments (denoiser, psf-encoder, "
                        "shape-net noiseless stage), default "
                        "radioshear.learn.training.DEFAULT_ARCH")
    t.add_argument("--stage", choices=("noiseless", "finetune"), default="noiseless",
                   help="shape-net: training stage (noiseless first, then finetune)")
    t.add_argument("--init", default="shape-net-noiseless",
                   choices=("shape-net-noiseless", "shape-net"),
                   help="shape-net finetune: start from the noiseless stage (default) or "
                        "continue from the current shape-net.pt")
    t.add_argument("--in-channels", type=int, choices=(1, 2, 3),
                   help="shape-net: images the galaxy branch reads: 1, the reconstruction; "
                        "2, also HQS's last data-consistent image; 3, also the dirty image "
                        "(a finetune from a network with fewer channels starts from it "
                        "exactly)")
    t.add_argument("--members", help="ensemble: comma-separated model directories that share "
                   "the denoiser, PSF encoder and schedule; their shape networks are "
                   "averaged")
    t.add_argument("--n-val", type=int_arg(1), default=200,
                   help="schedule: validation galaxies scored per schedule (200)")
    t.add_argument("--device", help="torch device (default: cuda if available, else cpu)")
    t.add_argument("--threads", type=int_arg(1), help="torch CPU threads")
    t.add_argument("--checkpoint-every", type=int_arg(1), default=100)
    t.add_argument("--no-progress", action="store_true")


def _data(a) -> int:
    from ..learn.trainset import make_trainset

    path = make_trainset(a.out, n_pointings=a.pointings, per_pointing=a.per_pointing,
                         seed=7 if a.seed is None else a.seed, cfg=load_config(a.config),
                         command=a.command_line, progress=not a.no_progress)
    print(f"wrote {path} ({a.pointings * a.per_pointing} galaxies)")
    return 0


def _ensemble(a) -> int:
    from ..learn.ensemble import make_ensemble

    if not a.members:
        raise ConfigError("members", None, "comma-separated model directories")
    info = make_ensemble([m for m in a.members.split(",") if m], a.out,
                         command=a.command_line)
    print(json.dumps({"members": [m["model_dir"] for m in info["members"]], "out": a.out}))
    return 0


def _train(a) -> int:
    if a.what == "data":
        return _data(a)
    if a.what == "ensemble":
        return _ensemble(a)
    if not a.data:
        raise ConfigError("data", None, f"a training-set directory for `train {a.what}`")
    from ..learn import training

    if a.what == "schedule":
        res = training.tune_schedule(a.data, a.out, n_val=a.n_val, device=a.device,
                                     threads=a.threads, progress=not a.no_progress,
                                     command=a.command_line)
        print(json.dumps({"schedule": res["schedule"], "score": res["score"]}))
        return 0
    lr = {} if a.lr is None else {"lr": a.lr}
    arch = None if a.arch is None else {**training.DEFAULT_ARCH[a.what], **a.arch}
    params = training.TrainingParams(
        steps=a.steps, batch=a.batch, **lr, seed=0 if a.seed is None else a.seed, arch=arch,
        checkpoint_every=a.checkpoint_every, device=a.device, threads=a.threads,
        progress=not a.no_progress, command=a.command_line)
    if a.what == "denoiser":
        info = training.train_denoiser(a.data, a.out, params)
    elif a.what == "psf-encoder":
        info = training.train_psf_encoder(a.data, a.out, params)
    else:
        info = training.train_shape_net(a.data, a.out, params, stage=a.stage, init=a.init,
                                        in_channels=a.in_channels)
    print(json.dumps({k: info[k] for k in ("steps", "seconds", "final_train_loss",
                                            "final_val_loss")}))
    return 0
