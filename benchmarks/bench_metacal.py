"""Metacalibration on the uniform-cell product (issue 15 items 1-2): M, C, cost, cell error.

``bias``: shear fields of a run (the shear runs' own draws: field seeds, rings of 90°
pairs, paired-noise ±γ), every galaxy image made into the five metacal images of its
field's product and measured with adaptive moments; M and C of ``⟨e⟩`` (uncalibrated) and
of ``⟨R⟩⁻¹⟨e⟩`` per field and sign (calibrated), with the shear estimators' bootstraps.
Fields are split over ``--workers`` processes (each field is a pure function of the seed,
so the rows do not depend on it).  Prints a RESULTS block; ``--out DIR`` keeps
``rows.npz`` and ``metacal.json``.

    python benchmarks/bench_metacal.py bias --fields 200 --per-field 50 --seed 8081 \\
        --dec -30 --workers 2 --out runs/metacal-8081

``--estimator fpfs``: AnaCal's FPFS on the product image instead (its analytic response).

``summary --rows A/rows.npz B/rows.npz --seed S``: M and C of a run and its extension
(``bias --first-field``).

``cellerror``: the fast route's approximation, noise-free.  For galaxies of the same fields,
the simulator's pixel model (``lensed_model``) is predicted at every visibility of the
pointing (ducc0) and averaged into the cells (the product real data give), and compared
with the same model's transform at the cell centres (what ``bias`` uses, there for the
profile itself): the product images' largest difference over their peak, and the
differences of e and R.

    python benchmarks/bench_metacal.py cellerror --fields 4 --per-field 4 --seed 8081

Single-threaded (ducc0 ``nthreads=1``, BLAS threads 1).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402


def _params(a):
    from radioshear.imaging.metacal import MetacalParams

    return MetacalParams(**json.loads(a.params))


def _fields_task(args):
    fields, a = args
    from radioshear.calibration.fields import measure_field_metacal
    from radioshear.config import load_config

    cfg = load_config(a.config)
    timing: dict = {k: 0.0 for k in ("setup", "render", "noise", "metacal", "moments")}
    t0, c0 = time.perf_counter(), time.process_time()
    if a.estimator == "fpfs":
        from radioshear.calibration.anacal import measure_field_anacal

        parts = [measure_field_anacal(f, seed=a.seed, cfg=cfg, per_field=a.per_field,
                                      dec_deg=a.dec, params=_params(a),
                                      shear_max=a.shear_max,
                                      antithetic=not a.no_antithetic,
                                      noise_law=a.fpfs_noise, stamp=a.fpfs_stamp)
                 for f in fields]
    else:
        parts = [measure_field_metacal(f, seed=a.seed, cfg=cfg, per_field=a.per_field,
                                       dec_deg=a.dec, params=_params(a),
                                       shear_max=a.shear_max,
                                       antithetic=not a.no_antithetic, timing=timing)
                 for f in fields]
    timing["wall"] = time.perf_counter() - t0
    timing["cpu"] = time.process_time() - c0
    return parts, timing


def bias(a) -> None:
    from multiprocessing import get_context

    from radioshear.calibration.fields import metacal_bias

    t0 = time.perf_counter()
    done: dict = {}
    timing: dict = {}
    tasks = [([f], a) for f in range(a.first_field, a.first_field + a.fields)]
    with get_context("spawn").Pool(a.workers) as pool:
        for k, (parts, t) in enumerate(pool.imap(_fields_task, tasks)):
            done[k] = parts[0]
            for key, v in t.items():
                timing[key] = timing.get(key, 0.0) + v
            if a.out and (k + 1) % 10 == 0:  # progress: the fields measured so far
                _save_rows(a.out, done)
    wall = time.perf_counter() - t0
    parts = [done[k] for k in sorted(done)]
    rows = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    doc = metacal_bias(rows, ring=2, protocol="paired-noise", n_boot=a.bootstrap, seed=a.seed)
    n_img = len(rows["e1"])
    doc.update(seed=a.seed, fields=a.fields, per_field=a.per_field, dec_deg=a.dec,
               shear_max=a.shear_max, estimator=a.estimator, fpfs_noise=a.fpfs_noise,
               fpfs_stamp=a.fpfs_stamp,
               params=json.loads(a.params), antithetic=not a.no_antithetic,
               timing={**timing, "wall_s": wall, "cpu_s_per_image": timing["cpu"] / n_img})
    _report(doc, a, rows)


def _save_rows(out, done) -> None:
    from radioshear.io.atomic import atomic_path

    os.makedirs(out, exist_ok=True)
    parts = [done[k] for k in sorted(done)]
    rows = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    with atomic_path(os.path.join(out, "rows.npz")) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **rows)


def _report(doc, a, rows) -> None:
    from radioshear.io.atomic import write_json

    n_gal = a.fields * a.per_field
    print("RESULTS")
    print(f"machine: {platform.node()} ({os.cpu_count()} cores), "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"seed {a.seed}, {a.fields} fields x {a.per_field} galaxies = {n_gal} galaxies "
          f"({doc['n_images']} images, {doc['n_flagged']} flagged), dec {a.dec}, "
          f"shear_max {a.shear_max}, estimator {a.estimator} (FPFS noise "
          f"{a.fpfs_noise}, stamp {a.fpfs_stamp}), "
          f"params {a.params}, antithetic {not a.no_antithetic}")
    for name in ("uncalibrated", "calibrated"):
        b = doc[name]
        m = [f"{1e3 * v:+.2f} ± {1e3 * e:.2f}" for v, e in zip(b["M"], b["M_err"], strict=True)]
        c = [f"{1e4 * v:+.2f} ± {1e4 * e:.2f}" for v, e in zip(b["C"], b["C_err"], strict=True)]
        mu = [f"{1e3 * e:.2f}" for e in b["M_err_units"]]
        print(f"{name:13s} M1 {m[0]}  M2 {m[1]} (1e-3; unit bootstrap {mu[0]}, {mu[1]})  "
              f"C1 {c[0]}  C2 {c[1]} (1e-4); {b['n_galaxies']} galaxies used")
    r = doc["response"]
    print("response mean R11 R12 R21 R22: " + " ".join(f"{v:+.4f}" for v in r["mean"])
          + "; std " + " ".join(f"{v:.3f}" for v in r["std"]))
    t = doc["timing"]
    print(f"cost: {1e3 * t['cpu_s_per_image']:.1f} ms CPU per image "
          f"(setup {t['setup']:.0f} s, render {t['render']:.0f}, noise {t['noise']:.0f}, "
          f"metacal {t['metacal']:.0f}, moments {t['moments']:.0f}; wall {t['wall_s']:.0f} s)")
    if a.out:
        _save_rows(a.out, {0: rows})
        write_json(os.path.join(a.out, "metacal.json"), doc)


def cellerror(a) -> None:
    """Cell averages of the full visibilities against cell-centre values, noise-free."""
    from radioshear.calibration.fields import field_product
    from radioshear.calibration.metacal import metacal_shape, profile_cells
    from radioshear.config import load_config
    from radioshear.constants import DEG_TO_RAD
    from radioshear.imaging import PointingImager
    from radioshear.imaging.cellmoments import cell_moments, centre_correction
    from radioshear.imaging.metacal import MetacalParams, cell_average
    from radioshear.observation import Visibilities
    from radioshear.population import galsim_profile
    from radioshear.simulate import draw_field, field_members, lensed_model
    from radioshear.telescope import instrument

    cfg = load_config(a.config)
    params = MetacalParams(**{**json.loads(a.params), "fixnoise": False})
    inst = instrument(cfg.telescope)
    n, scale = cfg.imaging.image_size, cfg.imaging.pixel_scale_arcsec
    out = []
    for f in range(a.fields):
        draw = draw_field(f, seed=a.seed, cfg=cfg, shear_max=0.1)
        dec = a.dec * DEG_TO_RAD if a.dec is not None else draw.dec_rad
        cov = inst.coverage(dec)
        imager = PointingImager(cov.uvw_m, inst.freq_hz, inst.sigma_rows(), cfg.imaging)
        product = field_product(cfg, dec, params)
        mu1, mu2 = cell_moments(cov.uvw_m, inst.freq_hz, inst.sigma_rows(), n=n,
                                pixel_scale_rad=cfg.imaging.pixel_scale_rad)
        usable = product.weights > 0
        for _, _, g in field_members(draw, cfg, per_field=a.per_field, ring=2):
            per = {}
            for sgn in (1, -1):
                model = lensed_model(g, cfg, (sgn * draw.gamma[0], sgn * draw.gamma[1]))
                vis = Visibilities(uvw_m=cov.uvw_m, freq_hz=inst.freq_hz,
                                   vis=imager.predict(model), sigma=inst.sigma_rows(),
                                   ant1=cov.ant1, ant2=cov.ant2, time_s=cov.time_s)
                avg, _ = cell_average(vis, n=n, pixel_scale_rad=cfg.imaging.pixel_scale_rad)
                centre = np.fft.fft2(np.fft.ifftshift(model))
                corrected = centre_correction(avg, mu1, mu2, usable)
                sky = profile_cells(galsim_profile(g, shear=(sgn * draw.gamma[0],
                                                             sgn * draw.gamma[1])),
                                    n=n, pixel_scale_arcsec=scale)
                shapes = [metacal_shape(product.metacal_images(c), gamma=params.gamma,
                                        pixel_scale_arcsec=scale)
                          for c in (avg, centre, corrected, sky)]
                per[sgn] = (product.image(avg), product.image(centre), shapes)
            pa, pc, (sa, sc, _, _) = per[1]
            gam = np.array(draw.gamma)
            # the sky shear's effect on e against the metacal prediction R γ, per route
            routes = range(4)
            d = [0.5 * (per[1][2][k].e - per[-1][2][k].e) for k in routes]
            rg = [0.5 * (per[1][2][k].R + per[-1][2][k].R) @ gam for k in routes]
            out.append([np.abs(pa - pc).max() / pc.max(), *(sa.e - sc.e),
                        *(sa.R - sc.R).ravel(), g.hlr_arcsec, sc.R[0, 0],
                        *[x for k in routes for x in (*d[k], *rg[k])]])
    arr = np.array(out)
    print("RESULTS")
    print(f"cellerror: {len(arr)} galaxies, seed {a.seed}, dec {a.dec}, noise-free, "
          f"params {a.params}")
    print(f"max |P_avg - P_centre| / peak: median {np.median(arr[:, 0]):.2e}, "
          f"max {arr[:, 0].max():.2e}")
    print(f"|Δe|: median {np.median(np.abs(arr[:, 1:3])):.2e}, max {np.abs(arr[:, 1:3]).max():.2e}"
          f"; mean Δe {arr[:, 1].mean():+.2e} {arr[:, 2].mean():+.2e}")
    dr = arr[:, 3:7]
    print(f"ΔR/R (R11, R22): mean {np.mean(dr[:, 0] / arr[:, 8]):+.2e} "
          f"{np.mean(dr[:, 3] / arr[:, 8]):+.2e}, max |.| {np.abs(dr / arr[:, 8:9]).max():.2e}")
    names = ("cell averages (real data)", "cell centres (pixel model)",
             "cell averages corrected to centres", "profile transform (the bias runs)")
    for k, name in zip((9, 13, 17, 21), names, strict=True):
        d, rg = arr[:, k:k + 2], arr[:, k + 2:k + 4]
        m = (d * rg).sum(axis=0) / (rg * rg).sum(axis=0) - 1.0
        print(f"noise-free M of the sky shear against ⟨R⟩γ, {name}: "
              f"M1 {m[0]:+.2e}, M2 {m[1]:+.2e}")


def _noisefree_shape(a, product, params, scale):
    """``cells -> (e, R)`` of the noise-free estimator: metacal moments, or FPFS on its
    own stamp (``--estimator fpfs --fpfs-stamp``)."""
    from radioshear.calibration.anacal import centre_stamp, fpfs_shape
    from radioshear.calibration.metacal import metacal_shape

    if a.estimator == "fpfs":
        psf = centre_stamp(product.psf(), a.fpfs_stamp)
        zero = np.zeros_like(psf)

        def shape(cells):
            e, r, _ = fpfs_shape(centre_stamp(product.image(cells), a.fpfs_stamp), psf,
                                 noise_image=zero, noise_variance=1e-20,
                                 pixel_scale_arcsec=scale)
            return e, r
        return shape

    def shape(cells):
        res = metacal_shape(product.metacal_images(cells), gamma=params.gamma,
                            pixel_scale_arcsec=scale)
        return res.e, res.R
    return shape


def noisefree(a) -> None:
    """Noise-free M of the bias runs' sky (profile transforms) for shears scaled down."""
    from radioshear.calibration.fields import field_product
    from radioshear.calibration.metacal import profile_cells
    from radioshear.config import load_config
    from radioshear.constants import DEG_TO_RAD
    from radioshear.imaging.metacal import MetacalParams
    from radioshear.population import galsim_profile
    from radioshear.simulate import draw_field, field_members

    cfg = load_config(a.config)
    params = MetacalParams(**{**json.loads(a.params), "fixnoise": False})
    n, scale = cfg.imaging.image_size, cfg.imaging.pixel_scale_arcsec
    scales = tuple(float(x) for x in a.scales.split(","))
    acc = {s: [] for s in scales}
    product = field_product(cfg, a.dec * DEG_TO_RAD, params)
    shape = _noisefree_shape(a, product, params, scale)
    for f in range(a.fields):
        draw = draw_field(f, seed=a.seed, cfg=cfg, shear_max=0.1)
        for _, _, g in field_members(draw, cfg, per_field=a.per_field, ring=2):
            for s in scales:
                gam = s * np.array(draw.gamma)
                sh = {sgn: shape(profile_cells(galsim_profile(g, shear=tuple(sgn * gam)), n=n,
                                               pixel_scale_arcsec=scale)) for sgn in (1, -1)}
                acc[s].append([*(0.5 * (sh[1][0] - sh[-1][0])),
                               *(0.5 * (sh[1][1] + sh[-1][1]) @ gam)])
    print("RESULTS")
    print(f"noisefree: {a.fields * a.per_field} galaxies (ring pairs), seed {a.seed}, "
          f"dec {a.dec}, config {a.config}, profile transforms, params {a.params}, "
          f"estimator {a.estimator}" + (f" (stamp {a.fpfs_stamp})" if a.estimator == "fpfs"
                                        else ""))
    for s in scales:
        arr = np.array(acc[s])
        arr = arr[np.isfinite(arr).all(axis=1)]  # moments failed on some image
        m = (arr[:, :2] * arr[:, 2:]).sum(axis=0) / (arr[:, 2:] ** 2).sum(axis=0) - 1.0
        print(f"shear x {s} (|γ| <= {0.1 * s:g}, {len(arr)} measured): (e(+γ) - e(-γ))/2 "
              f"against ⟨R⟩γ: M1 {m[0]:+.2e}, M2 {m[1]:+.2e}")


