"""The measurement loop of a shear field: simulate its images, measure them in batches.

The images come from the simulation stage (:func:`radioshear.simulate.field_images`, one
pointing and one shear per field); each is measured by a shape method's
``measure_many``, and the per-image rows (:data:`ROW_COLUMNS`) are what a shear run's
shards store (:mod:`radioshear.pipeline.shear`).
"""

from __future__ import annotations

import time

import numpy as np

from ..config import SimulationConfig

__all__ = ["ROW_COLUMNS", "measure_field"]

#: Per-image columns returned by :func:`measure_field` (and stored in shards).
ROW_COLUMNS = {
    "field": np.int64,  # field index
    "unit": np.int64,  # unit (drawn galaxy) index within the field
    "member": np.int64,  # ring member j (rotation j π / ring)
    "sign": np.int64,  # +1: lensed by +γ, -1: by -γ (paired-noise only)
    "gamma1": np.float64,  # the field's shear γ (the applied shear is sign × γ)
    "gamma2": np.float64,
    "e1": np.float64,  # measured ellipticity (reduced shear), NaN when flagged
    "e2": np.float64,
    "weight": np.float64,  # the method's shear weight (0 when flagged)
    "flag": np.int64,  # radioshear.errors.Flag bits
    "flux_jy": np.float64,  # true flux, Jy
    "hlr_arcsec": np.float64,
    "sersic_n": np.float64,
    "g1_int": np.float64,  # intrinsic ellipticity of this member (after rotation)
    "g2_int": np.float64,
    "e_int": np.float64,  # |g_int|
    "snr": np.float64,  # visibility SNR sqrt(Σ|V|²/σ²) of the noiseless lensed model
    "dec_rad": np.float64,  # the field's pointing
    "seconds": np.float64,  # wall time of the method's measure()
}


def measure_field(field: int, *, seed: int, cfg: SimulationConfig, method, per_field: int,
                  ring: int = 2, protocol: str = "pairs", shear_max: float = 0.1,
                  timing: dict | None = None) -> dict[str, np.ndarray]:
    """Simulate and measure every galaxy image of field ``field``.

    Parameters
    ----------
    field, seed : int
        Field index and master seed (:mod:`radioshear.simulate.fields`).
    cfg : SimulationConfig
    method : ShapeMethod
        An instance (``radioshear.methods.get_method``); visibility methods get visibilities.
    per_field, ring, protocol, shear_max
        As :func:`radioshear.simulate.field_images`.
    timing : dict, optional
        Seconds spent are added under ``setup, render, image, measure``.

    Returns
    -------
    dict of ndarray
        One entry per :data:`ROW_COLUMNS` key, shape ``(per_field * len(signs),)``, in the
        order unit, member, sign.
    """
    from ..simulate import field_images

    t = {"setup": 0.0, "render": 0.0, "image": 0.0, "measure": 0.0}
    rows = {k: [] for k in ROW_COLUMNS}
    # image methods that measure in batches (DeepShape) get up to batch_size images at once
    batch = 1 if method.needs_visibilities else max(1, int(getattr(method, "batch_size", 1)))
    pending: list = []

    def flush():
        t3 = time.perf_counter()
        results = method.measure_many([obs for obs, _ in pending])
        t["measure"] += time.perf_counter() - t3
        for (_, vals), res in zip(pending, results, strict=True):
            vals.update(e1=res.e1, e2=res.e2, weight=res.weight, flag=res.flag,
                        seconds=res.seconds)
            for key in ROW_COLUMNS:
                rows[key].append(vals[key])
        pending.clear()

    for item in field_images(field, seed=seed, cfg=cfg, per_field=per_field, ring=ring,
                             protocol=protocol, shear_max=shear_max,
                             visibilities=bool(method.needs_visibilities), timing=t):
        pending.append(item)
        if len(pending) >= batch:
            flush()
    if pending:
        flush()
    if timing is not None:
        for key, v in t.items():
            timing[key] = timing.get(key, 0.0) + v
    return {k: np.asarray(v, dtype=ROW_COLUMNS[k]) for k, v in rows.items()}
