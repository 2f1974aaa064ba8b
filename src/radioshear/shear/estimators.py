r"""Shear estimators and the linear shear bias ``γ_meas = (1 + M) γ_true + C``.

Input is the per-image table of :func:`radioshear.pipeline.fields.measure_field` (columns
:data:`~radioshear.pipeline.fields.ROW_COLUMNS`).  Everything here is a deterministic function
of that table and of an integer seed for the bootstraps.

Units and drops
---------------
Rows are grouped into *units*: the ``ring`` rotated members of one drawn galaxy, each at
every shear sign of the protocol.  A unit is used only if **all** its images were measured
(flag 0, finite ``e``): a pair is dropped whole if either member fails, and with the
paired-noise protocol the ``+γ`` and ``-γ`` images are dropped together, so both signs
always hold the same galaxies.

Per-field shear
---------------
For field f, sign s and component α,

.. math::
    \hat g_{f,s,α} = \frac{Σ_u W_u Σ_j e_{u,j,s,α}}{K Σ_u W_u},

with ``K = ring`` and, for the two estimators,

``"mean"``
    ``W_u = 1``: the plain mean of the ellipticities.
``"weighted"``
    ``W_u`` = the mean of the method's weights over the unit's images.  One weight per
    unit (not per image) keeps the exact cancellation of intrinsic shape within a ring,
    which per-image weights would undo as soon as two members' weights differ; flagged
    images have weight 0 but already drop their unit.

Responses (calibrated rows)
---------------------------
When the rows carry a shear response per image (columns ``r11, r12, r21, r22``: the
response matrix ``R_{αβ} = ∂e_α/∂g_β`` of metacalibration or of self-calibration,
:mod:`radioshear.calibration`), the per-field shear divides by the weighted mean
response instead of by ``K``:

.. math::
    \hat g_{f,s} = \Big(Σ_u W_u Σ_j R_{u,j,s}\Big)^{-1} Σ_u W_u Σ_j e_{u,j,s},

a 2×2 solve per field and sign (Sheldon & Huff 2017, eq. 8: the mean response, never a
per-galaxy division, which would be noisy and biased).  Without those columns ``R = 1``
and the formula above is recovered exactly.

Bias
----
``protocol = "pairs"``: per component, ordinary least squares of the residual
``\hat g_{f,+} − γ_f`` against ``γ_f`` over fields; ``M`` is the slope, ``C`` the intercept.

``protocol = "paired-noise"``: with ``d_f = (\hat g_{f,+} − \hat g_{f,−})/2`` and
``s_f = (\hat g_{f,+} + \hat g_{f,−})/2``, ``M`` is the slope of ``d_f − γ_f`` against ``γ_f``
(the odd part of the response; shape noise and most measurement noise cancel in the
difference) and ``C`` the intercept of ``s_f`` against ``γ_f`` (the even part).

Errors
------
* ``*_err``: standard deviation over ``n_boot`` bootstrap resamples of the fields (fields
  drawn with replacement, the fit redone), as in the reference.
* ``*_err_units``: standard deviation over bootstrap resamples of the units within each
  field (fields kept, units drawn with replacement per field, per-field shears and the fit
  redone) -- the "bootstrap over pairs".
* ``*_err_ols``: the analytic OLS standard errors (from the scatter about the fit,
  :func:`radioshear.metrics.ols`, the fit used for ``M`` and ``C`` too).

The field bootstrap needs a few tens of fields: with ~10 some resamples hold only a few
distinct shears and give wild slopes (its error is then much larger than the OLS one).
When the response varies from field to field (each field has its own PSF), the field
bootstrap includes that scatter and the unit bootstrap does not; ``M_err`` is the field
bootstrap's.

Selection curves
----------------
``M`` and ``C`` after a cut, recomputed with the same estimator, for four cut variables
(:data:`CUTS`).  **Cuts act on units**: a unit is kept only if every one of its images
passes, so a cut never breaks a ring or a ± pair.  Cuts on *true* quantities that all
members share (intrinsic ``|g|``, flux) cannot bias the shear; cuts on quantities that
depend on the lensed or measured image (SNR of the lensed model, measured ``|ê|``) can
induce selection bias, which is part of what the curves show.  Thresholds are quantiles
of the cut variable over the used units (keeping 100 %, 90 %, ..., 30 %); errors are from
the field bootstrap (the headline's resamples, so the uncut point repeats the headline).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError, DataError
from ..metrics import ols

__all__ = ["ESTIMATORS", "CUTS", "RESPONSE_COLUMNS", "UnitTable", "unit_table", "field_shears",
           "fit_bias", "shear_bias", "selection_curves"]

ESTIMATORS = ("mean", "weighted")
#: name -> (kind, label): "max" keeps values <= threshold, "min" keeps values >= it.
CUTS = {
    "emax": ("max", "maximum intrinsic |g|"),
    "emax_measured": ("max", "maximum measured |ê| (over the unit's images)"),
    "flux_min": ("min", "minimum flux [µJy]"),
    "snr_min": ("min", "minimum visibility SNR (over the unit's images)"),
}
KEEP_FRACTIONS = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3)
_BOOT_FIELDS, _BOOT_UNITS = 1, 2
#: The row columns a :class:`UnitTable` reads.
_ROW_FIELDS = ("field", "unit", "member", "sign", "gamma1", "gamma2", "e1", "e2", "weight",
               "flag", "e_int", "flux_jy", "snr")
#: The optional response columns (row-major ``R``); all four or none.
RESPONSE_COLUMNS = ("r11", "r12", "r21", "r22")


def _estimator_index(estimator: str) -> int:
    if estimator not in ESTIMATORS:
        raise ConfigError("estimator", estimator, f"one of {ESTIMATORS}")
    return ESTIMATORS.index(estimator)


class UnitTable:
    """The rows of a run grouped into units (see module docstring).

    Attributes
    ----------
    n_units, ring, n_signs : int
    field : ndarray, shape (U,), int64
        Field of each unit; units are sorted by field, then unit index.
    gamma : ndarray, shape (U, 2)
        The field's shear.
    e : ndarray, shape (U, K, S, 2)
        Measured ellipticities (member, sign ``+γ`` first, component).
    weight : ndarray, shape (U, K, S)
    ok : ndarray, shape (U,), bool
        Every image of the unit was measured.
    response : ndarray, shape (U, K, S, 2, 2), or None
        Per-image response matrices (rows' ``r11 … r22``), None when the rows have none.
    g_int_mod, flux_ujy : ndarray, shape (U,)
        Intrinsic ``|g|`` (row column ``e_int``) and flux (µJy), shared by the members.
    snr_min, e_meas_max : ndarray, shape (U,)
        Smallest SNR and largest ``|ê|`` over the unit's images (NaN if not ``ok``).
    """

    def __init__(self, rows: dict, *, ring: int, n_signs: int):
        missing = [c for c in _ROW_FIELDS if c not in rows]
        if missing:
            raise DataError(f"shear rows lack the column(s) {missing}")
        order = np.lexsort((-rows["sign"], rows["member"], rows["unit"], rows["field"]))
        self._order = order
        r = {k: np.asarray(v)[order] for k, v in rows.items()}
        per = ring * n_signs
        n = len(r["field"])
        if n == 0 or n % per:
            raise DataError(f"{n} rows do not make whole units of {ring} x {n_signs} images")
        u = n // per
        shape = (u, ring, n_signs)
        key = np.stack([r["field"], r["unit"]], axis=1).reshape(u, per, 2)
        if np.any(key != key[:, :1, :]):
            raise DataError("incomplete units: every unit needs all its ring members and "
                            "shear signs")
        self.n_units, self.ring, self.n_signs = u, ring, n_signs
        self.field = key[:, 0, 0].copy()
        self.unit = key[:, 0, 1].copy()
        self.gamma = np.stack([r["gamma1"], r["gamma2"]], axis=1).reshape(u, per, 2)[:, 0]
        self.e = np.stack([r["e1"], r["e2"]], axis=1).reshape(*shape, 2)
        self.weight = r["weight"].reshape(shape)
        good = (r["flag"] == 0) & np.isfinite(r["e1"]) & np.isfinite(r["e2"])
        self.response = None
        have = [c for c in RESPONSE_COLUMNS if c in rows]
        if have and len(have) != len(RESPONSE_COLUMNS):
            raise DataError(f"shear rows have the response column(s) {have} but not all of "
                            f"{RESPONSE_COLUMNS}")
        if have:
            resp = np.stack([r[c] for c in RESPONSE_COLUMNS], axis=1)
            good &= np.isfinite(resp).all(axis=1)
            self.response = resp.reshape(*shape, 2, 2)
        self.ok = good.reshape(u, per).all(axis=1)
        self.g_int_mod = r["e_int"].reshape(u, per)[:, 0].copy()
        self.flux_ujy = 1e6 * r["flux_jy"].reshape(u, per)[:, 0]
        self.snr_min = r["snr"].reshape(u, per).min(axis=1)
        emod = np.hypot(r["e1"], r["e2"]).reshape(u, per)
        self.e_meas_max = np.where(self.ok, emod.max(axis=1), np.nan)
        self.n_images = n
        self.n_flagged = int((~good).sum())

    def unit_mean(self, values) -> np.ndarray:
        """Mean over each unit's images of a per-row quantity ``values`` (the rows' order),
        shape (U,): a galaxy's SNR or size, to bin units by (:mod:`~radioshear.shear.bins`)."""
        v = np.asarray(values, float)
        if v.shape != self._order.shape:
            raise DataError(f"unit_mean: {v.shape[0] if v.ndim else 0} values for "
                            f"{self._order.size} rows")
        return v[self._order].reshape(self.n_units, -1).mean(axis=1)

    def cut_variable(self, name: str) -> np.ndarray:
        return {"emax": self.g_int_mod, "emax_measured": self.e_meas_max,
                "flux_min": self.flux_ujy, "snr_min": self.snr_min}[name]

    def unit_weights(self, estimator: str) -> np.ndarray:
        """``W_u`` of the estimator, shape (U,)."""
        if estimator == "mean":
            return np.ones(self.n_units)
        if estimator == "weighted":
            return self.weight.reshape(self.n_units, -1).mean(axis=1)
        raise ConfigError("estimator", estimator, f"one of {ESTIMATORS}")


