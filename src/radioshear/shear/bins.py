"""M and C in bins of a galaxy property (SNR, size, flux): the issue-15 table of M against
SNR and size.

Units (a ring of rotated copies under each shear sign) are binned by the mean of a row
column over their images (:meth:`~radioshear.shear.estimators.UnitTable.unit_mean`), so a
ring is never split; each bin's M and C come from
:func:`~radioshear.shear.estimators.shear_bias` on its units alone (``mask``), calibrated
by that bin's own mean response where the rows have ``r11 … r22`` (a metacalibration
estimator's response, as the calibration literature bins it) and uncalibrated without.
Bins of a truth column (``flux_jy``, ``hlr_arcsec``) select nothing on the measurement;
bins of the measured ``snr`` do, and need a selection response to be calibrated
(not applied here: the table shows the trend, the full sample is what is calibrated).
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError

__all__ = ["quantile_edges", "bias_in_bins"]


def quantile_edges(values, n_bins: int) -> np.ndarray:
    """Edges (n_bins + 1,) of equal-count bins of ``values`` (its quantiles; the outer
    edges are the extremes, so every value falls in a bin)."""
    if isinstance(n_bins, bool) or not isinstance(n_bins, (int, np.integer)) or n_bins < 1:
        raise ConfigError("n_bins", n_bins, "a positive integer")
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        raise ConfigError("values", "no finite value", "finite values to bin")
    return np.quantile(v, np.linspace(0.0, 1.0, n_bins + 1))


def bias_in_bins(rows: dict, column: str, edges, *, ring: int = 2,
                 protocol: str = "paired-noise", estimator: str = "mean",
                 n_boot: int = 1000, seed: int = 0) -> list[dict]:
    """M and C of the units whose mean ``column`` lies in each bin ``[edges[i],
    edges[i+1])`` (the last bin closed).

    Parameters
    ----------
    rows : dict of ndarray
        Shear rows (:func:`~radioshear.shear.estimators.unit_table`), ``column`` among them.
    column : str
        The row column to bin by, e.g. ``"snr"`` or ``"hlr_arcsec"``.
    edges : array_like, shape (nbin + 1,)
        Increasing bin edges, in the column's unit.
    ring, protocol, estimator, n_boot, seed
        As :func:`~radioshear.shear.estimators.shear_bias` (field bootstrap).

    Returns
    -------
    list of dict
        Per bin: ``lo``, ``hi``, ``median`` (of the units' values), and the
        :func:`shear_bias` dict's ``M, M_err, C, C_err, n_units, n_galaxies, n_fields``.

    Raises
    ------
    ConfigError
        ``column`` is not a row column, or ``edges`` are not increasing finite numbers.
    """
    from .estimators import shear_bias, unit_table

    if column not in rows:
        raise ConfigError("column", column, f"one of the rows' columns {sorted(rows)}")
    e = np.asarray(edges, float)
    if e.ndim != 1 or e.size < 2 or not np.all(np.isfinite(e)) or np.any(np.diff(e) <= 0):
        raise ConfigError("edges", edges, "at least two increasing finite bin edges")
    tab = unit_table(rows, ring=ring, protocol=protocol)
    val = tab.unit_mean(rows[column])
    out = []
    for i, (lo, hi) in enumerate(zip(e[:-1], e[1:], strict=True)):
        sel = (val >= lo) & ((val < hi) if i < e.size - 2 else (val <= hi))
        b = shear_bias(tab, protocol=protocol, estimator=estimator, n_boot=n_boot, seed=seed,
                       mask=sel, unit_bootstrap=False)
        keep = ("M", "M_err", "C", "C_err", "n_units", "n_galaxies", "n_fields")
        out.append({"lo": float(lo), "hi": float(hi),
                    "median": float(np.median(val[sel])) if sel.any() else float("nan"),
                    **{k: b[k] for k in keep}})
    return out
