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

__all__ = ["CALIBRATIONS", "PRODUCT_CALIBRATIONS", "ROW_COLUMNS", "VIS_PATHS", "measure_field",
           "measure_field_cells", "measure_field_product", "resolve_vis_path"]

#: How visibility methods get their data in a shear field: ``"full"``, every visibility
#: predicted, noised and reduced (the reference); ``"cells"``, the method's fast path
#: (:meth:`~radioshear.methods.base.ShapeMethod.fast_pointing`: lensfit's cells built
#: once per field, models summed into them, noise drawn per cell); ``"auto"``, ``cells``
#: when the method has a fast path, else ``full``.
VIS_PATHS = ("auto", "cells", "full")
#: Calibrations of a shear run's measurements: ``"none"``; ``"self"``
#: (:mod:`radioshear.calibration.selfcal`, on the fast visibility path); ``"metacal"``
#: and ``"fpfs"`` (adaptive moments, or AnaCal's FPFS, on the metacalibration product,
#: :mod:`radioshear.calibration.fields`: the estimator is then the calibration's, with
#: the moments method's name).
CALIBRATIONS = ("none", "self", "metacal", "fpfs")
#: The calibrations that measure the metacalibration product themselves.
PRODUCT_CALIBRATIONS = ("metacal", "fpfs")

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


def resolve_vis_path(vis_path: str, method_cls) -> str:
    """``"cells"`` or ``"full"``: what ``vis_path`` (:data:`VIS_PATHS`) means for a method."""
    from ..errors import ConfigError

    if vis_path not in VIS_PATHS:
        raise ConfigError("vis_path", vis_path, f"one of {VIS_PATHS}")
    fast = bool(getattr(method_cls, "has_fast_path", False))
    if vis_path == "cells" and not fast:
        raise ConfigError("vis_path", vis_path,
                          f"'full' or 'auto' ({getattr(method_cls, 'name', method_cls)!r} "
                          "has no fast visibility path)")
    if vis_path == "auto":
        return "cells" if fast else "full"
    return vis_path