def _d4_orbit(grid):
    """The 8 images of an FFT-order cell grid under the square lattice's symmetries."""
    from radioshear.imaging.metacal import rotate_cells

    out = []
    for _ in range(4):
        out += [grid, np.roll(grid[:, ::-1], 1, axis=1)]
        grid = rotate_cells(grid)
    return np.array(out)


def noiselaw(a) -> None:
    """FPFS's additive noise bias at zero shear: ⟨e⟩ over 90° pairs and antithetic noise
    with FPFS's noise image of the data's law, the rotated law, none, and with both noises
    made isotropic (D4-orbit mean of 1/W); the noise law's spin-2 and spin-4 parts."""
    from radioshear.calibration.anacal import centre_stamp, fpfs_shape
    from radioshear.calibration.fields import field_product
    from radioshear.calibration.metacal import profile_cells
    from radioshear.config import load_config
    from radioshear.constants import DEG_TO_RAD
    from radioshear.imaging.metacal import UniformCells, cell_frequencies
    from radioshear.population import galsim_profile
    from radioshear.simulate import draw_field, field_members

    cfg, params = load_config(a.config), _params(a)
    n, scale, st = cfg.imaging.image_size, cfg.imaging.pixel_scale_arcsec, a.fpfs_stamp
    prod = field_product(cfg, a.dec * DEG_TO_RAD, params)
    orbit = _d4_orbit(prod.variance)
    with np.errstate(divide="ignore"):
        iso = UniformCells(np.where(prod.mask, 1.0 / orbit.mean(axis=0), 0.0), params=params)
    t2v = prod._taper_at(prod.taper, 0.0, 0.0) ** 2 * prod.variance
    kx, ky = cell_frequencies(n)
    phi = np.arctan2(ky, kx)
    spin = [np.sum(t2v * np.exp(1j * m * phi)) / t2v.sum() for m in (2, 4)]
    psf, var = centre_stamp(prod.psf(), st), prod.noise_variance()
    laws = ("same", "rotated", "none", "isotropic")
    acc = {k: [] for k in laws}
    for f in range(a.fields):
        draw = draw_field(f, seed=a.seed, cfg=cfg, shear_max=0.02)
        rng = np.random.default_rng([a.seed, f])
        for _, _, g in field_members(draw, cfg, per_field=a.per_field, ring=2):
            cells = profile_cells(galsim_profile(g), n=n, pixel_scale_arcsec=scale)
            state = rng.bit_generator.state
            for law in laws:
                rng.bit_generator.state = state  # the same normals for every law
                p = iso if law == "isotropic" else prod
                nz = p.draw_noise(rng)
                ex = centre_stamp(p.image(p.draw_noise(rng, rotated=law == "rotated")), st)
                got = [fpfs_shape(centre_stamp(p.image(cells + sg * nz), st), psf,
                                  noise_image=(0.0 if law == "none" else sg) * ex,
                                  noise_variance=var, pixel_scale_arcsec=scale)
                       for sg in (1.0, -1.0)]
                acc[law].append([f, *np.mean([x[0] for x in got], 0),
                                 *np.mean([x[1] for x in got], 0).ravel()])
    inflation = np.sum(orbit.max(axis=0) * t2v / prod.variance.clip(1e-300)) / t2v.sum()
    print("RESULTS")
    print(f"noiselaw: seed {a.seed}, {a.fields} fields x {a.per_field} galaxies, dec {a.dec}, "
          f"config {a.config}, FPFS stamp {st}, zero shear; tapered noise variance: spin-2 "
          f"part {abs(spin[0]):.3f} (axis {np.degrees(np.angle(spin[0])) / 2:+.1f} deg), "
          f"spin-4 {abs(spin[1]):.3f}; isotropic by adding noise (D4-orbit maximum): "
          f"variance x {inflation:.3f}")
    for law in laws:
        r = np.array(acc[law])
        pair = 0.5 * (r[0::2, 1:3] + r[1::2, 1:3])  # the two members of each ring pair
        fe = pair.reshape(a.fields, -1, 2).mean(axis=1)
        m, e = fe.mean(axis=0), fe.std(axis=0, ddof=1) / np.sqrt(a.fields)
        rr = r[:, 3:].mean(axis=0)
        print(f"noise image {law:9s}: ⟨e⟩ {1e4 * m[0]:+.2f} ± {1e4 * e[0]:.2f}, "
              f"{1e4 * m[1]:+.2f} ± {1e4 * e[1]:.2f} (1e-4); ⟨R11⟩ {rr[0]:.4f} ⟨R22⟩ "
              f"{rr[3]:.4f}; C = ⟨e⟩/⟨R⟩ {1e4 * m[0] / rr[0]:+.2f}, {1e4 * m[1] / rr[3]:+.2f}")


