"""The HQS schedule search and the reconstructions a shape-net finetune trains on."""

from __future__ import annotations

import datetime
import json
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_path, write_json
from ..provenance import git_revision
from . import require_torch, torch_device
from .loop import TrainingParams, setup
from .modeldir import file_sha
from .trainset import SHAPE_CROP, TrainSet, crop_center

torch = require_torch()

__all__ = ["reconstruct_set", "tune_schedule", "cached_reconstructions"]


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
    setup(TrainingParams(seed=0, threads=threads))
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
    with atomic_path(cache) as tmp, open(tmp, "wb") as fh:
        np.save(fh, images)
    write_json(key, ident)
    return images, sched
