"""lensfit on a field read from a Measurement Set: the RadioLensfit2 comparison (issue 14).

RadioLensfit2's own MS is not on this machine, so an equivalent one is built with
radioshear: one 8 h AA4 pointing at the default :class:`~radioshear.config.SimulationConfig`
(1,853,376 visibilities, one channel), ``--n`` exponential discs with RadioLensfit2-like
fluxes and sizes (the ``"radiolensfit"`` population preset: flux 50-200 μJy, the SWIRE
size relation, scale lengths redrawn until they are in 1.2-3.1″, as in RadioLensfit2's
run), intrinsic ellipticities from the population prior, on a square-ish grid ``--spacing``
arcsec apart about the phase centre; model visibilities with the w-term
(:func:`~radioshear.methods.lensfit.predict_source`), radiometer noise
(:func:`~radioshear.observation.draw_noise` with the instrument's σ), written with
:func:`radioshear.io.ms.write_ms`.

Then, one thread, each setting in a fresh process: the process's one-time start-up
(imports and numba's cache, :func:`warm_up`; timed apart, it does not depend on the MS or
the number of sources), then the stages of :func:`radioshear.methods.lensfit.fit_field_ms`:
the MS read once (:func:`radioshear.io.ms.read_ms_lensfit`; ``read_ms`` in a tree without
it) and every source fitted, seeded from the catalogue (positions, fluxes and sizes handed
over, as to RadioLensfit2).  Reported: start-up seconds, read seconds and peak RSS
(``resource.getrusage``), fit seconds per source (every source, the field set-up
included), the total per source (fit plus the read's share), wall and CPU
(``time.process_time``), the RMSE of e1/e2 against the truth, median χ²/N and the flagged
count; with ``--reference`` also the old path (:func:`fit_field_reference`, three passes,
unseeded) on the same data.  A Markdown block for ``benchmarks/RESULTS.md`` is printed.
The MS of each spacing is built once in ``--work`` and reused (``--rebuild`` forces it).

Run (the figures in RESULTS.md were made so)::

    nice -n 5 taskset -c 0 .venv/bin/python benchmarks/bench_field_ms.py \\
        [--spacing 80 40] [--n 50] [--seed 14] [--work /tmp/bench-field-ms] [--reference] \\
        [--sweeps 1 default 6] [--seeding catalogue|auto] [--separation subtract facet joint]
        [--pairs]

``--separation`` runs :func:`~radioshear.methods.lensfit.fit_field`'s separations
(``facet``: RadioLensfit2's, each source on its facet of the data, nothing subtracted;
``joint``: overlapping groups fitted jointly); ``--pairs`` builds ``n/2`` close pairs
(:data:`PAIR_SEPARATION_ARCSEC` apart) on the grid instead.  Besides the fits' χ²/N the
block reports the pull χ²/N of each component, ``mean(((e - truth)/σ_e)²)``: the
calibration of the reported errors.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import math
import os
import platform
import resource
import sys
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from radioshear.config import PopulationConfig, SimulationConfig  # noqa: E402
from radioshear.constants import ARCSEC_TO_RAD, EXPONENTIAL_HLR_PER_SCALE  # noqa: E402

#: RadioLensfit2's run: exponential scale lengths 1.2-3.1″ (issue 14).
ALPHA_RANGE_ARCSEC = (1.2, 3.1)
#: The pointing of the built MS (radians).
PHASE_CENTRE = (1.0, math.radians(-30.0))
#: RadioLensfit2's figures on its own MS, one thread (issue 14): seconds per source, MB.
RLF2_SECONDS = (5.2, 5.7)
RLF2_RSS_MB = 203


@dataclasses.dataclass(frozen=True)
class Truth:
    """The catalogue of a built field: (nsrc,) arrays; ``ra``/``dec`` radians."""

    ra: np.ndarray
    dec: np.ndarray
    flux_jy: np.ndarray
    scale_arcsec: np.ndarray
    g1: np.ndarray
    g2: np.ndarray


def grid_offsets(n: int, spacing_arcsec: float) -> np.ndarray:
    """(n, 2) offsets (x West, y North), arcsec: rows of ``ceil(sqrt(2n))`` about the centre."""
    ncol = int(math.ceil(math.sqrt(2 * n)))
    nrow = int(math.ceil(n / ncol))
    ix, iy = np.meshgrid(np.arange(ncol), np.arange(nrow))
    xy = np.stack([ix.ravel()[:n] - 0.5 * (ncol - 1), iy.ravel()[:n] - 0.5 * (nrow - 1)], 1)
    return xy * spacing_arcsec


def lm_to_radec(l_, m_, ra0: float, dec0: float):
    """Inverse SIN projection: ``(ra, dec)`` of direction cosines about ``(ra0, dec0)``."""
    n_ = np.sqrt(1.0 - l_ * l_ - m_ * m_)
    dec = np.arcsin(m_ * math.cos(dec0) + n_ * math.sin(dec0))
    ra = ra0 + np.arctan2(l_, n_ * math.cos(dec0) - m_ * math.sin(dec0))
    return ra, dec


#: ``--pairs``: the members of a pair are this far apart (arcsec, uniform), at a uniform
#: position angle, about each grid point.
PAIR_SEPARATION_ARCSEC = (2.0, 4.0)


def draw_catalogue(rng: np.random.Generator, n: int, spacing_arcsec: float,
                   pairs: bool = False) -> Truth:
    """``n`` RadioLensfit2-like exponential discs on a grid about :data:`PHASE_CENTRE`
    (``pairs``: ``n // 2`` pairs :data:`PAIR_SEPARATION_ARCSEC` apart on the grid)."""
    from radioshear.population import draw_galaxy

    pop = PopulationConfig(size_preset="radiolensfit")
    rows = []
    while len(rows) < n:
        g = draw_galaxy(rng, pop)
        alpha = g.hlr_arcsec / EXPONENTIAL_HLR_PER_SCALE
        if ALPHA_RANGE_ARCSEC[0] <= alpha <= ALPHA_RANGE_ARCSEC[1]:
            rows.append((g.flux_jy, alpha, g.g1, g.g2))
    flux, alpha, g1, g2 = (np.array(c) for c in zip(*rows, strict=True))
    if pairs:
        centre = np.repeat(grid_offsets(n // 2, spacing_arcsec), 2, axis=0)
        sep = rng.uniform(*PAIR_SEPARATION_ARCSEC, n // 2)
        pa = rng.uniform(0.0, np.pi, n // 2)
        half = 0.5 * np.stack([sep * np.cos(pa), sep * np.sin(pa)], 1)
        xy = (centre + np.stack([half, -half], 1).reshape(-1, 2)) * ARCSEC_TO_RAD
        flux, alpha, g1, g2 = flux[:len(xy)], alpha[:len(xy)], g1[:len(xy)], g2[:len(xy)]
    else:
        xy = grid_offsets(n, spacing_arcsec) * ARCSEC_TO_RAD
    ra, dec = lm_to_radec(-xy[:, 0], xy[:, 1], *PHASE_CENTRE)
    return Truth(ra=ra, dec=dec, flux_jy=flux, scale_arcsec=alpha, g1=g1, g2=g2)


def field_visibilities(cfg: SimulationConfig, truth: Truth, rng: np.random.Generator):
    """The field's noisy visibilities (Visibilities record, radiometer noise)."""
    from radioshear.methods.lensfit import predict_source, radec_to_lm
    from radioshear.observation import draw_noise
    from radioshear.observation.record import Visibilities
    from radioshear.telescope import instrument

    inst = instrument(cfg.telescope)
    cov = inst.coverage(PHASE_CENTRE[1])
    sigma = inst.sigma_rows()
    vis = Visibilities(uvw_m=cov.uvw_m, freq_hz=inst.freq_hz,
                       vis=np.zeros((cov.nrow, len(inst.freq_hz)), np.complex128),
                       sigma=sigma, ant1=cov.ant1, ant2=cov.ant2, time_s=cov.time_s)
    l_, m_ = radec_to_lm(truth.ra, truth.dec, *PHASE_CENTRE)
    data = draw_noise(rng, sigma, len(inst.freq_hz))
    for j in range(len(l_)):
        p = np.array([truth.flux_jy[j], math.log(truth.scale_arcsec[j] * ARCSEC_TO_RAD),
                      truth.g1[j], truth.g2[j], 0.0, 0.0])
        data += predict_source(vis, p, float(l_[j]), float(m_[j]))
    return dataclasses.replace(vis, vis=data)


def build_field_ms(path: Path, *, n: int, spacing_arcsec: float, seed: int,
                   cfg: SimulationConfig | None = None, pairs: bool = False) -> Truth:
    """Write the field's MS at ``path`` (replaced) and return its catalogue."""
    from radioshear.io.ms import write_ms
    from radioshear.observation import Observation

    cfg = cfg or SimulationConfig()
    rng = np.random.default_rng(seed)
    truth = draw_catalogue(rng, n, spacing_arcsec, pairs)
    vis = field_visibilities(cfg, truth, rng)
    obs = Observation(source_id=0, dirty=np.zeros((1, 1)), psf=np.zeros((2, 2)),
                      pixel_scale_arcsec=1.0, ra_rad=PHASE_CENTRE[0], dec_rad=PHASE_CENTRE[1],
                      noise_rms=0.0, visibilities=vis)
    write_ms(path, obs, telescope=cfg.telescope, overwrite=True)
    return truth


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MB (Linux: ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def vm_hwm_mb() -> float:
    """``VmHWM`` of /proc/self/status (peak RSS of this image, reset by exec), MB."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def warm_up(method) -> None:
    """The process's one-time start-up, apart from the field: a two-source field of 20
    antennas fitted (:func:`~radioshear.methods.lensfit.fit_field`), which imports what
    the fits import (scipy.interpolate, 1-2 s) and loads the compiled kernels from
    numba's cache (numba's own initialisation, 1-3 s)."""
    from radioshear.methods.lensfit import fit_field, predict_source
    from radioshear.observation.record import Visibilities

    rng = np.random.default_rng(0)
    nant, ntime = 20, 12
    x = rng.uniform(-3e3, 3e3, (nant, 3)) * np.array([1.0, 1.0, 0.01])
    a1, a2 = np.triu_indices(nant, 1)
    rows = []
    for k in range(ntime):  # the array rotated on the sky: antenna vectors per time
        c, s_ = math.cos(0.2 * k), math.sin(0.2 * k)
        xt = x @ np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        rows.append(xt[a2] - xt[a1])
    uvw = np.concatenate(rows)
    n = uvw.shape[0]
    vis = Visibilities(uvw_m=uvw, freq_hz=np.array([1.4e9]), sigma=np.full(n, 2e-5),
                       vis=np.zeros((n, 1), np.complex128), ant1=np.tile(a1, ntime),
                       ant2=np.tile(a2, ntime), time_s=np.repeat(np.arange(ntime) * 60.0, a1.size))
    lm = np.array([[2e-5, 0.0], [-2e-5, 1e-5]])
    data = rng.normal(0, 2e-5, (n, 1)) + 1j * rng.normal(0, 2e-5, (n, 1))
    for l_, m_ in lm:
        p = np.array([2e-3, math.log(2.0 * ARCSEC_TO_RAD), 0.1, -0.1, 0.0, 0.0])
        data = data + predict_source(vis, p, l_, m_)
    try:  # the types the field's reader returns (kernels are compiled per type)
        from radioshear.io.ms import read_ms_lensfit  # noqa: F401
        vis = dataclasses.replace(vis, vis=data.astype(np.complex64),
                                  sigma=vis.sigma.astype(np.float32))
    except ImportError:
        vis = dataclasses.replace(vis, vis=data)
    fit_field(vis, lm, method=method, flux_jy=[2e-3, 2e-3], scale_arcsec=[2.0, 2.0])


def measure(ms_path: Path, truth_path: Path, n_iter: int | None, reference: bool,
            seeding: str = "catalogue", posterior: bool = True,
            separation: str = "subtract") -> dict:
    """Read the MS once and fit its field (run in a fresh process: peak RSS is its own).

    The stages of :func:`radioshear.methods.lensfit.fit_field_ms`, timed one by one,
    after the process's one-time start-up (imports and :func:`warm_up`, timed apart).
    ``seeding="auto"``: no catalogue fluxes or sizes, the seeds found from the data (their
    time counted in the fit's).  ``posterior=False``: the ML estimate only (lensfit's
    default estimator; ``both=False`` skips the posterior that only fills ``extra``).
    ``separation``: as :func:`~radioshear.methods.lensfit.fit_field` (``"facet"``: no
    seeds, nothing subtracted)."""
    w0, c0 = time.perf_counter(), time.process_time()
    try:  # the lean reader of fit_field_ms (read_ms before it)
        from radioshear.io.ms import read_ms_lensfit as read_ms
    except ImportError:  # an older tree, for a before/after comparison
        from radioshear.io.ms import read_ms
    from radioshear.methods.lensfit import LensFit, fit_field_reference, radec_to_lm
    from radioshear.methods.lensfit.field import _fit_samples, _seeds
    from radioshear.methods.lensfit.field_samples import FieldSamples

    t = np.load(truth_path)
    method = LensFit(population="radiolensfit", pixel_window=None, both=posterior)
    warm_up(method)
    out = {"rss_start_mb": peak_rss_mb(), "start_s": time.perf_counter() - w0,
           "start_cpu_s": time.process_time() - c0}
    w0, c0 = time.perf_counter(), time.process_time()
    ms = read_ms(ms_path)
    out.update(read_s=time.perf_counter() - w0, read_cpu_s=time.process_time() - c0,
               rss_read_mb=peak_rss_mb(), n_vis=int(ms.visibilities.vis.size),
               n_flagged_vis=int(np.count_nonzero(ms.visibilities.flag)))
    l_, m_ = radec_to_lm(t["ra"], t["dec"], ms.ra_rad, ms.dec_rad)
    src = np.stack([l_, m_], 1)
    vis_ref = ms.visibilities if reference else None
    w0, c0 = time.perf_counter(), time.process_time()
    field = FieldSamples.build(ms.visibilities, method)
    del ms
    out["prepare_s"] = time.perf_counter() - w0
    if separation == "facet":
        seeds = None
    elif seeding == "auto":
        from radioshear.methods.lensfit.field_seeds import auto_seeds as _auto_seeds

        seeds = _auto_seeds(field, src, method)
    else:
        seeds = _seeds(src, t["flux_jy"], t["scale_arcsec"])
    try:
        res = _fit_samples(field, src, method, seeds, n_iter, separation=separation)
    except TypeError:  # a tree before fit_field's separation
        res = _fit_samples(field, src, method, seeds, n_iter)
    n = len(res)
    out.update(fit_s_per_source=(time.perf_counter() - w0) / n,
               fit_cpu_s_per_source=(time.process_time() - c0) / n,
               rss_peak_mb=peak_rss_mb(), vm_hwm_mb=vm_hwm_mb(), results=_summary(res, t))
    if reference:
        w0, c0 = time.perf_counter(), time.process_time()
        ref = fit_field_reference(vis_ref, src, method=method, n_iter=3)
        out.update(ref_s_per_source=(time.perf_counter() - w0) / n,
                   ref_cpu_s_per_source=(time.process_time() - c0) / n,
                   ref_results=_summary(ref, t))
    return out


def _summary(res, t) -> dict:
    e = np.array([[r.e1, r.e2, r.e1_err, r.e2_err] for r in res])
    ok = np.array([r.flag == 0 for r in res])
    pull = (e[ok, :2] - np.stack([t["g1"][ok], t["g2"][ok]], 1)) / e[ok, 2:4]
    return {"e": e.tolist(), "n_flagged": int((~ok).sum()),
            "pull_chi2_e1": float(np.mean(pull[:, 0] ** 2)),
            "pull_chi2_e2": float(np.mean(pull[:, 1] ** 2)),
            "n_grouped": int(sum("group_size" in r.extra for r in res)),
            "rmse_e1": float(np.sqrt(np.mean((e[ok, 0] - t["g1"][ok]) ** 2))),
            "rmse_e2": float(np.sqrt(np.mean((e[ok, 1] - t["g2"][ok]) ** 2))),
            "chi2_per_dof_median": float(np.median([r.extra.get("chi2_per_dof", np.nan)
                                                    for r in res])),
            "n_regridded": int(sum(r.extra.get("regridded", 0) for r in res))}


def _child(args_list: list[str], what: str = "--measure") -> dict:
    """Run :func:`measure` (or the build) in a fresh interpreter; its JSON result.

    Linux keeps a process's peak RSS (``ru_maxrss``) across ``fork`` and ``exec``, so the
    parent stays small: it builds nothing itself."""
    import json
    import subprocess

    cmd = [sys.executable, __file__, what, *args_list]
    done = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def _max_dev(a: dict, b: dict) -> float:
    """Largest |Δe| / σ between two result summaries."""
    ea, eb = np.array(a["e"]), np.array(b["e"])
    return float(np.max(np.abs(ea[:, :2] - eb[:, :2]) / eb[:, 2:4]))


def _markdown(rows: list[dict], argv: list[str]) -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    lines = [
        f"### lensfit on a field read from a Measurement Set ({datetime.date.today()})",
        "",
        f"Machine: {cpu}, {os.cpu_count()} cores, shared (load average "
        f"{rows[0]['load']:.1f} at the start); one thread. Command: "
        f"`{' '.join(['python', 'benchmarks/bench_field_ms.py', *argv])}`.",
        "MS built by radioshear (RadioLensfit2's own MS is not on this machine): default "
        "8 h AA4 track, 1 channel, radiometer noise, RadioLensfit2-like exponential discs "
        "(scale lengths 1.2-3.1″); " + ("catalogue positions only, the seeds found from the "
        "data; " if any("auto seeds" in r["sweeps"] for r in rows) else
        "catalogue positions, fluxes and sizes handed over; ")
        + "`LensFit(population=\"radiolensfit\", pixel_window=None)` (ML and posterior mean).",
        "",
        "χ²/N: the fits' median residual χ² per degree of freedom; pull χ²/N: mean of "
        "((e - truth)/σ_e)² per component over the unflagged sources (the reported errors' "
        "calibration); grouped: sources fitted jointly (separation joint).",
        "",
        "| spacing | separation | sweeps | start-up s, once (wall, CPU) | read s (wall, CPU) "
        "| read peak RSS MB | fit s/source (wall, CPU) | total s/source: fit + read share "
        "(wall, CPU) | × vs RadioLensfit2 5.2-5.7 s | RMSE e1, e2 | max Δe vs ≤ 6 sweeps (σ) "
        "| χ²/N | pull χ²/N e1, e2 | flagged | grouped | regridded | peak RSS MB |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s = r["results"]
        n = len(s["e"])
        wall = r["fit_s_per_source"] + r["read_s"] / n
        cpu = r["fit_cpu_s_per_source"] + r["read_cpu_s"] / n
        lines.append(
            f"| {r['field']} | {r['separation']} | {r['sweeps']} | {r['start_s']:.1f}, "
            f"{r['start_cpu_s']:.1f} "
            f"| {r['read_s']:.2f}, {r['read_cpu_s']:.2f} "
            f"| {r['rss_read_mb']:.0f} | {r['fit_s_per_source']:.3f}, "
            f"{r['fit_cpu_s_per_source']:.3f} | {wall:.3f}, {cpu:.3f} | "
            f"{RLF2_SECONDS[0] / wall:.0f}-{RLF2_SECONDS[1] / wall:.0f} | "
            f"{s['rmse_e1']:.4f}, {s['rmse_e2']:.4f} | {r['dev_sigma']:.3f} | "
            f"{s['chi2_per_dof_median']:.4f} | {s['pull_chi2_e1']:.2f}, "
            f"{s['pull_chi2_e2']:.2f} | {s['n_flagged']} | {s['n_grouped']} | "
            f"{s['n_regridded']} | {r['rss_peak_mb']:.0f} |")
        if "ref_s_per_source" in r:
            q = r["ref_results"]
            lines.append(
                f"| {r['field']} | | old path, 3 passes | | | | "
                f"{r['ref_s_per_source']:.3f}, {r['ref_cpu_s_per_source']:.3f} | | "
                f"{RLF2_SECONDS[0] / r['ref_s_per_source']:.1f}-"
                f"{RLF2_SECONDS[1] / r['ref_s_per_source']:.1f} | "
                f"{q['rmse_e1']:.4f}, {q['rmse_e2']:.4f} | {r['ref_dev_sigma']:.3f} | "
                f"{q['chi2_per_dof_median']:.4f} | {q['pull_chi2_e1']:.2f}, "
                f"{q['pull_chi2_e2']:.2f} | {q['n_flagged']} | | {q['n_regridded']} | |")
    lines += ["", f"RadioLensfit2 (issue 14, its own MS, one thread): "
              f"{RLF2_SECONDS[0]}-{RLF2_SECONDS[1]} s per source, {RLF2_RSS_MB} MB."]
    return "\n".join(lines)


def _runs(a, ms: Path, truth_path: Path, sep: str) -> list[dict]:
    """The sweep settings of ``a.sweeps`` on one field and separation, each in a fresh
    process; each compared with six sweeps' shapes when ``"6"`` is among them."""
    load = os.getloadavg()[0]
    tag = (", auto seeds" if a.seeding == "auto" else "") + \
        (", ML only" if a.estimate == "ml" else "")
    common = [a.seeding, a.estimate, sep]
    runs = []
    for sweeps in a.sweeps:
        if sweeps == "default":
            runs.append(("≤ 3 (default)" + tag, _child(
                [str(ms), str(truth_path), "None", "1" if a.reference else "0", *common])))
        elif sweeps == "1":
            runs.append(("1" + tag, _child([str(ms), str(truth_path), "1", "0", *common])))
    six = None
    if "6" in a.sweeps or a.reference:
        six = _child([str(ms), str(truth_path), "6", "0", *common])
        runs.append(("≤ 6" + tag, six))
    for sweeps, r in runs:
        r.update(sweeps=sweeps, load=load, dev_sigma=_max_dev(r["results"], six["results"])
                 if six else float("nan"))
        if "ref_results" in r:
            r["ref_dev_sigma"] = _max_dev(r["ref_results"], six["results"])
    return [r for _, r in runs]


def main(argv: list[str] | None = None) -> int:
    import json

    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--spacing", type=float, nargs="+", default=[80.0, 40.0])
    p.add_argument("--n", type=int, default=50)
    p.add_argument("--seed", type=int, default=14)
    p.add_argument("--work", type=Path, default=Path("/tmp/bench-field-ms"))
    p.add_argument("--reference", action="store_true", help="also time the old path")
    p.add_argument("--sweeps", nargs="+", default=["1", "default", "6"],
                   choices=["1", "default", "6"],
                   help="which sweep settings to time (with 6, or --reference, every other "
                        "setting's shapes are compared with six sweeps')")
    p.add_argument("--rebuild", action="store_true",
                   help="rebuild the MS even when --work holds one of the same n and seed")
    p.add_argument("--seeding", choices=["catalogue", "auto"], default="catalogue",
                   help="catalogue: positions, fluxes and sizes handed over (as to "
                        "RadioLensfit2); auto: positions only, seeds found from the data")
    p.add_argument("--estimate", choices=["both", "ml"], default="both",
                   help="both: the ML fit and the posterior (RadioLensfit2 computes its "
                        "posterior mean); ml: the ML estimate only")
    p.add_argument("--separation", nargs="+", default=["subtract"],
                   choices=["subtract", "facet", "joint"],
                   help="fit_field's separation (each timed apart): subtract (neighbour "
                        "subtraction, the default), facet (RadioLensfit2's: nothing "
                        "subtracted), joint (overlapping groups fitted jointly)")
    p.add_argument("--pairs", action="store_true",
                   help="n/2 close pairs (2-4″ apart) on the grid instead of n single sources")
    p.add_argument("--measure", nargs=7,
                   metavar=("MS", "TRUTH", "N_ITER", "REF", "SEEDING", "ESTIMATE", "SEP"),
                   help=argparse.SUPPRESS)
    p.add_argument("--build", nargs=6, metavar=("MS", "TRUTH", "N", "SPACING", "SEED", "PAIRS"),
                   help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.build:
        ms, truth_path, n, spacing, seed, pairs = a.build
        truth = build_field_ms(Path(ms), n=int(n), spacing_arcsec=float(spacing),
                               seed=int(seed), pairs=pairs == "1")
        np.savez(truth_path, **dataclasses.asdict(truth))
        print(json.dumps({"built": ms}))
        return 0
    if a.measure:
        ms, truth, n_iter, ref, seeding, estimate, sep = a.measure
        out = measure(Path(ms), Path(truth), None if n_iter == "None" else int(n_iter),
                      ref == "1", seeding, estimate == "both", sep)
        print(json.dumps(out))
        return 0
    a.work.mkdir(parents=True, exist_ok=True)
    rows = []
    for spacing in a.spacing:
        name = f"field-{spacing:g}" + ("-pairs" if a.pairs else "")
        ms, truth_path = a.work / f"{name}.ms", a.work / f"{name}-truth.npz"
        stamp = a.work / f"{name}.json"
        key = json.dumps({"n": a.n, "seed": a.seed, "spacing": spacing,
                          **({"pairs": True} if a.pairs else {})})
        if a.rebuild or not (truth_path.is_file() and stamp.is_file()
                             and stamp.read_text() == key):
            _child([str(ms), str(truth_path), str(a.n), str(spacing), str(a.seed),
                    "1" if a.pairs else "0"], "--build")
            stamp.write_text(key)
        for sep in a.separation:
            for r in _runs(a, ms, truth_path, sep):
                r.update(spacing=spacing, separation=sep,
                         field=f"{spacing:.0f}″" + (" pairs" if a.pairs else ""))
                rows.append(r)
                print(json.dumps({k: v for k, v in r.items() if "results" not in k}),
                      file=sys.stderr)
    print(_markdown(rows, argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
