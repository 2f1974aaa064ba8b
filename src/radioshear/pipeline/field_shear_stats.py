r"""M, C, the blending penalty and the number density from field shear rows.

The rows are :func:`~radioshear.pipeline.field_shear.measure_field_shear`'s: one per
weak-lensing galaxy image, each variant (a separation, or the galaxy isolated) in its own
columns.  Everything here reuses the estimators of :mod:`radioshear.shear.estimators`
(``ring = 2``: the field and its 90° twin; ``protocol = "paired-noise"``: ±γ on the same
noise; the ``"weighted"`` estimator), on rows built from the variant's columns:

* **Common galaxies, common weights.**  A variant is compared with the isolated fits on
  the units measured in both (every image of the galaxy, flag 0, in both variants), and
  every variant's rows carry the *isolated* fit's weights (``weight_from``), so that
  selection and weighting are the same and the variants differ by their measurements only.
* **Paired difference.**  ``ΔM = M_v − M_iso`` is the ``M`` of rows whose ellipticity is
  ``e_v − e_iso + s γ`` (``s`` the image's shear sign): the estimators' ``M`` and ``C``
  are linear in ``e`` at fixed weights, so this is the difference exactly, and its
  bootstrap error holds only the scatter of the difference, which is small where the
  field and the isolated fit agree (same galaxy, same noise).
* **By distance to the nearest neighbour** (:data:`DISTANCE_BINS_ARCSEC`, any source of
  the field): M, ΔM and the shape RMSE ``sqrt(mean((e − g_true)²))`` per component, field
  over isolated (the ratio's error: the field bootstrap of the same galaxies).
* **Number density**: weak-lensing galaxies per arcmin² of field, and those kept by a
  variant (every image flag 0).
"""

from __future__ import annotations

import math

import numpy as np

from ..constants import UJY_TO_JY
from ..errors import DataError

__all__ = ["DISTANCE_BINS_ARCSEC", "PROTOCOL", "RING", "estimator_rows", "difference_rows",
           "unit_keys", "field_shear_summary"]

#: Edges of the nearest-neighbour distance bins, arcsec.
DISTANCE_BINS_ARCSEC = (0.0, 3.0, 10.0, 30.0, math.inf)
PROTOCOL = "paired-noise"
RING = 2
ISOLATED = "isolated"


def _require(rows: dict, variant: str):
    need = [f"{f}_{variant}" for f in ("e1", "e2", "weight", "flag")]
    missing = [c for c in need if c not in rows]
    if missing:
        raise DataError(f"field shear rows lack the column(s) {missing}")


def estimator_rows(rows: dict, variant: str, *, weight_from: str | None = ISOLATED) -> dict:
    """The estimators' row table of one variant (:data:`~radioshear.shear.estimators.
    _ROW_FIELDS` columns): its ``e``, ``flag``; weights of ``weight_from`` (None: its own).
    """
    _require(rows, variant)
    w = variant if weight_from is None else weight_from
    _require(rows, w)
    out = {c: rows[c] for c in ("field", "unit", "member", "sign", "gamma1", "gamma2",
                                "e_int", "flux_jy", "snr")}
    out.update(e1=rows[f"e1_{variant}"], e2=rows[f"e2_{variant}"],
               weight=rows[f"weight_{w}"], flag=rows[f"flag_{variant}"])
    return out


def difference_rows(rows: dict, variant: str, reference: str = ISOLATED) -> dict:
    """Rows whose ``M`` and ``C`` are ``M_variant − M_reference`` (module docstring):
    ``e = e_v − e_ref + s γ``, weights of the reference, flagged where either is."""
    out = estimator_rows(rows, variant, weight_from=reference)
    _require(rows, reference)
    s = np.asarray(rows["sign"], float)
    out["e1"] = rows[f"e1_{variant}"] - rows[f"e1_{reference}"] + s * rows["gamma1"]
    out["e2"] = rows[f"e2_{variant}"] - rows[f"e2_{reference}"] + s * rows["gamma2"]
    out["flag"] = np.maximum(rows[f"flag_{variant}"], rows[f"flag_{reference}"])
    return out


