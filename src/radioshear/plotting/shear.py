"""Figures of a shear run: selection curves (Figs. 2-3 of the reference) and the field fit.

matplotlib is imported inside the functions with the Agg backend, so no display is needed.
The SKA-Mid requirement (:data:`radioshear.constants.REQUIREMENT_M`, ``REQUIREMENT_C``) is
drawn as a grey band.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..constants import REQUIREMENT_C, REQUIREMENT_M
from ._common import as_float_array as _arr
from ._common import pyplot, save_png

__all__ = ["plot_selection", "plot_selection_curves", "plot_field_fit"]


def _ylim(ax, curve, key, scale, req):
    """Limits that show the requirement and every point whose error bar is not wild."""
    y = np.concatenate([_arr(curve[key][a]) for a in range(2)]) * scale
    e = np.concatenate([_arr(curve[f"{key}_err"][a]) for a in range(2)]) * scale
    e = np.where(np.isfinite(e), e, 0.0)
    ok = np.isfinite(y)
    if not ok.any():
        return
    med = np.median(e[ok]) if np.any(e[ok] > 0) else 0.0
    tame = ok & (e <= 5 * med) if med > 0 else ok
    lo = min(np.min(y[tame] - e[tame]), -req * scale)
    hi = max(np.max(y[tame] + e[tame]), req * scale)
    pad = 0.08 * (hi - lo)
    ax.set_ylim(lo - pad, hi + pad)


def plot_selection(curve: dict, path, *, title: str = "") -> Path:
    """One cut: M (left) and C (right) against the threshold, both components, PNG.

    Parameters
    ----------
    curve : dict
        One entry of :func:`radioshear.shear.estimators.selection_curves`.
    path : path-like
        Output PNG.
    """
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    x = _arr(curve["thresholds"])
    scale = {"M": 1e3, "C": 1e4}
    req = {"M": REQUIREMENT_M, "C": REQUIREMENT_C}
    for ax, key in zip(axes, ("M", "C"), strict=True):
        ax.axhspan(-req[key] * scale[key], req[key] * scale[key], color="0.85", zorder=0,
                   label="SKA-Mid requirement")
        for lim in (-1, 1):
            ax.axhline(lim * req[key] * scale[key], color="k", ls=":", lw=1)
        ax.axhline(0.0, color="0.5", lw=0.5)
        dx = 0.004 * (np.nanmax(x) - np.nanmin(x)) if len(x) and np.isfinite(x).any() else 0
        for a, marker in ((0, "o"), (1, "s")):
            y = _arr(curve[key][a]) * scale[key]
            e = _arr(curve[f"{key}_err"][a]) * scale[key]
            ax.errorbar(x + (2 * a - 1) * dx, y, yerr=e, marker=marker, ms=4, capsize=2,
                        lw=1, label=f"{key}{a + 1}")
        _ylim(ax, curve, key, scale[key], req[key])
        ax.set_xlabel(curve["label"])
        ax.set_ylabel(f"{key} [{'10⁻³' if key == 'M' else '10⁻⁴'}]")
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_png(fig, path, dpi=120)


def plot_selection_curves(curves: dict, out_dir, *, title: str = "") -> list[Path]:
    """Write ``OUT_DIR/selection_<cut>.png`` for every curve; returns the paths."""
    out_dir = Path(out_dir)
    return [plot_selection(c, out_dir / f"selection_{name}.png",
                           title=f"{title} — {c['label']}" if title else c["label"])
            for name, c in curves.items() if c["thresholds"]]


def plot_field_fit(fields: dict, path, *, title: str = "") -> Path:
    """Per-field shear residual against the true shear, both components, with the fit.

    ``fields`` holds ``gamma`` (two lists, one per component) and ``residual`` (the fitted
    residual per field: ``ĝ − γ`` for pairs, ``(ĝ₊ − ĝ₋)/2 − γ`` for paired noise) and ``M``,
    ``C_fit`` (slope and intercept of that fit).
    """
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True, sharey=True)
    for a, ax in enumerate(axes):
        x = _arr(fields["gamma"][a])
        y = _arr(fields["residual"][a])
        ax.plot(x, 1e3 * y, "o", ms=3)
        m, c = fields["M"][a], fields["C_fit"][a]
        if m is not None and c is not None and len(x):
            xx = np.array([np.nanmin(x), np.nanmax(x)])
            ax.plot(xx, 1e3 * (c + m * xx), "-", label=f"M{a + 1} = {1e3 * m:.2f}e-3")
            ax.legend(fontsize=8)
        ax.axhline(0.0, color="0.5", lw=0.5)
        ax.set_xlabel(f"γ{a + 1} true")
        ax.set_ylabel("shear residual [10⁻³]")
    if title:
        fig.suptitle(title, fontsize=10)
    return save_png(fig, path, dpi=120)
