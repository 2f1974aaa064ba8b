"""The Rivi & Miller (2018) 1 deg² experiment: a field MS through detection and lensfit on
this machine, stage by stage (issue 16, item 5).

``DIR`` holds ``field.ms`` and ``truth.fits`` from ``radioshear simulate-field --size 60``
(10⁴ galaxies at the SKA1 density, one 8 h pointing, 1,853,376 visibilities).  Each stage
runs in its own child process, so its peak RSS is its own (``resource.getrusage``):

1. ``detect``: the MS read, a tapered, coarser image of the whole field (no full-resolution
   image: ``--taper`` 2″ and ``--pixel-scale`` 0.6″ by default, N = 6,000), CLEAN and
   PyBDSF (:func:`radioshear.detection.detect_field_ms`) -> ``DIR/deg1-det.fits``;
2. ``lensfit``: every detection fitted jointly from the MS read once, on ``--threads``
   threads (:func:`radioshear.methods.lensfit.fit_field_ms`, seeded with PyBDSF's flux and size,
   :func:`radioshear.detection.seed_models`, ML estimate as ``measure`` writes it) ->
   ``DIR/deg1-shapes.fits``;
3. ``report``: detections matched to truth (:func:`radioshear.detection.match_to_truth`),
   the weak-lensing sample's completeness and purity, and lensfit's e of the matched
   weak-lensing galaxies against their true g (RMSE, χ²/N of the reported errors,
   flagged), with a Markdown block.

Run::

    nice -n 5 .venv/bin/python benchmarks/bench_field_deg1.py DIR [--taper 2]
        [--pixel-scale 0.6] [--stages detect lensfit report] [--threads 2]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # numba: --threads
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

STAGES = ("detect", "lensfit", "report")


def _usage() -> dict:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return {"cpu_s": r.ru_utime + r.ru_stime, "peak_rss_mb": r.ru_maxrss / 1024.0}


def detect_stage(a) -> dict:
    from radioshear.detection import detect_field_ms
    from radioshear.imaging.field_image import FieldImagingConfig

    cfg = FieldImagingConfig.for_field(a.field_size, pixel_scale_arcsec=a.pixel_scale,
                                       taper_arcsec=a.taper)
    t0 = time.perf_counter()
    field, det = detect_field_ms(a.dir / "field.ms", cfg, thresh_pix=a.thresh_pix,
                                 thresh_isl=a.thresh_isl)
    from radioshear.detection import beam_fwhm

    bmaj, bmin, bpa = beam_fwhm(field.clean.beam, field.pixel_scale_arcsec)
    det.meta.update({"NPIX": field.npix, "NOISERMS": field.noise_rms, "BMAJ": bmaj,
                     "BMIN": bmin, "BPA": bpa})
    det.write(a.dir / "deg1-det.fits", overwrite=True)
    return {"wall_s": time.perf_counter() - t0, "npix": field.npix, "n_det": len(det),
            "noise_ujy": field.noise_rms * 1e6, "clean_iter": field.clean.n_iter,
            "clean_major": field.clean.n_major, "memory_model_gib": cfg.memory_gib(1853376),
            **_usage()}


def lensfit_stage(a) -> dict:
    from astropy.table import Table

    from radioshear.detection import seed_models
    from radioshear.io.catalogues import write_shape_catalogue
    from radioshear.methods.lensfit import LensFit, fit_field_ms

    if a.positions == "truth":  # every source above the field's cut, positions only
        cat = Table.read(a.dir / "truth.fits")
        cat = cat[np.asarray(cat["is_wl"], bool)]
        seeds = {}
    else:
        cat = Table.read(a.dir / "deg1-det.fits")
        seeds = seed_models(cat)
    radec = np.deg2rad(np.stack([cat["ra_deg"], cat["dec_deg"]], axis=1))
    t0 = time.perf_counter()
    res = fit_field_ms(a.dir / "field.ms", radec, method=LensFit(pixel_window=None),
                       extras=False, threads=a.threads, **seeds)
    wall = time.perf_counter() - t0
    write_shape_catalogue(a.dir / _shapes(a), ra_rad=radec[:, 0], dec_rad=radec[:, 1],
                          results={"lensfit": res}, meta={"bench": "deg1",
                                                          "position": a.positions})
    return {"wall_s": wall, "n_fit": len(res), "n_flagged": int(sum(r.flag != 0 for r in res)),
            "s_per_source": wall / max(len(res), 1), "threads": a.threads, **_usage()}


def _shapes(a) -> str:
    return "deg1-shapes.fits" if a.positions == "detections" else "deg1-shapes-truth.fits"


def report_stage(a) -> dict:
    from astropy.table import Table

    from radioshear.detection import match_to_truth
    from radioshear.detection.match import detection_summary

    truth = Table.read(a.dir / "truth.fits")
    if not (a.dir / _shapes(a)).is_file():  # detection only (lensfit not run yet)
        det = Table.read(a.dir / "deg1-det.fits")
        m = match_to_truth(det["ra_deg"], det["dec_deg"], truth["ra_deg"], truth["dec_deg"],
                           truth_flux_jy=truth["flux_jy"], radius_arcsec=a.radius)
        out = {"summary": detection_summary(m, truth_flux_jy=truth["flux_jy"],
                                            det_flux_jy=det["flux_jy"],
                                            det_snr=det["flux_jy"] / det["flux_err_jy"])}
        beam = _beam_arcsec(a, det)
        if beam:
            out["beam_match"] = beam_match(det, truth, beam, m)
        return out
    shapes = Table.read(a.dir / _shapes(a))
    det = Table.read(a.dir / "deg1-det.fits") if a.positions == "detections" else shapes
    beam = _beam_arcsec(a, det)
    if a.positions == "truth":  # measured at the truth positions: every one is "detected"
        det["flux_err_jy"] = np.full(len(det), 1e-9)
    m = match_to_truth(det["ra_deg"], det["dec_deg"], truth["ra_deg"], truth["dec_deg"],
                       truth_flux_jy=truth["flux_jy"], radius_arcsec=a.radius)
    s = detection_summary(m, truth_flux_jy=truth["flux_jy"], det_flux_jy=det["flux_jy"],
                          det_snr=det["flux_jy"] / det["flux_err_jy"])
    out = {"summary": s}
    if a.positions == "detections" and beam:
        out["beam_match"] = beam_match(det, truth, beam, m)
    # lensfit on the matched galaxies: truth >= 50 uJy, and every source above the
    # field's weak-lensing cut (truth's is_wl), one detection each
    cuts = {"50": np.asarray(truth["flux_jy"]) >= 50e-6,
            "all": np.asarray(truth["is_wl"], bool)}
    for name, wl in cuts.items():
        ti = np.flatnonzero(wl & m.truth_detected)
        di = m.truth_index[ti]
        ok = np.asarray(shapes["flag_lensfit"])[di] == 0
        out.update({f"n_truth_{name}": int(wl.sum()), f"n_fitted_{name}": int(ok.sum()),
                    f"n_flagged_{name}": int((~ok).sum())})
        ti, di = ti[ok], di[ok]
        for c in ("1", "2"):
            d = np.asarray(shapes[f"e{c}_lensfit"])[di] - np.asarray(truth[f"g{c}"])[ti]
            err = np.asarray(shapes[f"e{c}_err_lensfit"])[di]
            out[f"rmse_e{c}_{name}"] = float(np.sqrt(np.mean(d ** 2)))
            out[f"chi2_e{c}_{name}"] = float(np.mean((d / err) ** 2))
    return out


def _beam_arcsec(a, det) -> float | None:
    """The detection image's restoring-beam FWHM, arcsec (geometric mean of its axes):
    ``--beam-arcsec``, else the catalogue's ``BMAJ``/``BMIN`` (degrees), else None."""
    if a.beam_arcsec:
        return float(a.beam_arcsec)
    if "BMAJ" in det.meta and "BMIN" in det.meta:
        return 3600.0 * float(np.sqrt(det.meta["BMAJ"] * det.meta["BMIN"]))
    return None


