"""lensfit's model bias on a dataset's galaxies: each fitted without noise (fast path).

The exponential model against Sérsic truths (n ~ U(0.7, 2)): the noise-free ML estimate
minus the true g is what no amount of signal removes.  The galaxies are grouped into
declination bins, each observed at its bin's median declination (the PSF changes slowly
with declination; the model bias barely depends on it).  Issue 12's note uses it to split
lensfit's Table 1 error into model bias and noise.

    .venv/bin/python benchmarks/lensfit_model_bias.py /work/t1/heldout-1000/catalogue.fits
"""

from __future__ import annotations

import argparse
import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("catalogue", help="a dataset's catalogue.fits")
    ap.add_argument("--bins", type=int, default=8)
    ap.add_argument("--per-bin", type=int, default=40)
    a = ap.parse_args()

    from astropy.table import Table

    from radioshear.config import SimulationConfig
    from radioshear.methods import get_method
    from radioshear.population import Galaxy, render_galaxy
    from radioshear.telescope import instrument

    t = Table.read(a.catalogue)
    cfg = SimulationConfig()
    img = cfg.imaging
    lf = get_method("lensfit", both=False)
    inst = instrument(cfg.telescope)
    decs = np.asarray(t["dec_rad"])
    edges = np.quantile(decs, np.linspace(0, 1, a.bins + 1))
    out = []
    for b in range(a.bins):
        sel = np.flatnonzero((decs >= edges[b]) & (decs <= edges[b + 1]))[:a.per_bin]
        cov = inst.coverage(float(np.median(decs[sel])))
        path = lf.fast_pointing(uvw_m=cov.uvw_m, freq_hz=inst.freq_hz,
                                sigma=inst.sigma_rows(),
                                pixel_scale_arcsec=img.pixel_scale_arcsec,
                                image_size=img.image_size)
        for i in sel:
            r = t[i]
            g = Galaxy(flux_jy=float(r["flux_jy"]), hlr_arcsec=float(r["hlr_arcsec"]),
                       sersic_n=float(r["sersic_n"]), g1=float(r["g1"]), g2=float(r["g2"]),
                       ra_rad=0.0, dec_rad=float(r["dec_rad"]))
            model = render_galaxy(g, image_size=img.image_size,
                                  pixel_scale_arcsec=img.pixel_scale_arcsec)
            res, _ = path.measure(model, None)
            out.append((res.e1, res.e2, g.g1, g.g2, res.e1_err, res.e2_err, g.sersic_n,
                        res.flag))
    o = np.array(out)
    ok = o[:, 7] == 0
    d = o[ok, 0:2] - o[ok, 2:4]
    print(f"{int(ok.sum())} of {len(o)} galaxies fitted without noise ({a.catalogue}); "
          f"std of the true g1, g2 over the whole catalogue: {np.std(t['g1']):.4f}, "
          f"{np.std(t['g2']):.4f}\n")
    print("| Sérsic n | galaxies | model-bias RMSE e1 | e2 | m1 (slope − 1) |")
    print("|---|---|---|---|---|")
    for lo, hi in ((0.7, 1.0), (1.0, 1.3), (1.3, 1.7), (1.7, 2.01), (0.0, 9.0)):
        s = (o[ok, 6] >= lo) & (o[ok, 6] < hi)
        m1 = np.polyfit(o[ok, 2][s], o[ok, 0][s], 1)[0] - 1
        label = "all" if hi == 9.0 else f"[{lo}, {min(hi, 2.0)})"
        print(f"| {label} | {int(s.sum())} | {np.sqrt(np.mean(d[s, 0] ** 2)):.4f} | "
              f"{np.sqrt(np.mean(d[s, 1] ** 2)):.4f} | {m1:+.4f} |")
    print(f"\nmean reported σ(e1) of the noisy fit: {np.mean(o[ok, 4]):.4f} (errors of the "
          "noise-free fit, the noise the data would have)")


if __name__ == "__main__":
    main()
