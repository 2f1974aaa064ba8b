"""Shear in fields against the distance to the nearest neighbour (issue 16 item 4)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._common import as_float_array, pyplot, save_png

__all__ = ["plot_m_against_distance"]

_MARKERS = {"none": "s", "subtract": "o"}


def _centres(bins) -> np.ndarray:
    """Plotting abscissa of each distance bin, arcsec: its geometric middle (the last,
    open bin at 1.5× its lower edge)."""
    out = []
    for b in bins:
        lo, hi = max(float(b["lo"]), 1.0), b["hi"]
        out.append(1.5 * lo if hi is None else float(np.sqrt(lo * float(hi))))
    return np.array(out)


def plot_m_against_distance(summary: dict, path, *, title: str = "") -> Path:
    """ΔM = M_field − M_isolated (top) and the shape RMSE over the isolated one (bottom)
    of each separation, per bin of distance to the nearest neighbour.

    Parameters
    ----------
    summary : dict
        :func:`radioshear.pipeline.field_shear_stats.field_shear_summary`'s output.
    path : path
        The PNG (written atomically).
    title : str
    """
    plt = pyplot()
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(6.4, 6.4), sharex=True)
    for k, (name, block) in enumerate(summary["variants"].items()):
        x = _centres(block["bins"]) * (1.0 + 0.04 * k)
        for a, colour in ((0, "C0"), (1, "C3")):
            m = as_float_array([b["delta"]["M"][a] for b in block["bins"]])
            e = as_float_array([b["delta"]["M_err"][a] for b in block["bins"]])
            r = as_float_array([b["shape"]["ratio"][a] for b in block["bins"]])
            re = as_float_array([b["shape"]["ratio_err"][a] for b in block["bins"]])
            label = f"{name}, component {a + 1}"
            mk = _MARKERS.get(name, "^")
            ax.errorbar(x * (1 + 0.02 * a), m, yerr=e, fmt=mk, color=colour, label=label,
                        mfc="none" if name == "none" else colour, capsize=2)
            bx.errorbar(x * (1 + 0.02 * a), r, yerr=re, fmt=mk, color=colour,
                        mfc="none" if name == "none" else colour, capsize=2)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.axhspan(-1e-3, 1e-3, color="0.85", label="±1e-3 (target)")
    ax.set_ylabel(r"$M_\mathrm{field} - M_\mathrm{isolated}$")
    ax.set_xscale("log")
    ax.legend(fontsize=7)
    bx.axhline(1.0, color="k", lw=0.8)
    bx.axhspan(0.0, 1.1, color="0.9")
    bx.set_ylabel("RMSE field / isolated")
    bx.set_xlabel("distance to the nearest neighbour [arcsec] (bin centre; errors: field "
                  "bootstrap)")
    ticks = [1, 3, 10, 30, 100]
    bx.set_xticks(ticks, [str(t) for t in ticks])
    bx.minorticks_off()
    ax.set_title(title or f"{summary['n_fields']} fields, {summary['n_galaxies']} "
                 "weak-lensing galaxies (x2 twin x2 shear signs)", fontsize=9)
    fig.tight_layout()
    return save_png(fig, path, dpi=110)
