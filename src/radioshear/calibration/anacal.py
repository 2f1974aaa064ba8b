r"""AnaCal / FPFS (Li & Mandelbaum 2023; ``anacal`` on PyPI) on the uniform-cell product.

FPFS measures shapelet modes of the PSF-deconvolved image and gives each ellipticity its
**analytic** shear response ``∂e/∂g`` -- no sheared images.  It is given the product image
``FT⁻¹[T F S]`` (a :data:`FPFS_STAMP`² stamp, in nJy so that its flux weight ``c0`` is on
its own scale, mag zero 31.4) and the product's round PSF ``FT⁻¹[T S]``, the source at the
phase centre (forced detection), the product's pixel noise variance (it does not enter
e), and a pure noise image for its noise-bias correction.

The noise image's law
    anacal 0.8.3 adds the noise image's shapelet modes to the galaxy's **unrotated**: e with
    a noise image equals e of the image plus that noise (only the response terms are
    treated otherwise, its 90° rotation; ``tests/test_anacal.py`` checks the first).  The
    cell noise here is not white: ``1/W`` follows the uv tracks, a spin-2 anisotropy of
    12–13 % of the variance (δ = −30°, 0°).  A noise image of the data's law doubles it in
    e, an additive bias ∝ noise² along e₁ at δ = −30° and e₂ at δ = 0° (C₁ = +1.3e-4,
    C₂ = +1.9e-4 on the validation seed).  It is therefore drawn from the **90°-rotated**
    law ``1/W(R⁻¹k)``: the noise in e has power ``P(k) + P(Rk)``, free of spin 2, and the
    rotated copy has the data's law.  FPFS is run on a :data:`FPFS_STAMP`-pixel stamp,
    larger than the product's (the 64-pixel one truncates the wings).

The rows are those of :func:`radioshear.calibration.fields.measure_field_metacal`
(``e`` = FPFS ``e1, e2``, ``R`` = its ``de_i/dg_j``), so
:func:`~radioshear.calibration.fields.metacal_bias` gives M and C with
``⟨∂e/∂g⟩⁻¹⟨e⟩`` per field and sign.  ``anacal`` is an optional dependency (imported
here only).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..config import SimulationConfig
from ..constants import DEG_TO_RAD
from ..errors import ConfigError, Flag
from ..imaging.metacal import DEFAULT_PARAMS, MetacalParams
from .fields import METACAL_ROW_COLUMNS, field_product
from .metacal import cells_snr, profile_cells

__all__ = ["FPFS_SIGMA_ARCSEC", "FPFS_STAMP", "NJY_PER_JY", "NOISE_LAWS", "centre_stamp",
           "fpfs_shape", "measure_field_anacal"]

#: FPFS shapelet kernel σ, arcsec: chosen on the validation seed over 0.9″ (HSC's 0.52″
#: amplifies the outer cells' noise; the product PSF's σ is 0.68″), docs/calibration.md.
FPFS_SIGMA_ARCSEC = 1.3
#: Jy → nJy: FPFS's flux weight ``c0`` is defined on the AB nJy scale (mag zero 31.4).
NJY_PER_JY = 1e9
#: FPFS stamp side, pixels (13.7″): chosen on the validation seed over the product's 64
#: (9.2″), whose truncation of the PSF-convolved wings biases FPFS's analytic response
#: noise-free by M₁ ≈ +0.25e-3 (δ = −30°), −0.45e-3 (δ = 0°), +0.4e-3 more for Sérsic
#: n ≤ 4 (spin 4: the square stamp); 96 equals the full 128² image there
#: (docs/calibration.md).  Costs 3.9 ms per FPFS call against 2.1 ms.
FPFS_STAMP = 96
#: Laws of FPFS's noise image (:func:`measure_field_anacal`).
NOISE_LAWS = ("rotated", "same")


def fpfs_shape(image, psf, *, noise_image, noise_variance, pixel_scale_arcsec,
               sigma_arcsec=FPFS_SIGMA_ARCSEC):
    """FPFS ``(e (2,), de/dg (2, 2), flag)`` of a source at the stamp's centre.

    Parameters
    ----------
    image, psf, noise_image : ndarray, shape (s, s), float64, Jy/pixel
        Product image, its PSF (sum 1) and a pure noise image of the same law, centred on
        pixel ``[s//2, s//2]``.
    noise_variance : float
        Pixel noise variance of ``image``, (Jy/pixel)².
    pixel_scale_arcsec, sigma_arcsec : float
    """
    from anacal.fpfs import THRESHOLD_REF_MAG_ZERO, FpfsConfig, process_image

    s = image.shape[0]
    conf = FpfsConfig(npix=s, sigma_shapelets1=float(sigma_arcsec))
    det = np.array([(s // 2, s // 2)], dtype=[("y", "f8"), ("x", "f8")])
    out = process_image(fpfs_config=conf, pixel_scale=pixel_scale_arcsec,
                        noise_variance=float(noise_variance) * NJY_PER_JY**2,
                        mag_zero=THRESHOLD_REF_MAG_ZERO,
                        gal_array=np.ascontiguousarray(image * NJY_PER_JY),
                        psf_array=np.ascontiguousarray(psf),
                        noise_array=np.ascontiguousarray(noise_image * NJY_PER_JY),
                        detection=det)
    e = np.array([out["fpfs1_e1"][0], out["fpfs1_e2"][0]])
    r = np.array([[out["fpfs1_de1_dg1"][0], out["fpfs1_de1_dg2"][0]],
                  [out["fpfs1_de2_dg1"][0], out["fpfs1_de2_dg2"][0]]])
    ok = np.isfinite(e).all() and np.isfinite(r).all()
    return e, r, int(Flag.OK if ok else Flag.MEASUREMENT_FAILED)


def centre_stamp(img: np.ndarray, stamp: int) -> np.ndarray:
    """The central ``stamp``² pixels of a centred (n, n) image (centre stays at s//2)."""
    c, h = img.shape[0] // 2, stamp // 2
    return np.ascontiguousarray(img[c - h:c + h, c - h:c + h])


def measure_field_anacal(field: int, *, seed: int, cfg: SimulationConfig, per_field: int,
                         ring: int = 2, protocol: str = "paired-noise",
                         shear_max: float = 0.1, dec_deg: float | None = None,
                         params: MetacalParams = DEFAULT_PARAMS, antithetic: bool = True,
                         sigma_arcsec: float = FPFS_SIGMA_ARCSEC,
                         noise_law: str = "rotated", stamp: int = FPFS_STAMP
                         ) -> dict[str, np.ndarray]:
    """:func:`~radioshear.calibration.fields.measure_field_metacal` with FPFS on the
    product image instead of metacal moments (same draws, same noise streams: the second
    noise realisation is FPFS's noise image; ``antithetic`` negates both).

    ``noise_law``: the law of FPFS's noise image, ``"rotated"`` (default, the 90°-rotated
    cell law ``1/W(R⁻¹k)``: FPFS adds the image's modes unrotated, so the noise in e has
    the spin-2-free power ``P(k) + P(Rk)``; module docstring) or ``"same"`` (the data's law,
    as for white noise: it doubles the data noise's spin-2 anisotropy).  ``stamp``: FPFS's
    stamp side, pixels (even, at most the image; :data:`FPFS_STAMP`), not the product's.
    """
    if noise_law not in NOISE_LAWS:
        raise ConfigError("noise_law", noise_law, f"one of {NOISE_LAWS}")
    if not isinstance(stamp, int) or stamp % 2 or not 16 <= stamp <= cfg.imaging.image_size:
        raise ConfigError("stamp", stamp, "an even integer in [16, image_size]")
    from ..population import galsim_profile
    from ..simulate import draw_field, field_members, row_values, signs_of

    draw = draw_field(field, seed=seed, cfg=cfg, shear_max=shear_max)
    if dec_deg is not None:
        draw = dataclasses.replace(draw, dec_rad=float(dec_deg) * DEG_TO_RAD)
    product = field_product(cfg, draw.dec_rad, params)
    n, scale = cfg.imaging.image_size, cfg.imaging.pixel_scale_arcsec
    psf, var = centre_stamp(product.psf(), stamp), product.noise_variance()
    rows = {k: [] for k in METACAL_ROW_COLUMNS}
    for unit, member, g in field_members(draw, cfg, per_field=per_field, ring=ring):
        noise = product.draw_noise(draw.streams["noise"])
        extra = centre_stamp(product.image(product.draw_noise(draw.streams["noise"],
                                                       rotated=noise_law == "rotated")), stamp)
        for s in signs_of(protocol):
            t0 = time.perf_counter()
            cells = profile_cells(galsim_profile(g, shear=(s * draw.gamma[0],
                                                           s * draw.gamma[1])),
                                  n=n, pixel_scale_arcsec=scale)
            got = [fpfs_shape(centre_stamp(product.image(cells + sg * noise), stamp), psf,
                              noise_image=sg * extra, noise_variance=var,
                              pixel_scale_arcsec=scale, sigma_arcsec=sigma_arcsec)
                   for sg in ((1.0, -1.0) if antithetic else (1.0,))]
            flag = 0
            for _, _, f in got:
                flag |= f
            e = np.mean([x[0] for x in got], axis=0)
            r = np.mean([x[1] for x in got], axis=0)
            vals = row_values(draw, g, unit=unit, member=member, sign=s,
                              snr=cells_snr(cells, product.weights))
            vals.update(e1=e[0], e2=e[1], weight=0.0 if flag else 1.0, flag=flag,
                        seconds=time.perf_counter() - t0, sigma_arcsec=np.nan,
                        R11=r[0, 0], R12=r[0, 1], R21=r[1, 0], R22=r[1, 1])
            for key in METACAL_ROW_COLUMNS:
                rows[key].append(vals[key])
    return {k: np.asarray(v) for k, v in rows.items()}