def unit_table(rows: dict, *, ring: int, protocol: str) -> UnitTable:
    from ..simulate.fields import signs_of

    return UnitTable(rows, ring=ring, n_signs=len(signs_of(protocol)))


def _unit_sums(t: UnitTable, estimator: str, mask: np.ndarray):
    """Per-unit numerators ``W_u Σ_j e`` (U', S, 2), denominators, fields, shears.

    The denominators are ``K W_u`` (U',) without responses, ``W_u Σ_j R`` (U', S, 2, 2)
    with them.
    """
    w = t.unit_weights(estimator)[mask]
    num = w[:, None, None] * t.e[mask].sum(axis=1)
    if t.response is None:
        den = t.ring * w
    else:
        den = w[:, None, None, None] * t.response[mask].sum(axis=1)
    return num, den, t.field[mask], t.gamma[mask]


def _positive(den: np.ndarray) -> np.ndarray:
    """Which summed denominators (F, ...) can be divided by: weight > 0, or det R > 0."""
    if den.ndim == 1:
        return den > 0
    return (np.linalg.det(den) > 0).all(axis=-1)


def _divide(tot: np.ndarray, den: np.ndarray) -> np.ndarray:
    """``tot`` (..., S, 2) divided by scalar (...) or solved by matrix (..., S, 2, 2) sums."""
    if den.ndim == tot.ndim - 2:
        return tot / den[..., None, None]
    finite = np.isfinite(den).all(axis=(-2, -1))
    det = np.linalg.det(np.where(finite[..., None, None], den, np.eye(2)))
    bad = ~finite | (det == 0)
    out = np.linalg.solve(np.where(bad[..., None, None], np.eye(2), den), tot[..., None])[..., 0]
    out[bad] = np.nan
    return out


