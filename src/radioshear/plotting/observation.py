"""Figures of observations: Fig. 1 of the reference (uv coverage, PSF) and the per-source
overview.

matplotlib is imported inside the functions (Agg backend), so ``import radioshear`` stays
light and no display is needed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..constants import SPEED_OF_LIGHT
from ..errors import DataError
from ._common import pyplot, save_png

__all__ = ["plot_uv", "plot_psf", "plot_overview"]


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
    plt = pyplot()
    vis = obs.visibilities
    if vis is None:
        raise DataError("plot_uv needs the observation's visibilities")
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 5), layout="constrained")
    _uv_axes(a, vis.uvw_m, vis.freq_hz, obs.dec_rad)
    _image_axes(b, fig, obs.psf_n, obs.pixel_scale_arcsec, "PSF", "normalised", crop=psf_crop,
                cmap="viridis")
    return save_png(fig, out, dpi=130)


def plot_psf(obs, out, *, crop: int | None = None) -> Path:
    """The PSF alone (central N×N), as PNG."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 5), layout="constrained")
    _image_axes(ax, fig, obs.psf_n, obs.pixel_scale_arcsec, "PSF", "normalised", crop=crop,
                cmap="viridis")
    return save_png(fig, out, dpi=130)


def plot_overview(observations, out) -> Path:
    """One row per source: uv coverage, PSF, true image, dirty image; PNG."""
    plt = pyplot()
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
    return save_png(fig, out, dpi=90)
