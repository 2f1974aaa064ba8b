r"""Shape-measurement metrics of Table 1 (reference section 3.2); read result tables only.

Per component α: ``RMSE_α = sqrt(<(ê − g)²>)``, Pearson ρ_α, and the linear fit of the
residual against the truth, ``ê_α − g_α = m_α g_α + c_α`` (ordinary least squares,
:func:`ols`, standard errors from the residual scatter).  Only resolved sources (flag 0,
finite) enter; the resolved fraction is reported beside them.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ols", "linear_bias", "shape_metrics"]


def ols(x, y):
    r"""Ordinary least squares ``y = a + b x`` along the last axis (any leading shape).

    The one straight-line fit of radioshear: Table 1's ``m, c`` (:func:`linear_bias`), the
    shear bias ``M, C`` (:mod:`radioshear.shear.estimators`) and the population calibration
    all use it.

    .. math::
        b = \frac{Σ (x - \bar x)(y - \bar y)}{Σ (x - \bar x)^2}, \quad
        a = \bar y - b \bar x, \quad
        s^2 = \frac{Σ (y - a - b x)^2}{n - 2},

    ``σ_b = sqrt(s² / Σ(x - x̄)²)``, ``σ_a = sqrt(s² (1/n + x̄² / Σ(x - x̄)²))``.

    Parameters
    ----------
    x, y : array_like, shape (..., n), float
        Broadcast together; the fit runs over the last axis.

    Returns
    -------
    slope, intercept, slope_err, intercept_err : ndarray, shape (...), float64
        Standard errors from the residual scatter (NaN with fewer than 3 points; the slope
        is NaN where all ``x`` are equal).
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    n = x.shape[-1]
    xm = x.mean(axis=-1, keepdims=True)
    ym = y.mean(axis=-1, keepdims=True)
    dx = x - xm
    sxx = np.sum(dx * dx, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        b = np.sum(dx * (y - ym), axis=-1) / sxx
        a = ym[..., 0] - b * xm[..., 0]
        if n >= 3:
            res = y - a[..., None] - b[..., None] * x
            s2 = np.sum(res * res, axis=-1) / (n - 2)
            b_err = np.sqrt(s2 / sxx)
            a_err = np.sqrt(s2 * (1.0 / n + xm[..., 0] ** 2 / sxx))
        else:
            b_err = a_err = np.full(np.shape(b), np.nan)
    return b, a, b_err, a_err


def linear_bias(g_true, e_est) -> dict:
    """:func:`ols` fit of ``e_est − g_true = m g_true + c``; m, c and their standard errors.

    Parameters
    ----------
    g_true, e_est : array_like, shape (n,), float
        True and measured ellipticity component (:mod:`radioshear.conventions`, *Names*).

    Returns
    -------
    dict
        ``m, m_err, c, c_err`` (floats; all NaN with fewer than 3 points).
    """
    x = np.asarray(g_true, float)
    y = np.asarray(e_est, float) - x
    if len(x) < 3:
        return {"m": math.nan, "m_err": math.nan, "c": math.nan, "c_err": math.nan}
    m, c, m_err, c_err = ols(x, y)
    return {"m": float(m), "m_err": float(m_err), "c": float(c), "c_err": float(c_err)}


def shape_metrics(g_true, e_est, flags, seconds) -> dict:
    """Table 1 metrics for one method.

    Parameters
    ----------
    g_true, e_est : ndarray, shape (n, 2), float
        True and measured ellipticities (:mod:`radioshear.conventions`, *Names*).
    flags : ndarray, shape (n,), int
    seconds : ndarray, shape (n,), float, s

    Returns
    -------
    dict
        ``rmse, pearson, m, m_err, c, c_err`` (two components each),
        ``resolved_fraction``, ``time_per_source_s`` (median), ``time_mean_s``,
        ``n_resolved``.
    """
    g_true = np.asarray(g_true, float)
    e_est = np.asarray(e_est, float)
    ok = (np.asarray(flags) == 0) & np.all(np.isfinite(e_est), axis=1)
    out = {k: [] for k in ("rmse", "pearson", "m", "m_err", "c", "c_err")}
    for a in range(2):
        t, e = g_true[ok, a], e_est[ok, a]
        if len(t) >= 3:
            out["rmse"].append(float(np.sqrt(np.mean((e - t) ** 2))))
            out["pearson"].append(float(np.corrcoef(e, t)[0, 1]))
        else:
            out["rmse"].append(math.nan)
            out["pearson"].append(math.nan)
        fit = linear_bias(t, e)
        for k in ("m", "m_err", "c", "c_err"):
            out[k].append(fit[k])
    out["resolved_fraction"] = float(ok.mean()) if len(ok) else math.nan
    out["n_resolved"] = int(ok.sum())
    secs = np.asarray(seconds, float)
    out["time_per_source_s"] = float(np.median(secs)) if len(secs) else math.nan
    out["time_mean_s"] = float(np.mean(secs)) if len(secs) else math.nan
    return out
