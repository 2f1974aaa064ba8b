"""lensfit, SuperCALS' HSM and DeepShape calibrated on the metacal product (issue 15 item 2).

``bias``: shear fields of a run (the draws of ``bench_metacal.py bias``: the same seed gives
the same galaxies, shears and noise), every galaxy image made into its field product's five
metacal images and measured by each of ``--methods``
(:mod:`radioshear.calibration.metacal_methods`); M and C of ``⟨e⟩`` and of ``⟨R⟩⁻¹⟨e⟩`` per
field and sign (:func:`radioshear.calibration.metacal_methods_fields.methods_bias`).
Fields are split over ``--workers`` processes (each field is a pure function of the seed).
``--out DIR`` keeps ``rows_<method>.npz`` and ``methods.json``.

    python benchmarks/bench_metacal_methods.py bias --methods lensfit,supercals \\
        --fields 100 --per-field 40 --seed 8282 --dec -30 --workers 2 --out DIR

``--options '{"supercals": {"estimator": "KSB"}}'``: estimator options (JSON).

``summary --rows DIR [DIR ...] --seed S``: M and C of the rows of one or more runs.

``cost``: CPU per galaxy image, one process, on the same galaxies of one field: each method
as shipped (lensfit on its fast visibility path, SuperCALS and DeepShape on the fast image
path: simulation and measurement) against the calibrated one (profile cells, five metacal
images, the estimator; antithetic doubles the last two).

Single-threaded (ducc0 ``nthreads=1``, BLAS and torch threads 1).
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


def _torch_one_thread():
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - DeepShape needs torch
        pass


def _params(a):
    from radioshear.imaging.metacal import MetacalParams

    return MetacalParams(**json.loads(a.params))


def _fields_task(args):
    fields, a = args
    from radioshear.calibration.metacal_methods_fields import measure_field_methods
    from radioshear.config import load_config

    _torch_one_thread()
    cfg = load_config(a.config)
    timing: dict = {}
    c0 = time.process_time()
    parts = [measure_field_methods(f, seed=a.seed, cfg=cfg, per_field=a.per_field,
                                   methods=a.methods.split(","), dec_deg=a.dec,
                                   shear_max=a.shear_max, antithetic=not a.no_antithetic,
                                   options=json.loads(a.options), params=_params(a),
                                   timing=timing)
             for f in fields]
    timing["cpu"] = time.process_time() - c0
    return parts, timing


def _concat(parts: list) -> dict:
    return {m: {k: np.concatenate([p[m][k] for p in parts]) for k in parts[0][m]}
            for m in parts[0]}


def _save(out, rows: dict) -> None:
    from radioshear.io.atomic import atomic_path

    os.makedirs(out, exist_ok=True)
    for m, r in rows.items():
        with atomic_path(os.path.join(out, f"rows_{m}.npz")) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **r)


def bias(a) -> None:
    from multiprocessing import get_context

    from radioshear.calibration.metacal_methods_fields import methods_bias
    from radioshear.io.atomic import write_json

    t0 = time.perf_counter()
    done, timing = {}, {}
    tasks = [([f], a) for f in range(a.first_field, a.first_field + a.fields)]
    with get_context("spawn").Pool(a.workers) as pool:
        for k, (parts, t) in enumerate(pool.imap(_fields_task, tasks)):
            done[k] = parts[0]
            for key, v in t.items():
                timing[key] = timing.get(key, 0.0) + v
            if a.out and (k + 1) % 10 == 0:
                _save(a.out, _concat([done[i] for i in sorted(done)]))
    rows = _concat([done[i] for i in sorted(done)])
    n_img = len(next(iter(rows.values()))["e1"])
    doc = {"seed": a.seed, "fields": a.fields, "first_field": a.first_field,
           "per_field": a.per_field, "dec_deg": a.dec, "shear_max": a.shear_max,
           "antithetic": not a.no_antithetic, "options": json.loads(a.options),
           "params": json.loads(a.params),
           "timing": {**timing, "wall_s": time.perf_counter() - t0,
                      "cpu_s_per_image": timing["cpu"] / n_img},
           "methods": {m: dict(methods_bias(r, n_boot=a.bootstrap, seed=a.seed),
                               residual=response_residual(r)) for m, r in rows.items()}}
    _print(doc, f"seed {a.seed}, {a.fields} fields x {a.per_field} galaxies, dec {a.dec}, "
           f"shear_max {a.shear_max}, antithetic {not a.no_antithetic}, options {a.options}, "
           f"params {a.params}")
    t = doc["timing"]
    print(f"cost: {1e3 * t['cpu_s_per_image']:.1f} ms CPU per image in all; seconds: "
          + ", ".join(f"{k} {v:.0f}" for k, v in t.items() if k not in ("cpu_s_per_image",)))
    if a.out:
        _save(a.out, rows)
        write_json(os.path.join(a.out, "methods.json"), doc)


def response_residual(rows: dict) -> list:
    """Per galaxy pair (a member's ±γ_f images, the same noise): the std over galaxies of
    ``((e(+γ_f) − e(−γ_f))/2 − R̄ γ_f) / ⟨|γ_f|⟩`` per component, ``R̄`` the mean of the two
    images' R -- how well one galaxy's metacal response predicts its shear response; σ_M
    of N galaxies is about this over √N."""
    o = np.lexsort((-rows["sign"], rows["member"], rows["unit"], rows["field"]))
    r = {k: np.asarray(v)[o] for k, v in rows.items()}
    e = np.stack([r["e1"], r["e2"]], axis=1)
    resp = np.stack([r[c] for c in ("r11", "r12", "r21", "r22")], axis=1).reshape(-1, 2, 2)
    g = np.stack([r["gamma1"], r["gamma2"]], axis=1)[0::2]
    res = 0.5 * (e[0::2] - e[1::2]) - np.einsum("nij,nj->ni", 0.5 * (resp[0::2] + resp[1::2]), g)
    ok = np.isfinite(res).all(axis=1)
    return [float(v) for v in (res[ok] / np.abs(g[ok]).mean()).std(axis=0)]


def _print(doc, head: str) -> None:
    print("RESULTS")
    print(f"machine: {platform.node()} ({os.cpu_count()} cores), "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; {head}")
    for m, d in doc["methods"].items():
        print(f"{m}: {d['n_images']} images, {d['n_flagged']} flagged, "
              f"{d['outside_domain']} outside the method's domain")
        for name in ("uncalibrated", "calibrated"):
            b = d[name]
            m_ = [f"{1e3 * v:+.2f} ± {1e3 * e:.2f}" for v, e in zip(b["M"], b["M_err"],
                                                                       strict=True)]
            c_ = [f"{1e4 * v:+.2f} ± {1e4 * e:.2f}" for v, e in zip(b["C"], b["C_err"],
                                                                       strict=True)]
            print(f"  {name:13s} M1 {m_[0]}  M2 {m_[1]} (1e-3)  C1 {c_[0]}  C2 {c_[1]} "
                  f"(1e-4); {b['n_galaxies']} galaxies used")
        r = d["response"]
        print("  response mean r11 r12 r21 r22: " + " ".join(f"{v:+.4f}" for v in r["mean"])
              + "; std " + " ".join(f"{v:.3f}" for v in r["std"]))
        if "residual" in d:
            print("  per-galaxy response residual std (of |γ|): "
                  + " ".join(f"{v:.3f}" for v in d["residual"]))


def summary(a) -> None:
    from radioshear.calibration.metacal_methods_fields import methods_bias

    names = sorted({f[5:-4] for d in a.rows for f in os.listdir(d)
                    if f.startswith("rows_") and f.endswith(".npz")})
    rows = {}
    for m in names:
        parts = [dict(np.load(os.path.join(d, f"rows_{m}.npz"))) for d in a.rows
                 if os.path.exists(os.path.join(d, f"rows_{m}.npz"))]
        rows[m] = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    cuts = [("all fields", None)]
    if a.split is not None:
        cuts += [(f"fields < {a.split}", True), (f"fields >= {a.split}", False)]
    for label, low in cuts:
        doc = {"methods": {}}
        for m, r in rows.items():
            sel = np.ones(len(r["field"]), bool) if low is None else \
                ((r["field"] < a.split) == low)
            sub = {k: v[sel] for k, v in r.items()}
            doc["methods"][m] = dict(methods_bias(sub, n_boot=a.bootstrap, seed=a.seed),
                                     residual=response_residual(sub))
        _print(doc, f"summary of {' + '.join(a.rows)}, {label}")


def _uncalibrated_cpu(name, a, cfg) -> float:
    """CPU seconds of method ``name`` as shipped on field 0 (simulation included)."""
    from radioshear.methods import get_method
    from radioshear.pipeline.fields import measure_field

    method = get_method(name)
    path = "cells" if name == "lensfit" else "full"
    c0 = time.process_time()
    measure_field(0, seed=a.seed, cfg=cfg, method=method, per_field=a.per_field,
                  protocol="paired-noise", shear_max=0.02, vis_path=path)
    return time.process_time() - c0


def cost(a) -> None:
    from radioshear.calibration.metacal_methods_fields import measure_field_methods
    from radioshear.config import load_config

    _torch_one_thread()
    cfg = load_config(a.config)
    n_img = 2 * a.per_field
    print("RESULTS")
    print(f"cost: field 0 of seed {a.seed}, {n_img} galaxy images (paired noise), one "
          f"process, CPU ms per image ({platform.node()}, "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}); warm-up run first; "
          f"params {a.params}, options {a.options}")
    for name in a.methods.split(","):
        if a.warm:  # caches, compilation, models
            _uncalibrated_cpu(name, a, cfg)
            measure_field_methods(0, seed=a.seed, cfg=cfg, per_field=2, methods=(name,),
                                  dec_deg=a.dec, params=_params(a),
                                  options=json.loads(a.options))
        base = _uncalibrated_cpu(name, a, cfg)
        line = f"  {name}: uncalibrated (as shipped) {1e3 * base / n_img:.1f} ms"
        for anti in (False, True):
            t: dict = {}
            c0 = time.process_time()
            measure_field_methods(0, seed=a.seed, cfg=cfg, per_field=a.per_field,
                                  methods=(name,), dec_deg=a.dec, antithetic=anti,
                                  params=_params(a), options=json.loads(a.options), timing=t)
            cal = time.process_time() - c0
            line += (f"; calibrated{' (antithetic)' if anti else ''} {1e3 * cal / n_img:.1f} "
                     f"ms ({cal / base:.2f}x; estimator {1e3 * t[name] / n_img:.1f}, metacal "
                     f"images {1e3 * t['metacal'] / n_img:.1f}, render "
                     f"{1e3 * t['render'] / n_img:.1f} ms wall)")
        print(line)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in ("bias", "cost"):
        s = sub.add_parser(name)
        s.add_argument("--methods", default="lensfit,supercals")
        s.add_argument("--per-field", type=int, default=20)
        s.add_argument("--seed", type=int, required=True)
        s.add_argument("--dec", type=float, default=-30.0)
        s.add_argument("--config", default=None)
        s.add_argument("--options", default="{}", help="per-method estimator options (JSON)")
        s.add_argument("--params", default="{}", help="MetacalParams as JSON")
        if name == "bias":
            s.add_argument("--fields", type=int, default=20)
            s.add_argument("--workers", type=int, default=1)
            s.add_argument("--first-field", type=int, default=0)
            s.add_argument("--bootstrap", type=int, default=1000)
            s.add_argument("--no-antithetic", action="store_true")
            s.add_argument("--shear-max", type=float, default=0.02)
            s.add_argument("--out", default=None)
        else:
            s.add_argument("--no-warm", dest="warm", action="store_false")
    s = sub.add_parser("summary")
    s.add_argument("--rows", nargs="+", required=True)
    s.add_argument("--seed", type=int, required=True)
    s.add_argument("--bootstrap", type=int, default=1000)
    s.add_argument("--split", type=int, default=None,
                   help="also the fields below and from this index on (halves)")
    a = p.parse_args()
    {"bias": bias, "cost": cost, "summary": summary}[a.cmd](a)


if __name__ == "__main__":
    main()
