"""lensfit's fast visibility path (issue 14) against the full path, galaxy by galaxy.

``noise-free``: the galaxies of shear fields (the shear runs' own draws: field seeds,
rings, ±γ), each measured noise-free on both paths -- the full path predicts all
1,853,376 visibilities and reduces them, the fast path sums the model into the cells --
and the differences reported in units of each estimate's σ (the issue's criterion: ≤ 1e-3
σ_e); also the seconds per image of each path's pieces.  M and C of the two paths on
noisy data come from ``bench_shear.py bias --vis-path cells|full``.

    .venv/bin/python benchmarks/bench_fastpath.py noise-free --fields 12 --per-field 8

Single-threaded (ducc0 ``nthreads=1``, BLAS threads 1).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402


def noise_free(a) -> None:
    from radioshear.config import load_config
    from radioshear.methods import get_method
    from radioshear.simulate import FieldPointing, draw_field, field_members, lensed_model
    from radioshear.telescope import instrument

    cfg = load_config(a.config)
    lf = get_method("lensfit", both=False)
    inst = instrument(cfg.telescope)
    rows = []
    t_fast = t_full = t_setup_fast = t_setup_full = 0.0
    for f in range(a.fields):
        draw = draw_field(f, seed=a.seed, cfg=cfg, shear_max=0.1)
        t0 = time.perf_counter()
        cov = inst.coverage(draw.dec_rad)
        path = lf.fast_pointing(uvw_m=cov.uvw_m, freq_hz=inst.freq_hz, sigma=inst.sigma_rows(),
                                pixel_scale_arcsec=cfg.imaging.pixel_scale_arcsec,
                                image_size=cfg.imaging.image_size)
        t1 = time.perf_counter()
        fp = FieldPointing(cfg, draw.dec_rad, ra_rad=draw.ra_rad, visibilities=True)
        zero = np.zeros((cov.uvw_m.shape[0], len(inst.freq_hz)), complex)
        t2 = time.perf_counter()
        t_setup_fast += t1 - t0
        t_setup_full += t2 - t1
        for _unit, _member, g in field_members(draw, cfg, per_field=a.per_field, ring=2):
            for s in (1, -1):
                model = lensed_model(g, cfg, (s * draw.gamma[0], s * draw.gamma[1]))
                t0 = time.perf_counter()
                fast, snr = path.measure(model, None)
                t1 = time.perf_counter()
                obs, snr_full = fp.observe_galaxy(model, zero)
                full = lf.measure(obs)
                t2 = time.perf_counter()
                t_fast += t1 - t0
                t_full += t2 - t1
                rows.append((fast.e1, fast.e2, full.e1, full.e2, full.e1_err, full.e2_err,
                             fast.flag, full.flag, snr, snr_full, g.hlr_arcsec, g.sersic_n,
                             s * draw.gamma[0], s * draw.gamma[1]))
    r = np.array(rows, float)
    ok = (r[:, 6] == 0) & (r[:, 7] == 0)
    d1 = np.abs(r[ok, 0] - r[ok, 2]) / r[ok, 4]
    d2 = np.abs(r[ok, 1] - r[ok, 3]) / r[ok, 5]
    dsnr = r[:, 8] / r[:, 9] - 1
    n = len(r)
    # what the cell-level expansion costs in M: the slope of (fast - full) on the applied
    # shear, from the ±γ images of each galaxy (rows in +, - order)
    de = r[:, 0:2] - r[:, 2:4]
    gam = r[:, 12:14]
    both = ok[0::2] & ok[1::2]
    dm = [float(np.sum((de[0::2, a] - de[1::2, a])[both] * gam[0::2, a][both])
                / np.sum(2 * gam[0::2, a][both] ** 2)) for a in range(2)]
    print(f"### Fast path against full path, noise-free ({n} galaxy images: {a.fields} fields "
          f"x {a.per_field} galaxies x ±γ, seed {a.seed}, config {a.config or 'default'})\n")
    print(f"Command: `.venv/bin/python benchmarks/bench_fastpath.py noise-free --fields "
          f"{a.fields} --per-field {a.per_field} --seed {a.seed}"
          + (f" --config {a.config}" if a.config else "") + "`; "
          f"{platform.node()}, {os.cpu_count()} cores, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, load average "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}.\n")
    print("| quantity | median | max |\n|---|---|---|")
    print(f"| abs(Δe1) / σ(e1) | {np.median(d1):.2e} | {d1.max():.2e} |")
    print(f"| abs(Δe2) / σ(e2) | {np.median(d2):.2e} | {d2.max():.2e} |")
    print(f"| SNR fast / full - 1 | {np.median(dsnr):.2e} | {dsnr.min():.2e} (min) |")
    print(f"\nWhat the expansion costs in M (slope of fast - full on the applied shear): "
          f"ΔM₁ = {dm[0]:+.1e}, ΔM₂ = {dm[1]:+.1e}.")
    print(f"\nFlags: fast {int(np.sum(r[:, 6] != 0))}, full {int(np.sum(r[:, 7] != 0))}, "
          f"differing {int(np.sum(r[:, 6] != r[:, 7]))} of {n}.  Seconds per image "
          f"(model into cells + fit | predict + reduce + fit, noise-free, no render): fast "
          f"{t_fast / n:.4f}, full {t_full / n:.4f}; per field setup fast "
          f"{t_setup_fast / a.fields:.2f} s, full {t_setup_full / a.fields:.2f} s.")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("noise-free")
    p.set_defaults(fn=noise_free)
    p.add_argument("--fields", type=int, default=12)
    p.add_argument("--per-field", type=int, default=8)
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--config", default=None)
    a = ap.parse_args()
    a.fn(a)


if __name__ == "__main__":
    main()
