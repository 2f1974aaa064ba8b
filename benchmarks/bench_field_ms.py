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

Then, one thread: :func:`radioshear.methods.lensfit.fit_field_ms` reads the MS once
(:func:`radioshear.io.ms.read_ms_lensfit`) and fits every source, seeded from the
catalogue (positions, fluxes and sizes handed over, as to RadioLensfit2).  Reported: read
seconds and peak RSS (``resource.getrusage``), fit seconds per source (every source, the
field set-up included), the RMSE of e1/e2 against the truth, median χ²/N and the flagged
count; with ``--reference`` also the old path (:func:`fit_field_reference`, three passes,
unseeded) on the same data.  A Markdown block for ``benchmarks/RESULTS.md`` is printed.

Run (the figures in RESULTS.md were made so)::

    nice -n 5 taskset -c 0 .venv/bin/python benchmarks/bench_field_ms.py \\
        [--spacing 80 40] [--n 50] [--seed 14] [--work /tmp/bench-field-ms] [--reference]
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


def draw_catalogue(rng: np.random.Generator, n: int, spacing_arcsec: float) -> Truth:
    """``n`` RadioLensfit2-like exponential discs on a grid about :data:`PHASE_CENTRE`."""
    from radioshear.population import draw_galaxy

    pop = PopulationConfig(size_preset="radiolensfit")
    rows = []
    while len(rows) < n:
        g = draw_galaxy(rng, pop)
        alpha = g.hlr_arcsec / EXPONENTIAL_HLR_PER_SCALE
        if ALPHA_RANGE_ARCSEC[0] <= alpha <= ALPHA_RANGE_ARCSEC[1]:
            rows.append((g.flux_jy, alpha, g.g1, g.g2))
    flux, alpha, g1, g2 = (np.array(c) for c in zip(*rows, strict=True))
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
                   cfg: SimulationConfig | None = None) -> Truth:
    """Write the field's MS at ``path`` (replaced) and return its catalogue."""
    from radioshear.io.ms import write_ms
    from radioshear.observation import Observation

    cfg = cfg or SimulationConfig()
    rng = np.random.default_rng(seed)
    truth = draw_catalogue(rng, n, spacing_arcsec)
    vis = field_visibilities(cfg, truth, rng)
    obs = Observation(source_id=0, dirty=np.zeros((1, 1)), psf=np.zeros((2, 2)),
                      pixel_scale_arcsec=1.0, ra_rad=PHASE_CENTRE[0], dec_rad=PHASE_CENTRE[1],
                      noise_rms=0.0, visibilities=vis)
    write_ms(path, obs, telescope=cfg.telescope, overwrite=True)
    return truth


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MB (Linux: ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
