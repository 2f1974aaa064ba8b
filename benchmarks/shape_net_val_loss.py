"""Validation loss of shape networks on a training set's validation split.

The loss is the finetune's (Σ over both components of the squared error, no mirror),
on the cached HQS reconstructions, so that networks finetuned on different training
sets compare on the same galaxies::

    .venv/bin/python benchmarks/shape_net_val_loss.py TRAIN CACHE MODEL_DIR [MODEL_DIR ...]

``CACHE`` is a ``reconstructions-2ch.npy`` of ``TRAIN`` made with the models' denoiser
and schedule (``MODEL/checkpoints/`` of a two- or three-channel finetune on ``TRAIN``).
"""

from __future__ import annotations

import sys


def main() -> None:
    import numpy as np
    import torch

    from radioshear.learn.modeldir import load_component
    from radioshear.learn.networks import shape_inputs
    from radioshear.learn.trainset import SHAPE_CROP, TrainSet, crop_center

    if len(sys.argv) < 4:
        sys.exit(__doc__)
    torch.set_num_threads(1)
    data = TrainSet(sys.argv[1])
    cache = np.load(sys.argv[2], mmap_mode="r")
    if cache.shape[:2] != (len(data), 2):
        sys.exit(f"shape_net_val_loss: {sys.argv[2]}: shape {cache.shape}, expected "
                 f"({len(data)}, 2, {SHAPE_CROP}, {SHAPE_CROP}) (two-channel reconstructions "
                 f"of {sys.argv[1]})")
    vi = data.val
    rec = np.asarray(cache[vi])
    dirty = data.dirty_sigma_units(vi, crop=SHAPE_CROP)
    psf = crop_center(data.data["psf"], SHAPE_CROP).astype(np.float32)[data.data["pointing"][vi]]
    g = torch.from_numpy(data.data["g"][vi].astype(np.float32))
    images = [torch.from_numpy(rec[:, 0]), torch.from_numpy(rec[:, 1]), torch.from_numpy(dirty)]
    for md in sys.argv[3:]:
        ae, _, _ = load_component(md, "psf-encoder")
        net, _, arch = load_component(md, "shape-net", psf_encoder=ae.encoder)
        nc = arch.get("in_channels", 1)
        with torch.no_grad():
            x, ex = shape_inputs(*images[:nc])
            e = torch.cat([net(x[s:s + 256], torch.from_numpy(psf[s:s + 256, None]),
                               ex[s:s + 256]) for s in range(0, len(vi), 256)])
        print(f"{md}: {nc} channel(s), validation loss {float((e - g).pow(2).sum(1).mean()):.4e} "
              f"on {len(vi)} galaxies of {sys.argv[1]}")


if __name__ == "__main__":
    main()
