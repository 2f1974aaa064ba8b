"""DeepShape inference speed on one CPU core: HQS reconstruction and shape network.

Usage (one core, as in RESULTS.md)::

    OMP_NUM_THREADS=1 taskset -c 0 .venv/bin/python benchmarks/bench_deepshape.py \
        --data DATASET [--model DIR] [--n 128]

Loads ``--n`` sources of a ``radioshear simulate`` dataset, then times, per batch size,
the whole method (``DeepShape.measure_many``: normalisation, HQS, shape network) and its
two stages separately; prints a Markdown table of median seconds per source.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--model")
    p.add_argument("--n", type=int, default=128)
    p.add_argument("--batches", default="1,16,64")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--figure", help="also draw dirty / reconstruction / truth of 4 sources "
                   "(PNG)")
    a = p.parse_args()

    import torch

    from radioshear.io.dataset import Dataset
    from radioshear.learn.hqs import reconstruct
    from radioshear.learn.networks import shape_inputs
    from radioshear.learn.trainset import SHAPE_CROP, crop_center
    from radioshear.methods import get_method

    torch.set_num_threads(1)
    ds = Dataset(a.data)
    obs = [ds.observation(i) for i in range(a.n)]
    rows = []
    for b in [int(x) for x in a.batches.split(",")]:
        m = get_method("deepshape", model=a.model, batch_size=b, device="cpu")
        m.measure_many(obs[:b])  # load the model, warm up
        model = m.model
        whole, rec, net = [], [], []
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            m.measure_many(obs)
            whole.append((time.perf_counter() - t0) / len(obs))
            tr = tn = 0.0
            for s in range(0, len(obs), b):
                grp = obs[s:s + b]
                d = torch.from_numpy(np.stack([o.dirty / o.noise_rms for o in grp])
                                     .astype(np.float32))
                psf = torch.from_numpy(np.stack([o.psf_n for o in grp]).astype(np.float32))
                with torch.no_grad():
                    t1 = time.perf_counter()
                    nc = model.shape_net.in_channels
                    r = reconstruct(d, psf, model.denoiser, model.schedule,
                                    return_data_step=nc >= 2)
                    t2 = time.perf_counter()
                    ims = (r if nc >= 2 else (r,)) + ((d,) if nc == 3 else ())
                    x, ex = shape_inputs(*(crop_center(t, SHAPE_CROP) for t in ims))
                    model.shape_net(x, crop_center(psf, SHAPE_CROP)[:, None], ex)
                    t3 = time.perf_counter()
                tr += t2 - t1
                tn += t3 - t2
            rec.append(tr / len(obs))
            net.append(tn / len(obs))
        rows.append((b, np.median(whole), np.median(rec), np.median(net)))
    sched = model.schedule
    print(f"DeepShape inference, {a.n} sources of {a.data}; HQS {sched.n_iter} iterations; "
          f"{platform.machine()}, torch threads {torch.get_num_threads()}, affinity "
          f"{sorted(os.sched_getaffinity(0))}, load {os.getloadavg()[0]:.2f}\n")
    if a.figure:
        _figure(obs[:4], model, a.figure)
    print("| batch | whole method [s/source] | HQS reconstruction | shape network |")
    print("|---|---|---|---|")
    for b, w, r, n in rows:
        print(f"| {b} | {w:.4f} | {r:.4f} | {n:.4f} |")


def _figure(obs, model, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from radioshear.learn.hqs import reconstruct
    from radioshear.learn.trainset import SHAPE_CROP, crop_center

    d = torch.from_numpy(np.stack([o.dirty / o.noise_rms for o in obs]).astype(np.float32))
    psf = torch.from_numpy(np.stack([o.psf_n for o in obs]).astype(np.float32))
    with torch.no_grad():
        z = crop_center(reconstruct(d, psf, model.denoiser, model.schedule), SHAPE_CROP)
    fig, axes = plt.subplots(len(obs), 3, figsize=(7.5, 2.5 * len(obs)))
    for k, o in enumerate(obs):
        true = crop_center(o.true_image / o.noise_rms, SHAPE_CROP)
        panels = (crop_center(d[k].numpy(), SHAPE_CROP), z[k].numpy(), true)
        for ax, img, title in zip(axes[k], panels, ("dirty / σ", "HQS reconstruction",
                                                     "true sky / σ"), strict=True):
            im = ax.imshow(img, origin="lower", cmap="magma")
            ax.set(xticks=[], yticks=[], title=title if k == 0 else "")
            fig.colorbar(im, ax=ax, fraction=0.046)
        cat = o.catalogue or {}
        axes[k, 0].set_ylabel(f"g = ({cat.get('g1', np.nan):+.2f}, {cat.get('g2', np.nan):+.2f})")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    main()