def beam_match(det, truth, beam_arcsec: float, narrow) -> dict:
    """Purity of the weak-lensing detections with a match radius of half the detection
    beam's FWHM (the 1″ default is 1.6 FWHM of the full-resolution beam, but a fifth of the
    tapered one's), and what the detections unmatched by ``narrow`` (the report's match at
    ``--radius``) are: ``spurious`` (no truth source within half a beam), ``blend`` (two or
    more within it), ``offset`` (one)."""
    from astropy import units as u
    from astropy.coordinates import SkyCoord

    from radioshear.detection import match_to_truth
    from radioshear.detection.match import detection_summary

    radius = 0.5 * beam_arcsec
    snr = det["flux_jy"] / det["flux_err_jy"]
    m = match_to_truth(det["ra_deg"], det["dec_deg"], truth["ra_deg"], truth["dec_deg"],
                       truth_flux_jy=truth["flux_jy"], radius_arcsec=radius)
    s = detection_summary(m, truth_flux_jy=truth["flux_jy"], det_flux_jy=det["flux_jy"],
                          det_snr=snr)
    sel = (np.asarray(det["flux_jy"]) >= 50e-6) & (np.asarray(snr) >= 10) & ~narrow.det_true
    dc = SkyCoord(det["ra_deg"][sel] * u.deg, det["dec_deg"][sel] * u.deg)
    tc = SkyCoord(truth["ra_deg"] * u.deg, truth["dec_deg"] * u.deg)
    near = np.bincount(tc.search_around_sky(dc, radius * u.arcsec)[0], minlength=int(sel.sum()))
    return {"beam_arcsec": beam_arcsec, "radius_arcsec": radius, "summary": s,
            "unmatched_1arcsec": int(sel.sum()), "spurious": int(np.sum(near == 0)),
            "offset": int(np.sum(near == 1)), "blend": int(np.sum(near >= 2))}


