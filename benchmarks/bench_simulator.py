"""Simulator benchmark: seconds per source (visibility and fast paths), the shared-PSF fast
image path per galaxy, dataset bytes per source, noise level and tile independence.

Run on one core (the figures in RESULTS.md were made this way)::

    taskset -c 0 .venv/bin/python benchmarks/bench_simulator.py [--n 12] [--json out.json]

Every stage runs single-threaded (ducc0 ``nthreads=1``, scipy.fft ``workers=1``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from radioshear.config import SimulationConfig  # noqa: E402
from radioshear.imaging import PointingImager, psf_image, tile_correlation  # noqa: E402
from radioshear.population import draw_galaxy, render_galaxy  # noqa: E402
from radioshear.simulate import simulate_source  # noqa: E402
from radioshear.telescope import instrument  # noqa: E402


def _median_time(fn, n):
    times = []
    for i in range(n):
        t = time.perf_counter()
        fn(i)
        times.append(time.perf_counter() - t)
    return float(np.median(times)), float(np.mean(times))


def bench_paths(cfg, n):
    simulate_source(0, 1, cfg, path="visibility")  # warm caches (layout, imports)
    out = {}
    for path in ("visibility", "fast"):
        med, mean = _median_time(lambda i, p=path: simulate_source(i, 1, cfg, path=p), n)
        out[path] = {"median_s": med, "mean_s": mean}
    med, mean = _median_time(
        lambda i: simulate_source(i, 1, cfg, path="visibility", keep_visibilities=True), n)
    out["visibility+keep"] = {"median_s": med, "mean_s": mean}
    return out


def bench_shared_psf(cfg, n_gal, gap):
    """One pointing (a shear field), many galaxies: render + PSF convolution + noise tile."""
    img = cfg.imaging
    inst = instrument(cfg.telescope)
    cov = inst.coverage(np.deg2rad(-30.0))
    sigma = inst.sigma_rows()
    t = time.perf_counter()  # the one imaging step: weights, 2N PSF, lag PSF, noise RMS
    imager = PointingImager(cov.uvw_m, inst.freq_hz, sigma, img)
    conv = imager.operator
    t_psf = time.perf_counter() - t
    w = imager.weights
    tiler = imager.noise_tiler(big=3072, gap=gap)
    rng = np.random.default_rng(0)
    t = time.perf_counter()
    tiles = tiler.tiles(rng, tiler.tiles_per_image * 2)
    t_noise = (time.perf_counter() - t) / len(tiles)
    gals = [draw_galaxy(rng, cfg.population) for _ in range(n_gal)]
    t = time.perf_counter()
    models = [render_galaxy(g, image_size=img.image_size,
                            pixel_scale_arcsec=img.pixel_scale_arcsec) for g in gals]
    t_render = (time.perf_counter() - t) / n_gal
    t = time.perf_counter()
    for k, m in enumerate(models):
        _ = conv(m) + tiles[k % len(tiles)]
    t_conv = (time.perf_counter() - t) / n_gal
    t = time.perf_counter()
    batch = conv(np.stack(models))
    t_conv_batch = (time.perf_counter() - t) / n_gal
    assert batch.shape == (n_gal, img.image_size, img.image_size)
    # tile independence on the full array: covariance = PSF with weights w² σ²
    cov_psf = psf_image(cov.uvw_m, inst.freq_hz, w**2 * sigma[:, None] ** 2,
                        npix=4 * (2 * img.image_size + gap), pixel_scale_rad=img.pixel_scale_rad,
                        epsilon=1e-6)
    rho = tile_correlation(cov_psf, tile=img.image_size, pitch=img.image_size + gap)
    c = cov_psf.shape[0] // 2
    prof = np.abs(cov_psf[c, c:] / cov_psf[c, c])
    lag_1pct = int(np.nonzero(prof > 0.01)[0].max()) + 1 if np.any(prof > 0.01) else 0
    return {"psf_setup_s": t_psf, "render_ms": 1e3 * t_render, "convolve_ms": 1e3 * t_conv,
            "convolve_batched_ms": 1e3 * t_conv_batch, "noise_tile_ms": 1e3 * t_noise,
            "tiles_per_noise_image": tiler.tiles_per_image, "gap_px": gap,
            "imaging_ms": 1e3 * (t_conv + t_noise),
            "total_ms": 1e3 * (t_render + t_conv + t_noise),
            "max_tile_correlation": rho, "last_lag_above_1pct_px": lag_1pct}


def bench_bytes(cfg, n):
    from radioshear.pipeline import SimulationRun, simulate_dataset

    root = Path(tempfile.mkdtemp(prefix="rs-bench-"))
    try:
        simulate_dataset(SimulationRun(out=root / "d", n=n, seed=0, config=cfg, shard_size=n,
                                       progress=False))
        size = sum(p.stat().st_size for p in (root / "d").rglob("*") if p.is_file())
        return size / n
    finally:
        shutil.rmtree(root)


def bench_noise(cfg):
    out = {}
    for dec in (-60.0, -30.0, 0.0):
        from radioshear.simulate import observe

        obs, _ = observe(np.zeros((128, 128)), dec_rad=np.deg2rad(dec), tel=cfg.telescope,
                         img=cfg.imaging, noise_rng=np.random.default_rng(1))
        out[f"{dec:+.0f}"] = {"exact_uJy": obs.noise_rms * 1e6,
                              "empirical_uJy": float(obs.dirty.std() * 1e6)}
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=12, help="sources per timing")
    ap.add_argument("--gap", type=int, default=32, help="guard pixels between noise tiles")
    ap.add_argument("--json", help="write the figures here as JSON")
    a = ap.parse_args()
    cfg = SimulationConfig()
    res = {"machine": f"{platform.node()} {platform.processor() or platform.machine()}, "
                      f"{os.cpu_count()} cores, affinity {sorted(os.sched_getaffinity(0))}",
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "n_visibilities": int(instrument(cfg.telescope).coverage(0.0).nrow)}
    res["per_source"] = bench_paths(cfg, a.n)
    res["shared_psf"] = bench_shared_psf(cfg, 200, a.gap)
    res["bytes_per_source"] = bench_bytes(cfg, 8)
    res["noise"] = bench_noise(cfg)
    print(json.dumps(res, indent=2))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
