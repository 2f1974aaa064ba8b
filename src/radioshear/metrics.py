r"""Shape-measurement metrics of Table 1 (reference section 3.2); read result tables only.

Per component α: ``RMSE_α = sqrt(<(ê − e)²>)``, Pearson ρ_α, and the linear fit of the
residual against the truth, ``ê_α − e_α = m_α e_α + c_α`` (ordinary least squares, standard
errors from the residual scatter).  Only resolved sources (flag 0, finite) enter; the
resolved fraction is reported beside them.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["linear_bias", "shape_metrics"]


def linear_bias(e_true, e_est) -> dict:
    """OLS fit of ``e_est − e_true = m e_true + c``; returns m, c and their standard errors."""
    x = np.asarray(e_true, float)
    y = np.asarray(e_est, float) - x
    n = len(x)
    if n < 3:
        return {"m": math.nan, "m_err": math.nan, "c": math.nan, "c_err": math.nan}
    xm = x.mean()
    sxx = np.sum((x - xm) ** 2)
    m = np.sum((x - xm) * (y - y.mean())) / sxx
    c = y.mean() - m * xm
    s2 = np.sum((y - c - m * x) ** 2) / (n - 2)
    return {"m": float(m), "m_err": float(math.sqrt(s2 / sxx)), "c": float(c),
            "c_err": float(math.sqrt(s2 * (1.0 / n + xm * xm / sxx)))}


def shape_metrics(e_true, e_est, flags, seconds) -> dict:
    """Table 1 metrics for one method.

    Parameters
    ----------
    e_true, e_est : ndarray, shape (n, 2)
    flags : ndarray, shape (n,), int
    seconds : ndarray, shape (n,)

    Returns
    -------
    dict
        ``rmse, pearson, m, m_err, c, c_err`` (two components each),
        ``resolved_fraction``, ``time_per_source_s`` (median), ``time_mean_s``,
        ``n_resolved``.
    """
    e_true = np.asarray(e_true, float)
    e_est = np.asarray(e_est, float)
    ok = (np.asarray(flags) == 0) & np.all(np.isfinite(e_est), axis=1)
    out = {k: [] for k in ("rmse", "pearson", "m", "m_err", "c", "c_err")}
    for a in range(2):
        t, e = e_true[ok, a], e_est[ok, a]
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