def field_shears(t: UnitTable, estimator: str = "weighted", mask=None):
    """Per-field shear estimates.

    Returns
    -------
    fields : ndarray, shape (F,)
        Fields with at least one used unit (of positive total weight), sorted.
    gamma : ndarray, shape (F, 2)
    ghat : ndarray, shape (F, S, 2)
        Estimated shear per sign (``+γ`` first).
    n_units : ndarray, shape (F,)
    """
    mask = t.ok if mask is None else (t.ok & mask)
    num, den, fld, gam = _unit_sums(t, estimator, mask)
    fields, inv = np.unique(fld, return_inverse=True)
    nf = len(fields)
    s = t.n_signs
    tot = np.zeros((nf, s, 2))
    np.add.at(tot, inv, num)
    if den.ndim == 1:
        wsum = np.bincount(inv, weights=den, minlength=nf)
    else:
        wsum = np.zeros((nf, *den.shape[1:]))
        np.add.at(wsum, inv, den)
    n_units = np.bincount(inv, minlength=nf)
    gamma = np.zeros((nf, 2))
    gamma[inv] = gam
    keep = _positive(wsum)
    ghat = _divide(tot[keep], wsum[keep])
    return fields[keep], gamma[keep], ghat, n_units[keep]


def fit_bias(gamma, ghat, protocol: str):
    """``M, C`` (shape (..., 2)) and their OLS errors from per-field shears.

    Parameters
    ----------
    gamma : ndarray, shape (..., F, 2)
    ghat : ndarray, shape (..., F, S, 2)
    protocol : {"pairs", "paired-noise"}

    Returns
    -------
    M, C, M_err_ols, C_err_ols : ndarray, shape (..., 2)
    """
    x = np.moveaxis(np.asarray(gamma, float), -1, -2)  # (..., 2, F)
    g = np.asarray(ghat, float)
    if protocol == "pairs":
        y = np.moveaxis(g[..., 0, :], -1, -2) - x
        m, c, m_err, c_err = ols(x, y)
    else:
        plus, minus = np.moveaxis(g[..., 0, :], -1, -2), np.moveaxis(g[..., 1, :], -1, -2)
        m, _, m_err, _ = ols(x, 0.5 * (plus - minus) - x)
        _, c, _, c_err = ols(x, 0.5 * (plus + minus))
    return m, c, m_err, c_err