def unit_keys(t) -> np.ndarray:
    """``field * 2**20 + unit`` of each unit of a :class:`UnitTable` (its order)."""
    return t.field.astype(np.int64) * 2**20 + t.unit.astype(np.int64)


def _unit_values(rows: dict, t, column: str) -> np.ndarray:
    """A per-galaxy column (the same in all of a unit's images) in ``t``'s unit order."""
    key = np.asarray(rows["field"], np.int64) * 2**20 + np.asarray(rows["unit"], np.int64)
    first = {}
    for k, v in zip(key.tolist(), np.asarray(rows[column]).tolist(), strict=True):
        first.setdefault(k, v)
    return np.array([first[k] for k in unit_keys(t).tolist()], float)


def _bias(table, mask, n_boot: int, seed: int) -> dict:
    from ..shear.estimators import shear_bias

    return shear_bias(table, protocol=PROTOCOL, estimator="weighted", n_boot=n_boot,
                      seed=seed, mask=mask, unit_bootstrap=True)


def _rmse_ratio(rows, variant, ok_img, fields, n_boot, seed) -> dict:
    """RMSE of ``e − g_true`` per component for the variant and the isolated fits on the
    images ``ok_img``, their ratio and its field-bootstrap error."""
    if not ok_img.any():
        return {"rmse": [None, None], "rmse_isolated": [None, None], "ratio": [None, None],
                "ratio_err": [None, None], "n_images": 0}
    f = np.asarray(rows["field"])[ok_img]
    uf, inv = np.unique(f, return_inverse=True)
    sq = {}
    for v in (variant, ISOLATED):
        sq[v] = np.stack([np.bincount(inv, (rows[f"e{a}_{v}"][ok_img]
                                            - rows[f"g{a}_true"][ok_img]) ** 2,
                                      minlength=len(uf)) for a in (1, 2)], axis=1)
    cnt = np.bincount(inv, minlength=len(uf)).astype(float)

    def ratio(idx):
        n = cnt[idx].sum(axis=-1)[..., None]
        a = np.sqrt(sq[variant][idx].sum(axis=-2) / n)
        b = np.sqrt(sq[ISOLATED][idx].sum(axis=-2) / n)
        return a, b, a / b

    a, b, r = ratio(np.arange(len(uf)))
    err = [None, None]
    if len(uf) > 2 and n_boot > 1:
        rng = np.random.default_rng([seed, 0xF5, len(uf)])
        boot = ratio(rng.integers(0, len(uf), size=(n_boot, len(uf))))[2]
        err = [float(np.std(x[np.isfinite(x)], ddof=1)) if np.isfinite(x).sum() > 1
               else None for x in boot.T]
    return {"rmse": a.tolist(), "rmse_isolated": b.tolist(), "ratio": r.tolist(),
            "ratio_err": err,
            "n_images": int(ok_img.sum()), "n_fields": int(len(fields))}