def measure_field(field: int, *, seed: int, cfg: SimulationConfig, method, per_field: int,
                  ring: int = 2, protocol: str = "pairs", shear_max: float = 0.1,
                  timing: dict | None = None, vis_path: str = "full",
                  calibration: str = "none") -> dict[str, np.ndarray]:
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
    vis_path : {"full", "cells"}
        ``"cells"``: :func:`measure_field_cells` (the method's fast visibility path).
    calibration : {"none", "self"}
        :data:`CALIBRATIONS`; ``"self"`` needs ``vis_path="cells"``
        (:func:`measure_field_cells`).

    Returns
    -------
    dict of ndarray
        One entry per :data:`ROW_COLUMNS` key, shape ``(per_field * len(signs),)``, in the
        order unit, member, sign.
    """
    from ..simulate import field_images

    if vis_path == "cells":
        return measure_field_cells(field, seed=seed, cfg=cfg, method=method,
                                   per_field=per_field, ring=ring, protocol=protocol,
                                   shear_max=shear_max, timing=timing,
                                   calibration=calibration)
    if calibration != "none":
        from ..errors import ConfigError

        raise ConfigError("calibration", calibration, "'none' on the full visibility path")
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


def measure_field_cells(field: int, *, seed: int, cfg: SimulationConfig, method,
                        per_field: int, ring: int = 2, protocol: str = "pairs",
                        shear_max: float = 0.1, timing: dict | None = None,
                        calibration: str = "none") -> dict[str, np.ndarray]:
    """:func:`measure_field` on the method's fast visibility path: no images, no
    visibilities; per field the pointing's geometry once, per galaxy image its sky model
    into the method's reduced data (:meth:`~radioshear.methods.base.ShapeMethod.fast_pointing`).

    The galaxies, shears, rings and protocol are those of :func:`measure_field` (the same
    streams); the noise is the same law drawn in the method's reduced space (stream
    ``noise``, one realisation per ring member, shared by its two signs under
    ``paired-noise``), so rows agree with the full path statistically, not bit for bit.
    ``snr`` is the method's model SNR; ``image`` time is the noise draws.

    ``calibration="self"`` self-calibrates every image
    (:func:`radioshear.calibration.selfcal.self_calibrate`, its resimulation noise from the
    field's stream ``selfcal``, one draw per ring member shared by its signs like the
    image noise): the rows gain :data:`~radioshear.calibration.selfcal.SELFCAL_COLUMNS`
    (time in ``calibrate``); ``e1, e2`` stay the measured ones and the estimator divides
    by the mean response (``b`` is a diagnostic: subtracting it per galaxy counts the
    multiplicative noise bias twice, ``R`` already holds it).
    """
    from ..simulate import draw_field, field_members, lensed_model, row_values, signs_of
    from ..telescope import instrument

    t = {"setup": 0.0, "render": 0.0, "image": 0.0, "measure": 0.0}
    cal = _calibrator(calibration, cfg)
    signs = signs_of(protocol)
    t0 = time.perf_counter()
    draw = draw_field(field, seed=seed, cfg=cfg, shear_max=shear_max)
    inst = instrument(cfg.telescope)
    cov = inst.coverage(draw.dec_rad)
    path = method.fast_pointing(uvw_m=cov.uvw_m, freq_hz=inst.freq_hz,
                                sigma=inst.sigma_rows(),
                                pixel_scale_arcsec=cfg.imaging.pixel_scale_arcsec,
                                image_size=cfg.imaging.image_size)
    del cov
    t["setup"] += time.perf_counter() - t0
    columns = dict(ROW_COLUMNS, **(cal.columns if cal else {}))
    rows = {k: [] for k in columns}
    for unit, member, g in field_members(draw, cfg, per_field=per_field, ring=ring):
        t1 = time.perf_counter()
        noise = path.draw_noise(draw.streams["noise"])
        cal_noise = path.draw_noise(draw.streams["selfcal"]) if cal else None
        t["image"] += time.perf_counter() - t1
        for s in signs:
            t1 = time.perf_counter()
            model = lensed_model(g, cfg, (s * draw.gamma[0], s * draw.gamma[1]))
            t2 = time.perf_counter()
            res, snr = path.measure(model, noise)
            t["render"] += t2 - t1
            t["measure"] += time.perf_counter() - t2
            vals = row_values(draw, g, unit=unit, member=member, sign=s, snr=snr)
            vals.update(e1=res.e1, e2=res.e2, weight=res.weight, flag=res.flag,
                        seconds=res.seconds)
            if cal:
                t3 = time.perf_counter()
                vals.update(cal(path, res, cal_noise))
                t["calibrate"] = t.get("calibrate", 0.0) + time.perf_counter() - t3
            for key in columns:
                rows[key].append(vals[key])
    if timing is not None:
        for key, v in t.items():
            timing[key] = timing.get(key, 0.0) + v
    return {k: np.asarray(v, dtype=columns[k]) for k, v in rows.items()}




class _SelfCal:
    """Self-calibrate one measured image: its row values (response, bias, raw e)."""

    def __init__(self, cfg: SimulationConfig):
        from ..calibration.selfcal import SELFCAL_COLUMNS, SelfCalibration

        self.settings = SelfCalibration()
        self.image_size = cfg.imaging.image_size
        self.pixel_scale = cfg.imaging.pixel_scale_arcsec
        self.columns = {c: (np.int64 if c == "cal_flag" else np.float64)
                        for c in SELFCAL_COLUMNS}

    def __call__(self, path, res, noise) -> dict:
        from ..calibration.selfcal import self_calibrate

        return self_calibrate(path, res, noise, image_size=self.image_size,
                              pixel_scale_arcsec=self.pixel_scale, settings=self.settings)


def _calibrator(calibration: str, cfg: SimulationConfig):
    from ..errors import ConfigError

    if calibration not in ("none", "self"):
        raise ConfigError("calibration", calibration, "'none' or 'self' on the fast path")
    return _SelfCal(cfg) if calibration == "self" else None


def measure_field_product(field: int, *, seed: int, cfg: SimulationConfig, per_field: int,
                          ring: int = 2, protocol: str = "pairs", shear_max: float = 0.1,
                          timing: dict | None = None, calibration: str = "metacal",
                          method: str = "moments") -> dict[str, np.ndarray]:
    """A shear field measured on the metacalibration product (``calibration`` in
    :data:`PRODUCT_CALIBRATIONS`), as rows of :data:`ROW_COLUMNS` plus the response
    ``r11 … r22`` (the estimator divides by its mean), ``e1_raw, e2_raw`` and
    ``sigma_arcsec`` (the adaptive-moment size; NaN for FPFS).

    ``method`` ``"moments"``: metacal's adaptive moments (or FPFS); ``"lensfit"``,
    ``"supercals"``, ``"deepshape"`` (metacal only): that method's estimator on the
    product (:mod:`radioshear.calibration.metacal_methods`; lensfit on its own product,
    :data:`~radioshear.calibration.metacal_methods.LENSFIT_PRODUCT`)."""
    from ..calibration.anacal import measure_field_anacal
    from ..calibration.fields import measure_field_metacal

    kw = dict(seed=seed, cfg=cfg, per_field=per_field, ring=ring, protocol=protocol,
              shear_max=shear_max)
    if method != "moments":
        return _measure_field_method_product(field, method, timing, kw)
    if calibration == "metacal":
        rows = measure_field_metacal(field, timing=timing, **kw)
    else:
        rows = measure_field_anacal(field, **kw)
    out = {k: np.asarray(rows[k], dtype=ROW_COLUMNS[k]) for k in ROW_COLUMNS}
    for k in ("r11", "r12", "r21", "r22"):
        out[k] = np.asarray(rows[k.upper()], np.float64)
    out["e1_raw"], out["e2_raw"] = out["e1"].copy(), out["e2"].copy()
    out["sigma_arcsec"] = np.asarray(rows.get("sigma_arcsec", np.full(len(out["e1"]),
                                                                      np.nan)), np.float64)
    return out


def _measure_field_method_product(field: int, method: str, timing, kw) -> dict:
    """:func:`measure_field_product` for lensfit, SuperCALS or DeepShape."""
    from ..calibration.metacal_methods import LENSFIT_PRODUCT, MC_METHODS
    from ..calibration.metacal_methods_fields import measure_field_methods
    from ..errors import ConfigError
    from ..imaging.metacal import MetacalParams

    if method not in MC_METHODS:
        raise ConfigError("method", method, f"'moments' or one of {MC_METHODS} on the "
                          "metacalibration product")
    params = LENSFIT_PRODUCT if method == "lensfit" else MetacalParams()
    rows = measure_field_methods(field, methods=(method,), params=params, timing=timing,
                                 **kw)[method]
    out = {k: np.asarray(rows[k], dtype=ROW_COLUMNS[k]) for k in ROW_COLUMNS}
    for k in ("r11", "r12", "r21", "r22"):
        out[k] = np.asarray(rows[k], np.float64)
    out["e1_raw"], out["e2_raw"] = out["e1"].copy(), out["e2"].copy()
    out["sigma_arcsec"] = np.asarray(rows["size_arcsec"], np.float64)
    return out
