"""Figures of shape measurement: Fig. 4 of the reference (residuals per method).

matplotlib and scipy are imported inside the function.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..metrics import ols
from ._common import pyplot, save_png

__all__ = ["plot_residuals"]


def plot_residuals(tables: dict, out, *, component: int = 1) -> Path:
    """Fig. 4 of the reference: residual ε̂ − ε against ε per method as KDE contours with
    the best-fit line, and the marginal residual distributions; PNG.

    ``tables`` maps method name to a per-source table with ``e{c}_true``, ``e{c}``, ``flag``
    (the bench table's columns); the line is the :func:`radioshear.metrics.ols` fit.
    """
    from scipy.stats import gaussian_kde

    plt = pyplot()
    fig, (ax, axm) = plt.subplots(1, 2, figsize=(11, 5.5), width_ratios=[3, 1], sharey=True,
                                  layout="constrained")
    a = component
    lim = 0.0
    drawn = 0
    for k, (name, t) in enumerate(tables.items()):
        ok = (np.asarray(t["flag"]) == 0) & np.isfinite(np.asarray(t[f"e{a}"], float))
        x = np.asarray(t[f"e{a}_true"], float)[ok]
        r = np.asarray(t[f"e{a}"], float)[ok] - x
        if len(x) < 5:
            continue
        colour = f"C{k}"
        lim = max(lim, np.percentile(np.abs(r), 99))
        xs = np.linspace(x.min(), x.max(), 80)
        rs = np.linspace(-3 * r.std(), 3 * r.std(), 80)
        xx, yy = np.meshgrid(xs, rs)
        kde = gaussian_kde(np.vstack([x, r]))
        zz = kde(np.vstack([xx.ravel(), yy.ravel()])).reshape(xx.shape)
        levels = np.quantile(zz[zz > 0], [0.6, 0.85, 0.97])
        ax.contour(xx, yy, zz, levels=np.unique(levels), colors=colour, linewidths=1)
        m, c, _, _ = ols(x, r)
        ax.plot(xs, m * xs + c, "--", color=colour,
                label=f"{name}: m = {m * 1e3:.1f}e-3, c = {c * 1e4:.1f}e-4")
        ky = gaussian_kde(r)
        axm.plot(ky(rs), rs, color=colour)
        drawn += 1
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel(f"ε{a} (true)")
    ax.set_ylabel(f"ε̂{a} − ε{a}")
    ax.set_ylim(-1.2 * lim if lim else -0.3, 1.2 * lim if lim else 0.3)
    if drawn:
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "fewer than 5 resolved sources per method", ha="center",
                transform=ax.transAxes)
    axm.set_xlabel("density")
    axm.set_title("residuals")
    return save_png(fig, out, dpi=120)