def cost(a) -> None:
    """CPU seconds per image of each step, one process: the uncalibrated moments (the
    product image, one HSM), metacal (five images with fixnoise, five HSM), FPFS."""
    from radioshear.calibration.anacal import FPFS_STAMP, centre_stamp, fpfs_shape
    from radioshear.calibration.fields import field_product
    from radioshear.calibration.metacal import adaptive_shape, metacal_shape, profile_cells
    from radioshear.config import load_config
    from radioshear.constants import DEG_TO_RAD
    from radioshear.population import galsim_profile
    from radioshear.simulate import draw_field, field_members

    cfg = load_config(a.config)
    params = _params(a)
    n, scale = cfg.imaging.image_size, cfg.imaging.pixel_scale_arcsec
    draw = draw_field(0, seed=a.seed, cfg=cfg, shear_max=0.02)
    product = field_product(cfg, a.dec * DEG_TO_RAD, params)
    psf, var = centre_stamp(product.psf(), FPFS_STAMP), product.noise_variance()
    rng = np.random.default_rng(a.seed)
    gals = [g for _, _, g in field_members(draw, cfg, per_field=a.per_field, ring=2)]
    cells = [profile_cells(galsim_profile(g, shear=draw.gamma), n=n, pixel_scale_arcsec=scale)
             for g in gals]
    noise = [(product.draw_noise(rng), product.draw_noise(rng, rotated=True)) for _ in gals]
    for c in cells[:2]:  # warm caches (plans, tapers, FPFS bases)
        metacal_shape(product.metacal_images(c, noise[0][1]), gamma=params.gamma,
                      pixel_scale_arcsec=scale)
    t = {}
    c0 = time.process_time()
    for c in gals:
        profile_cells(galsim_profile(c, shear=draw.gamma), n=n, pixel_scale_arcsec=scale)
    t["render (profile cells)"] = time.process_time() - c0
    c0 = time.process_time()
    for c, (nz, _) in zip(cells, noise, strict=True):
        adaptive_shape(product.image(c + nz, stamp=True), pixel_scale_arcsec=scale)
    t["uncalibrated: product image + HSM"] = time.process_time() - c0
    c0 = time.process_time()
    for c, (nz, fx) in zip(cells, noise, strict=True):
        metacal_shape(product.metacal_images(c + nz, fx), gamma=params.gamma,
                      pixel_scale_arcsec=scale)
    t["metacal: 5 images + fixnoise + 5 HSM"] = time.process_time() - c0
    c0 = time.process_time()
    for c, (nz, _) in zip(cells, noise, strict=True):
        fpfs_shape(centre_stamp(product.image(c + nz), FPFS_STAMP), psf,
                   noise_image=centre_stamp(product.image(nz), FPFS_STAMP), noise_variance=var,
                   pixel_scale_arcsec=scale)
    t["FPFS: product image + noise image + FPFS"] = time.process_time() - c0
    print("RESULTS")
    print(f"cost: {len(gals)} galaxy images, one process, CPU ms per image "
          f"({platform.node()}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())})")
    base = t["uncalibrated: product image + HSM"]
    for k, v in t.items():
        print(f"  {k}: {1e3 * v / len(gals):.1f} ms ({v / base:.1f}x the uncalibrated)")