def _child(stage: str, argv: list[str]) -> dict:
    p = subprocess.run([sys.executable, __file__, *argv, "--child", stage],
                       capture_output=True, text=True, check=False)
    sys.stderr.write(p.stderr[-4000:])
    if p.returncode != 0:
        raise SystemExit(f"stage {stage} failed (rc {p.returncode})")
    return json.loads(p.stdout.strip().splitlines()[-1])


def markdown(r: dict, argv: list[str]) -> str:
    d, f, rep = r.get("detect", {}), r.get("lensfit", {}), r.get("report", {})
    s = rep.get("summary", {})
    lines = [f"### 1 deg², 10⁴ galaxies: detection and lensfit on this machine "
             f"({datetime.date.today()})", "",
             f"Command: `python benchmarks/bench_field_deg1.py {' '.join(argv)}`; each stage "
             f"in its own process, detection on one thread; load average {r['load']:.1f} at "
             f"the start.", "",
             "| stage | wall s | CPU s | peak RSS MB | what |", "|---|---|---|---|---|"]
    if d:
        lines.append(f"| detect | {d['wall_s']:.0f} | {d['cpu_s']:.0f} | "
                     f"{d['peak_rss_mb']:.0f} | {d['npix']}² tapered image, CLEAN "
                     f"({d['clean_iter']} components, {d['clean_major']} major cycles), "
                     f"PyBDSF: {d['n_det']} detections |")
    if f:
        lines.append(f"| lensfit | {f['wall_s']:.0f} | {f['cpu_s']:.0f} | "
                     f"{f['peak_rss_mb']:.0f} | {f['n_fit']} sources on "
                     f"{f.get('threads', 1)} thread(s), "
                     f"{f['s_per_source']:.3f} s each, {f['n_flagged']} flagged |")
    if s:
        lines += ["", f"Weak-lensing sample (truth ≥ 50 µJy): completeness "
                  f"{s['completeness']:.3f} ({s['n_detected']}/{s['n_truth']}), purity "
                  f"{s['purity']:.3f} ({s['n_true']}/{s['n_det']}, detections ≥ 50 µJy and "
                  f"SNR ≥ 10)."]
        cuts = (("50", "truth ≥ 50 µJy"),
                ("all", "every truth source above the field's cut (is_wl)"))
        b = rep.get("beam_match")
        if b:
            sb = b["summary"]
            lines.append(f"With a match radius of half the detection beam "
                         f"({b['radius_arcsec']:.2f}″ of a {b['beam_arcsec']:.2f}″ FWHM): "
                         f"completeness "
                         f"{sb['completeness']:.3f}, purity {sb['purity']:.4f} "
                         f"({sb['n_true']}/{sb['n_det']}). Of the {b['unmatched_1arcsec']} "
                         f"detections unmatched at 1″: {b['spurious']} spurious (no truth "
                         f"source within half a beam), {b['blend']} blends (two or more), "
                         f"{b['offset']} offset (one).")
        for name, what in cuts if "rmse_e1_50" in rep else ():
            lines.append(f"lensfit on the {rep[f'n_fitted_{name}']} matched, unflagged "
                         f"galaxies of {what} ({rep[f'n_truth_{name}']} in truth, "
                         f"{rep[f'n_flagged_{name}']} flagged): RMSE e1/e2 "
                         f"{rep[f'rmse_e1_{name}']:.4f}/{rep[f'rmse_e2_{name}']:.4f}, χ²/N "
                         f"{rep[f'chi2_e1_{name}']:.2f}/{rep[f'chi2_e2_{name}']:.2f}.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dir", type=Path)
    p.add_argument("--stages", nargs="+", choices=STAGES, default=list(STAGES))
    p.add_argument("--field-size", type=float, default=60.0)
    p.add_argument("--pixel-scale", type=float, default=0.6)
    p.add_argument("--taper", type=float, default=2.0)
    p.add_argument("--thresh-pix", type=float, default=5.0)
    p.add_argument("--thresh-isl", type=float, default=3.0)
    p.add_argument("--radius", type=float, default=1.0)
    p.add_argument("--beam-arcsec", type=float, default=None,
                   help="the detection image's beam FWHM, arcsec, for a catalogue without "
                        "BMAJ/BMIN (the half-beam match of the report)")
    p.add_argument("--positions", choices=("detections", "truth"), default="detections",
                   help="lensfit at the detections (default) or at the truth positions of "
                        "every source above the field's cut (no seeds)")
    p.add_argument("--threads", type=int, default=1,
                   help="numba threads of lensfit's passes over the samples (the same bits "
                        "for any number)")
    p.add_argument("--child", choices=STAGES, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        fn = {"detect": detect_stage, "lensfit": lensfit_stage, "report": report_stage}
        print(json.dumps(fn[a.child](a), default=float))
        return 0
    rec_path = a.dir / f"deg1-bench-{a.positions}.json"
    r = json.loads(rec_path.read_text()) if rec_path.is_file() else {}
    r["load"] = os.getloadavg()[0]
    plain = [x for i, x in enumerate(argv) if x != "--stages"
             and not (i > 0 and argv[i - 1] == "--stages") and x not in STAGES]
    for stage in a.stages:
        r[stage] = _child(stage, plain)
        rec_path.write_text(json.dumps(r, indent=2, default=float))
        print(stage, json.dumps(r[stage], default=float), flush=True)
    md = markdown(r, argv)
    (a.dir / f"deg1-bench-{a.positions}.md").write_text(md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
