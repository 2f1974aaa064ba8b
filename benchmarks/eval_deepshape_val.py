"""DeepShape on validation galaxies of a training set: RMSE, ρ and time, per rotation count.

Usage (the figures for model versions in RESULTS.md and the issue note)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/eval_deepshape_val.py TRAIN MODEL_DIR 1,4

Takes every fourth validation galaxy of ``TRAIN/trainset.h5`` (250 of them for the shipped
set), builds their observations (dirty image, the pointing's PSF in a 2N frame, noise RMS)
and measures them with ``deepshape`` at each ``rotations`` value.
"""

from __future__ import annotations

import sys
import time

import numpy as np


def main() -> None:
    import torch

    from radioshear.learn.trainset import TrainSet
    from radioshear.methods import get_method
    from radioshear.metrics import shape_metrics
    from radioshear.observation import Observation

    train, model = sys.argv[1], sys.argv[2]
    rotations = [int(r) for r in (sys.argv[3] if len(sys.argv) > 3 else "1,4").split(",")]
    torch.set_num_threads(1)
    t = TrainSet(train)
    idx = t.val[::4][:250]
    obs = []
    for i in idx:
        p = int(t.data["pointing"][i])
        n = t.data["psf"].shape[-1]
        psf2 = np.zeros((2 * n, 2 * n))
        psf2[n // 2:n // 2 + n, n // 2:n // 2 + n] = t.data["psf"][p]
        obs.append(Observation(source_id=int(i), dirty=t.data["dirty"][i].astype(float),
                               psf=psf2, pixel_scale_arcsec=0.143, ra_rad=0.0,
                               dec_rad=float(t.data["dec_rad"][p]),
                               noise_rms=float(t.data["noise_rms"][p])))
    g = t.data["g"][idx]
    for rot in rotations:
        m = get_method("deepshape", model=model, rotations=rot, device="cpu")
        t0 = time.perf_counter()
        res = m.measure_many(obs)
        dt = (time.perf_counter() - t0) / len(obs)
        met = shape_metrics(g, [[r.e1, r.e2] for r in res], [r.flag for r in res],
                            [r.seconds for r in res])
        rmse, rho = np.array(met["rmse"]), np.array(met["pearson"])
        print(f"rotations {rot}: RMSE {rmse.round(4)}, rho {np.round(rho, 4)}, "
              f"{dt:.3f} s/source ({len(obs)} validation galaxies)")


if __name__ == "__main__":
    main()
