r"""lensfit, SuperCALS and DeepShape on the metacal product in shear fields: rows, M and C.

:func:`measure_field_methods` draws a field exactly as
:func:`radioshear.calibration.fields.measure_field_metacal` does (the same shear,
galaxies, ring members, and the same noise streams: per ring member the data noise of the
cells, then the rotated fixnoise realisation, shared by the member's two shear signs), makes
each galaxy image's five metacal images once and measures them with every requested
estimator of :mod:`radioshear.calibration.metacal_methods`, with antithetic noise (the
images with ``(n, n_fix)`` and ``(−n, −n_fix)``, the row the means of ``e`` and ``R``;
``docs/calibration.md``).  The same seed therefore gives the galaxies and noise of a
``bench_metacal.py bias`` run.

:func:`methods_bias` fits M and C with :func:`radioshear.shear.estimators.shear_bias`
(``mean`` estimator, paired-noise): "uncalibrated" on ``⟨e⟩`` (the rows without their
response), "calibrated" on the per-field and per-sign ``⟨R⟩⁻¹⟨e⟩`` of the estimators'
*Responses* (rows' ``r11 … r22``).  The errors are the field bootstrap's: the unit
bootstrap resamples ``e`` with each field's ``⟨R⟩`` fixed, which breaks the e–R correlation
the calibration relies on (as in :func:`~radioshear.calibration.fields.metacal_bias`).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..config import SimulationConfig
from ..constants import DEG_TO_RAD
from ..errors import ConfigError
from ..imaging.metacal import DEFAULT_PARAMS, MetacalParams
from .metacal_methods import MC_METHODS, ProductShape, make_estimator

__all__ = ["METHOD_ROW_COLUMNS", "RESPONSE_COLUMNS", "measure_field_methods", "methods_bias"]

#: The response columns the shear estimators read (:mod:`radioshear.shear.estimators`).
RESPONSE_COLUMNS = ("r11", "r12", "r21", "r22")
#: Row columns: a shear run's, the response, the noshear size and the domain bit.
METHOD_ROW_COLUMNS = ("field", "unit", "member", "sign", "gamma1", "gamma2", "flux_jy",
                      "hlr_arcsec", "sersic_n", "g1_int", "g2_int", "e_int", "snr",
                      "dec_rad", "e1", "e2", "weight", "flag", "seconds", "size_arcsec",
                      "outside_domain", *RESPONSE_COLUMNS)


def _antithetic_mean(shapes: list[ProductShape]) -> ProductShape:
    flag = 0
    for s in shapes:
        flag |= s.flag
    extra = {k: float(np.mean([s.extra.get(k, np.nan) for s in shapes]))
             for k in shapes[0].extra}
    if flag:
        return ProductShape.failed(flag, **extra)
    return ProductShape(np.mean([s.e for s in shapes], axis=0),
                        np.mean([s.R for s in shapes], axis=0), 0, extra)


def _measure_all(estimators: dict, images: list[dict], timing: dict) -> dict:
    """Every estimator on the (antithetic) image sets of one galaxy image: name ->
    (ProductShape, seconds)."""
    out = {}
    for name, est in estimators.items():
        t0 = time.perf_counter()
        if name == "deepshape":
            got = est.shapes(images)
        else:
            got = [est.shape(imgs) for imgs in images]
        dt = time.perf_counter() - t0
        timing[name] = timing.get(name, 0.0) + dt
        out[name] = (_antithetic_mean(got), dt)
    return out


def measure_field_methods(field: int, *, seed: int, cfg: SimulationConfig, per_field: int,
                          methods=MC_METHODS, ring: int = 2, protocol: str = "paired-noise",
                          shear_max: float = 0.02, dec_deg: float | None = None,
                          params: MetacalParams = DEFAULT_PARAMS, antithetic: bool = True,
                          options: dict | None = None, timing: dict | None = None
                          ) -> dict[str, dict[str, np.ndarray]]:
    """Simulate field ``field`` and measure every galaxy image with each method on the
    product (module docstring).

    Parameters
    ----------
    field, seed, per_field, ring, protocol, shear_max, dec_deg, params, antithetic
        As :func:`radioshear.calibration.fields.measure_field_metacal`.  With
        ``"deepshape"`` the product's stamp is the grid (N² images); the other estimators
        cut their stamps from them (the same pixels as a smaller stamp).
    cfg : SimulationConfig
    methods : sequence of str
        Of :data:`~radioshear.calibration.metacal_methods.MC_METHODS`.
    options : dict of str -> dict, optional
        Per method the options of its estimator
        (:func:`~radioshear.calibration.metacal_methods.make_estimator`).
    timing : dict, optional
        Seconds added under ``setup, render, noise, metacal`` and one key per method.

    Returns
    -------
    dict of str -> dict of ndarray
        Per method the rows (:data:`METHOD_ROW_COLUMNS`, shape ``(per_field * len(signs),)``,
        in the order unit, member, sign); ``seconds`` is the method's own time.
    """
    from ..population import galsim_profile
    from ..simulate import draw_field, field_members, row_values, signs_of
    from .fields import field_product
    from .metacal import cells_snr, profile_cells

    methods = tuple(methods)
    bad = [m for m in methods if m not in MC_METHODS]
    if bad or not methods:
        raise ConfigError("methods", methods, f"a non-empty subset of {MC_METHODS}")
    t = timing if timing is not None else {}
    for key in ("setup", "render", "noise", "metacal"):
        t.setdefault(key, 0.0)
    t0 = time.perf_counter()
    draw = draw_field(field, seed=seed, cfg=cfg, shear_max=shear_max)
    if dec_deg is not None:
        draw = dataclasses.replace(draw, dec_rad=float(dec_deg) * DEG_TO_RAD)
    n, scale = cfg.imaging.image_size, cfg.imaging.pixel_scale_arcsec
    if "deepshape" in methods:
        params = dataclasses.replace(params, stamp=n)
    product = field_product(cfg, draw.dec_rad, params)
    estimators = {m: make_estimator(m, product, pixel_scale_arcsec=scale, ra_rad=draw.ra_rad,
                                    dec_rad=draw.dec_rad, options=(options or {}).get(m))
                  for m in methods}
    t["setup"] += time.perf_counter() - t0
    rows = {m: {k: [] for k in METHOD_ROW_COLUMNS} for m in methods}
    for unit, member, g in field_members(draw, cfg, per_field=per_field, ring=ring):
        t1 = time.perf_counter()
        noise = product.draw_noise(draw.streams["noise"])
        fix = product.draw_noise(draw.streams["noise"], rotated=True) \
            if params.fixnoise else None
        t["noise"] += time.perf_counter() - t1
        for s in signs_of(protocol):
            t1 = time.perf_counter()
            prof = galsim_profile(g, shear=(s * draw.gamma[0], s * draw.gamma[1]))
            cells = profile_cells(prof, n=n, pixel_scale_arcsec=scale)
            t2 = time.perf_counter()
            images = [product.metacal_images(cells + sg * noise,
                                             None if fix is None else sg * fix)
                      for sg in ((1.0, -1.0) if antithetic else (1.0,))]
            t["render"] += t2 - t1
            t["metacal"] += time.perf_counter() - t2
            got = _measure_all(estimators, images, t)
            base = row_values(draw, g, unit=unit, member=member, sign=s,
                              snr=cells_snr(cells, product.weights))
            for m, (res, dt) in got.items():
                vals = dict(base, e1=res.e[0], e2=res.e[1], weight=0.0 if res.flag else 1.0,
                            flag=res.flag, seconds=dt,
                            size_arcsec=res.extra.get("size_arcsec", np.nan),
                            outside_domain=res.extra.get("outside_domain", 0.0),
                            r11=res.R[0, 0], r12=res.R[0, 1], r21=res.R[1, 0],
                            r22=res.R[1, 1])
                for key in METHOD_ROW_COLUMNS:
                    rows[m][key].append(vals[key])
    return {m: {k: np.asarray(v) for k, v in r.items()} for m, r in rows.items()}


def methods_bias(rows: dict, *, ring: int = 2, protocol: str = "paired-noise",
                 n_boot: int = 1000, seed: int = 0) -> dict:
    """M and C of ``⟨e⟩`` (``"uncalibrated"``) and ``⟨R⟩⁻¹⟨e⟩`` (``"calibrated"``) of one
    method's rows, the response's mean and spread, the counts.

    Parameters
    ----------
    rows : dict of ndarray
        :data:`METHOD_ROW_COLUMNS` (:func:`measure_field_methods`).
    ring, protocol, n_boot, seed
        As :func:`radioshear.shear.estimators.shear_bias` (field bootstrap only).

    Returns
    -------
    dict
        ``uncalibrated``, ``calibrated`` (:func:`shear_bias` dicts), ``response``
        (``mean``, ``std`` of ``r11 … r22`` over the measured images), ``n_images``,
        ``n_flagged``, ``outside_domain`` (images DeepShape flagged outside its domain).
    """
    from ..shear.estimators import shear_bias, unit_table

    raw = {k: v for k, v in rows.items() if k not in RESPONSE_COLUMNS}
    out = {}
    for name, r in (("uncalibrated", raw), ("calibrated", rows)):
        tab = unit_table(r, ring=ring, protocol=protocol)
        out[name] = shear_bias(tab, protocol=protocol, estimator="mean", n_boot=n_boot,
                               seed=seed, unit_bootstrap=False)
    ok = np.asarray(rows["flag"]) == 0
    resp = np.stack([np.asarray(rows[c])[ok] for c in RESPONSE_COLUMNS], axis=1)
    out["response"] = {"mean": [float(v) for v in resp.mean(axis=0)],
                       "std": [float(v) for v in resp.std(axis=0)],
                       "columns": list(RESPONSE_COLUMNS)}
    out["n_images"] = int(len(ok))
    out["n_flagged"] = int((~ok).sum())
    out["outside_domain"] = int(np.sum(np.asarray(rows["outside_domain"]) > 0))
    return out