def summary(a) -> None:
    """M and C of the rows of one or more ``bias`` runs (``--rows A/rows.npz B/rows.npz``:
    a run and its extension by ``--first-field``)."""
    from radioshear.calibration.fields import metacal_bias

    parts = [dict(np.load(p)) for p in a.rows]
    rows = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    doc = metacal_bias(rows, ring=2, protocol="paired-noise", n_boot=a.bootstrap, seed=a.seed)
    n_fields = len(np.unique(rows["field"]))
    print("RESULTS")
    print(f"summary of {' + '.join(a.rows)}: {n_fields} fields, {len(rows['e1']) // 2} "
          f"galaxies ({doc['n_images']} images, {doc['n_flagged']} flagged)")
    for name in ("uncalibrated", "calibrated"):
        b = doc[name]
        m = [f"{1e3 * v:+.2f} ± {1e3 * e:.2f}" for v, e in zip(b["M"], b["M_err"], strict=True)]
        c = [f"{1e4 * v:+.2f} ± {1e4 * e:.2f}" for v, e in zip(b["C"], b["C_err"], strict=True)]
        print(f"{name:13s} M1 {m[0]}  M2 {m[1]} (1e-3)  C1 {c[0]}  C2 {c[1]} (1e-4); "
              f"{b['n_galaxies']} galaxies used")
    r = doc["response"]
    print("response mean R11 R12 R21 R22: " + " ".join(f"{v:+.4f}" for v in r["mean"])
          + "; std " + " ".join(f"{v:.3f}" for v in r["std"]))