def _variant_block(rows, variant, iso_t, d_unit, n_boot, seed) -> dict:
    from ..shear.estimators import unit_table

    t = unit_table(estimator_rows(rows, variant), ring=RING, protocol=PROTOCOL)
    dt = unit_table(difference_rows(rows, variant), ring=RING, protocol=PROTOCOL)
    common = t.ok & iso_t.ok
    key_img = (np.asarray(rows["field"], np.int64) * 2**20
               + np.asarray(rows["unit"], np.int64))
    ok_keys = set(unit_keys(t)[common].tolist())
    ok_img = np.array([k in ok_keys for k in key_img.tolist()], bool)
    block = {"all": {"M": _bias(t, common, n_boot, seed),
                     "M_isolated": _bias(iso_t, common, n_boot, seed),
                     "delta": _bias(dt, common, n_boot, seed),
                     "shape": _rmse_ratio(rows, variant, ok_img, np.unique(rows["field"]),
                                          n_boot, seed),
                     "n_units": int(common.sum())},
             "kept_fraction": float(t.ok.sum() / max(t.n_units, 1)),
             "bins": []}
    d_img = np.asarray(rows["d_nn_arcsec"], float)
    edges = DISTANCE_BINS_ARCSEC
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        m = common & (d_unit >= lo) & (d_unit < hi)
        img = ok_img & (d_img >= lo) & (d_img < hi)
        block["bins"].append({"lo": lo, "hi": hi if math.isfinite(hi) else None,
                              "n_units": int(m.sum()),
                              "M": _bias(t, m, n_boot, seed),
                              "delta": _bias(dt, m, n_boot, seed),
                              "shape": _rmse_ratio(rows, variant, img,
                                                   np.unique(np.asarray(rows["field"])[img]),
                                                   n_boot, seed)})
    far = common & (d_unit >= 3.0)
    far_img = ok_img & (d_img >= 3.0)
    block["beyond_3arcsec"] = {"n_units": int(far.sum()), "delta": _bias(dt, far, n_boot, seed),
                               "shape": _rmse_ratio(rows, variant, far_img,
                                                    np.unique(np.asarray(rows["field"])[far_img]),
                                                    n_boot, seed)}
    return block


def field_shear_summary(rows: dict, *, variants, n_fields: int, area_arcmin2: float,
                        n_boot: int = 1000, seed: int = 0, flux_min_ujy: float = 0.0
                        ) -> dict:
    """M, C, ΔM, shape RMSE, by neighbour distance, and the density (module docstring).

    Parameters
    ----------
    rows : dict of str -> ndarray
        :func:`~radioshear.pipeline.field_shear.run_field_shear`'s rows (with the
        ``isolated`` variant).
    variants : sequence of str
        The separations to summarise (each against the isolated fits).
    n_fields : int
    area_arcmin2 : float
        Area of one field.
    n_boot, seed : int
        Bootstrap resamples and seed (fixed: the summary is a function of the rows).
    flux_min_ujy : float
        A stricter weak-lensing cut: only galaxies at least this bright (µJy; a cut on
        a true quantity all of a unit's images share, so it cannot bias the shear).

    Returns
    -------
    dict
        ``isolated`` (M over all its measured units), ``variants`` (per separation: ``all``
        with ``M``, ``M_isolated`` and ``delta`` as :func:`~radioshear.shear.estimators.
        shear_bias` returns them, ``shape`` RMSEs; ``bins`` the same per distance bin;
        ``beyond_3arcsec``; ``kept_fraction``), ``density`` (arcmin⁻²), ``n_fields``,
        ``n_galaxies``.
    """
    from ..shear.estimators import unit_table

    if flux_min_ujy > 0:
        keep = np.asarray(rows["flux_jy"]) >= flux_min_ujy * UJY_TO_JY
        rows = {c: np.asarray(v)[keep] for c, v in rows.items()}
    iso_t = unit_table(estimator_rows(rows, ISOLATED), ring=RING, protocol=PROTOCOL)
    d_unit = _unit_values(rows, iso_t, "d_nn_arcsec")
    area = n_fields * float(area_arcmin2)
    out = {"n_fields": int(n_fields), "n_galaxies": int(iso_t.n_units),
           "flux_min_ujy": float(flux_min_ujy),
           "isolated": _bias(iso_t, None, n_boot, seed),
           "density": {"wl": iso_t.n_units / area,
                       "isolated_kept": float(iso_t.ok.sum()) / area},
           "distance_bins_arcsec": [e if math.isfinite(e) else None
                                    for e in DISTANCE_BINS_ARCSEC],
           "variants": {}}
    for v in variants:
        block = _variant_block(rows, v, iso_t, d_unit, n_boot, seed)
        out["density"][f"{v}_kept"] = block["kept_fraction"] * iso_t.n_units / area
        out["variants"][v] = block
    return out
