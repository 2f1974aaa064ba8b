"""Figures: Fig. 1 of the reference (uv coverage, PSF) and the per-source overview.

matplotlib is imported inside the functions (Agg backend), so ``import radioshear`` stays
light and no display is needed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .constants import SPEED_OF_LIGHT

__all__ = ["plot_uv", "plot_psf", "plot_overview"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _uv_axes(ax, uvw_m, freq_hz, dec_rad, max_points=200_000):
    kl = uvw_m[:, :2] * (freq_hz[0] / SPEED_OF_LIGHT) / 1e3
    step = max(1, len(kl) // max_points)
    sub = kl[::step]
    ax.scatter(sub[:, 0], sub[:, 1], s=0.05, c="C0", lw=0, rasterized=True)
    ax.scatter(-sub[:, 0], -sub[:, 1], s=0.05, c="C0", lw=0, rasterized=True)
    ax.set_xlabel("u [kλ]")
    ax.set_ylabel("v [kλ]")
    ax.set_aspect("equal")
    ax.set_title(f"uv coverage, δ = {np.degrees(dec_rad):.1f}°")


def _image_axes(ax, fig, image, pixel_arcsec, title, unit, crop=None, cmap="inferno"):
    n = image.shape[0]
    if crop is not None and crop < n:
        c = n // 2
        image = image[c - crop // 2:c + crop // 2, c - crop // 2:c + crop // 2]
        n = crop
    half = n / 2 * pixel_arcsec
    # +x is West: show East to the left as on the sky -> x axis = -ΔRA offset increasing right
    extent = (-half, half, -half, half)
    im = ax.imshow(image, origin="lower", extent=extent, cmap=cmap)
    ax.set_xlabel("West offset [arcsec]")
    ax.set_ylabel("North offset [arcsec]")
    ax.set_title(title)
    fig.colorbar(im, ax=ax, label=unit, shrink=0.8)


def plot_uv(obs, out, *, psf_crop: int | None = 64) -> Path:
    """Fig. 1 of the reference: uv coverage in kλ (left) and the PSF (right), as PNG."""
    plt = _plt()
    vis = obs.visibilities
    if vis is None:
        raise ValueError("plot_uv needs the observation's visibilities")
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 5), layout="constrained")
    _uv_axes(a, vis.uvw_m, vis.freq_hz, obs.dec_rad)
    _image_axes(b, fig, obs.psf_n, obs.pixel_scale_arcsec, "PSF", "normalised", crop=psf_crop,
                cmap="viridis")
    out = Path(out)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


def plot_psf(obs, out, *, crop: int | None = None) -> Path:
    """The PSF alone (central N×N), as PNG."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 5), layout="constrained")
    _image_axes(ax, fig, obs.psf_n, obs.pixel_scale_arcsec, "PSF", "normalised", crop=crop,
                cmap="viridis")
    out = Path(out)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


def plot_overview(observations, out) -> Path:
    """One row per source: uv coverage, PSF, true image, dirty image; PNG."""
    plt = _plt()
    observations = list(observations)
    fig, axes = plt.subplots(len(observations), 4, figsize=(18, 4.2 * len(observations)),
                             layout="constrained", squeeze=False)
    for row, obs in zip(axes, observations, strict=True):
        cat = obs.catalogue or {}
        if obs.visibilities is not None:
            _uv_axes(row[0], obs.visibilities.uvw_m, obs.visibilities.freq_hz, obs.dec_rad)
        else:
            row[0].set_axis_off()
        _image_axes(row[1], fig, obs.psf_n, obs.pixel_scale_arcsec, "PSF (R = -0.5)",
                    "normalised", crop=64, cmap="viridis")
        label = (f"source {obs.source_id}: I0 = {cat.get('flux_jy', np.nan) * 1e6:.0f} µJy, "
                 f"hlr = {cat.get('hlr_arcsec', np.nan):.2f}″")
        if obs.true_image is not None:
            _image_axes(row[2], fig, obs.true_image * 1e6, obs.pixel_scale_arcsec,
                        label, "µJy / pixel", crop=64)
        else:
            row[2].set_axis_off()
        _image_axes(row[3], fig, obs.dirty * 1e6, obs.pixel_scale_arcsec,
                    f"dirty, σ = {obs.noise_rms * 1e6:.2f} µJy/beam, "
                    f"SNR = {cat.get('snr', np.nan):.0f}", "µJy / beam", crop=64)
    out = Path(out)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def plot_residuals(tables: dict, out, *, component: int = 1) -> Path:
    """Fig. 4 of the reference: residual ε̂ − ε against ε per method as KDE contours with
    the best-fit line, and the marginal residual distributions; PNG.

    ``tables`` maps method name to a per-source table with ``e{c}_true``, ``e{c}``, ``flag``.
    """
    from scipy.stats import gaussian_kde

    plt = _plt()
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
        m, c = np.polyfit(x, r, 1)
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
    out = Path(out)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