def main() -> None:
    from radioshear.calibration.anacal import FPFS_STAMP

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in ("bias", "cellerror", "noisefree", "noiselaw", "cost"):
        s = sub.add_parser(name)
        s.add_argument("--fields", type=int, default=20)
        s.add_argument("--per-field", type=int, default=20)
        s.add_argument("--seed", type=int, required=True)
        s.add_argument("--dec", type=float, default=-30.0)
        s.add_argument("--config", default=None)
        s.add_argument("--params", default="{}", help="MetacalParams as JSON")
        if name in ("bias", "noisefree", "noiselaw"):
            s.add_argument("--estimator", choices=("metacal", "fpfs"), default="metacal",
                           help="metacal adaptive moments, or AnaCal's FPFS (anacal)")
            s.add_argument("--fpfs-stamp", type=int, default=FPFS_STAMP,
                           help="FPFS stamp side, pixels (calibration.anacal.FPFS_STAMP)")
        if name == "noisefree":
            s.add_argument("--scales", default="1,0.5,0.2",
                           help="field shears (|γ| <= 0.1) scaled by each of these")
        if name == "bias":
            s.add_argument("--workers", type=int, default=1)
            s.add_argument("--first-field", type=int, default=0,
                           help="fields first .. first + fields - 1 (to extend a run)")
            s.add_argument("--bootstrap", type=int, default=1000)
            s.add_argument("--no-antithetic", action="store_true")
            s.add_argument("--fpfs-noise", choices=("rotated", "same"), default="rotated",
                           help="law of FPFS's noise image (calibration.anacal)")
            s.add_argument("--shear-max", type=float, default=0.02,
                           help="field shears U(-s, s) (0.02: the cubic response at 0.1 is "
                                "+5e-3, see noisefree)")
            s.add_argument("--out", default=None)
    s = sub.add_parser("summary")
    s.add_argument("--rows", nargs="+", required=True)
    s.add_argument("--seed", type=int, required=True, help="bootstrap seed (the run's)")
    s.add_argument("--bootstrap", type=int, default=1000)
    a = p.parse_args()
    {"bias": bias, "cellerror": cellerror, "noisefree": noisefree, "noiselaw": noiselaw,
     "cost": cost, "summary": summary}[a.cmd](a)


if __name__ == "__main__":
    main()