def _boot_rng(seed: int, tag: int, *extra: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), 0x5EA5, tag, *extra])


def _field_bootstrap(gamma, ghat, protocol, n_boot, rng):
    nf = len(gamma)
    if nf < 3 or n_boot < 2:
        return np.full(2, np.nan), np.full(2, np.nan)
    idx = rng.integers(0, nf, size=(n_boot, nf))
    m, c, _, _ = fit_bias(gamma[idx], ghat[idx], protocol)
    return np.nanstd(m, axis=0, ddof=1), np.nanstd(c, axis=0, ddof=1)


def _unit_bootstrap(t: UnitTable, estimator, mask, protocol, n_boot, rng, max_cells=4_000_000):
    if n_boot < 2:
        return np.full(2, np.nan), np.full(2, np.nan)
    mask = t.ok & mask
    num, den, fld, gam = _unit_sums(t, estimator, mask)
    _, start = np.unique(fld, return_index=True)
    stop = np.append(start[1:], len(fld))
    keep = _positive(np.add.reduceat(den, start)) if len(fld) else np.zeros(0, bool)
    start, stop = start[keep], stop[keep]
    if len(start) < 3:
        return np.full(2, np.nan), np.full(2, np.nan)
    s = t.n_signs
    tot = np.zeros((n_boot, len(start), s, 2))
    wsum = np.zeros((n_boot, len(start), *den.shape[1:]))
    flat = num.reshape(len(num), -1)
    dflat = den.reshape(len(den), -1)
    for k, (a, b) in enumerate(zip(start, stop, strict=True)):
        n = b - a
        step = max(1, max_cells // n)
        for b0 in range(0, n_boot, step):
            nb = min(step, n_boot - b0)
            idx = rng.integers(0, n, size=(nb, n))
            counts = np.bincount((idx + n * np.arange(nb)[:, None]).ravel(),
                                 minlength=nb * n).reshape(nb, n).astype(float)
            tot[b0:b0 + nb, k] = (counts @ flat[a:b]).reshape(nb, s, 2)
            wsum[b0:b0 + nb, k] = (counts @ dflat[a:b]).reshape(nb, *den.shape[1:])
    gamma = gam[start]
    with np.errstate(invalid="ignore", divide="ignore"):
        ghat = _divide(tot, wsum)
    m, c, _, _ = fit_bias(np.broadcast_to(gamma, (n_boot, *gamma.shape)), ghat, protocol)
    return np.nanstd(m, axis=0, ddof=1), np.nanstd(c, axis=0, ddof=1)


def _finite_list(a):
    return [float(v) if math.isfinite(v) else None for v in np.asarray(a, float).ravel()]


def shear_bias(t: UnitTable, *, protocol: str, estimator: str = "weighted",
               n_boot: int = 1000, seed: int = 0, mask=None, unit_bootstrap: bool = True
               ) -> dict:
    """``M``, ``C`` and their errors for one estimator (module docstring).

    Returns
    -------
    dict
        ``M, C, M_err, C_err`` (field bootstrap), ``M_err_units, C_err_units`` (unit
        bootstrap; None unless ``unit_bootstrap``), ``M_err_ols, C_err_ols``, each a
        two-element list (None where undefined); ``n_fields``, ``n_units`` (used),
        ``n_galaxies`` (galaxies in used units, ``n_units * ring``).
    """
    mask = np.ones(t.n_units, bool) if mask is None else np.asarray(mask, bool)
    fields, gamma, ghat, n_units = field_shears(t, estimator, mask)
    est = {"n_fields": int(len(fields)), "n_units": int(n_units.sum()),
           "n_galaxies": int(n_units.sum()) * t.ring}
    if len(fields) < 2:
        nan2 = [None, None]
        est.update({k: nan2 for k in ("M", "C", "M_err", "C_err", "M_err_units",
                                      "C_err_units", "M_err_ols", "C_err_ols")})
        return est
    m, c, m_ols, c_ols = fit_bias(gamma, ghat, protocol)
    eidx = _estimator_index(estimator)
    m_err, c_err = _field_bootstrap(gamma, ghat, protocol, n_boot,
                                    _boot_rng(seed, _BOOT_FIELDS, eidx))
    est.update({"M": _finite_list(m), "C": _finite_list(c), "M_err": _finite_list(m_err),
                "C_err": _finite_list(c_err), "M_err_ols": _finite_list(m_ols),
                "C_err_ols": _finite_list(c_ols)})
    if unit_bootstrap:
        mu, cu = _unit_bootstrap(t, estimator, mask, protocol, n_boot,
                                 _boot_rng(seed, _BOOT_UNITS, eidx))
        est["M_err_units"], est["C_err_units"] = _finite_list(mu), _finite_list(cu)
    else:
        est["M_err_units"] = est["C_err_units"] = [None, None]
    return est


def selection_curves(t: UnitTable, *, protocol: str, estimator: str = "weighted",
                     n_boot: int = 1000, seed: int = 0, cuts=tuple(CUTS),
                     keep_fractions=KEEP_FRACTIONS) -> dict:
    """``M`` and ``C`` against each cut (module docstring).

    Returns
    -------
    dict
        ``{cut: {"kind", "label", "thresholds", "kept_fraction", "n_galaxies", "n_fields",
        "M": [[M1...], [M2...]], "M_err": ..., "C": ..., "C_err": ...}}``; lists run over
        the thresholds, errors from the field bootstrap.
    """
    out = {}
    eidx = _estimator_index(estimator)
    unknown = [name for name in cuts if name not in CUTS]
    if unknown:
        raise ConfigError("cuts", unknown, f"names among {tuple(CUTS)}")
    for name in cuts:
        kind, label = CUTS[name]
        var = t.cut_variable(name)
        base = var[t.ok]
        curve = {"kind": kind, "label": label, "thresholds": [], "kept_fraction": [],
                 "n_galaxies": [], "n_fields": [], "M": [[], []], "M_err": [[], []],
                 "C": [[], []], "C_err": [[], []]}
        if base.size == 0:
            out[name] = curve
            continue
        for q in keep_fractions:
            thr = float(np.quantile(base, q if kind == "max" else 1.0 - q))
            with np.errstate(invalid="ignore"):
                mask = var <= thr if kind == "max" else var >= thr
            fields, gamma, ghat, n_units = field_shears(t, estimator, mask)
            curve["thresholds"].append(thr)
            curve["kept_fraction"].append(float(n_units.sum() / t.ok.sum()))
            curve["n_galaxies"].append(int(n_units.sum()) * t.ring)
            curve["n_fields"].append(int(len(fields)))
            if len(fields) >= 2:
                m, c, _, _ = fit_bias(gamma, ghat, protocol)
                # the headline's resample stream: the uncut point repeats its errors
                m_err, c_err = _field_bootstrap(gamma, ghat, protocol, n_boot,
                                                _boot_rng(seed, _BOOT_FIELDS, eidx))
            else:
                m = c = m_err = c_err = np.full(2, np.nan)
            for a in range(2):
                for key, v in (("M", m), ("C", c), ("M_err", m_err), ("C_err", c_err)):
                    curve[key][a].append(_finite_list(v)[a])
        out[name] = curve
    return out
