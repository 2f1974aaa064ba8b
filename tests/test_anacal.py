"""AnaCal / FPFS on the product: how FPFS uses its noise image, and the law it must have."""

from __future__ import annotations

import numpy as np
import pytest

from radioshear.errors import ConfigError
from radioshear.imaging.metacal import MetacalParams, UniformCells, cell_frequencies

N, SCALE = 128, 0.143

pytest.importorskip("anacal")


def _anisotropic_product(amplitude=0.9):
    """A filled disk of 32 cells whose weights follow ``1 + a cos 2φ``: a strongly
    spin-2 noise law, as elliptical uv tracks give."""
    kx, ky = cell_frequencies(N)
    w = 1e12 * (1.0 + amplitude * np.cos(2.0 * np.arctan2(ky, kx)))
    return UniformCells(np.where(np.hypot(kx, ky) <= 32.0, w, 0.0), params=MetacalParams())


def _galaxy_cells(flux):
    import galsim

    from radioshear.calibration.metacal import profile_cells

    return profile_cells(galsim.Exponential(half_light_radius=0.5, flux=flux), n=N,
                         pixel_scale_arcsec=SCALE)


def test_fpfs_adds_its_noise_image_unrotated():
    """anacal 0.8.3 adds the noise image's shapelet modes as given (only the response
    terms see it rotated): e with a noise image equals e of the image plus that noise.
    This is why FPFS's noise image must come from the 90°-rotated law."""
    from radioshear.calibration.anacal import fpfs_shape

    p = _anisotropic_product()
    psf, var = p.psf(stamp=True), p.noise_variance()
    rng = np.random.default_rng(15)
    img = p.image(_galaxy_cells(2e-5) + p.draw_noise(rng), stamp=True)
    nim = p.image(p.draw_noise(rng), stamp=True)
    e_with, r_with, _ = fpfs_shape(img, psf, noise_image=nim, noise_variance=var,
                                   pixel_scale_arcsec=SCALE)
    e_sum, r_sum, _ = fpfs_shape(img + nim, psf, noise_image=np.zeros_like(nim),
                                 noise_variance=var, pixel_scale_arcsec=SCALE)
    np.testing.assert_allclose(e_with, e_sum, rtol=1e-5, atol=1e-8)  # FPFS's float32
    assert np.abs(r_with - r_sum).max() > 1e-3  # the responses do differ
    # the noise rotated by 90° about the centre pixel is not what e sees
    rot = np.roll(np.rot90(nim), 1, axis=0)
    e_rot, _, _ = fpfs_shape(img + rot, psf, noise_image=np.zeros_like(nim),
                             noise_variance=var, pixel_scale_arcsec=SCALE)
    assert np.abs(e_rot - e_with).max() > 1e-4


def test_rotated_noise_image_removes_the_additive_noise_bias():
    """A round galaxy at S/N ≈ 20 under spin-2 noise: with a noise image of the data's law
    ⟨e1⟩ is biased (≈ −4e-3, > 4σ here); with the rotated law it is consistent with 0 and
    at most a fifth of it.  80 draws, antithetic, the same normals for both laws."""
    from radioshear.calibration.anacal import fpfs_shape

    p = _anisotropic_product()
    psf, var = p.psf(stamp=True), p.noise_variance()
    cells = _galaxy_cells(5e-6)
    out = {"same": [], "rotated": []}
    for i in range(80):
        rng = np.random.default_rng([15, i])
        noise = p.draw_noise(rng)
        state = rng.bit_generator.state
        for law, vals in out.items():
            rng.bit_generator.state = state
            extra = p.draw_noise(rng, rotated=law == "rotated")
            e = [fpfs_shape(p.image(cells + s * noise, stamp=True), psf,
                            noise_image=p.image(s * extra, stamp=True), noise_variance=var,
                            pixel_scale_arcsec=SCALE)[0][0] for s in (1.0, -1.0)]
            vals.append(np.mean(e))
    same, rot = np.array(out["same"]), np.array(out["rotated"])
    diff = same - rot
    assert diff.mean() < -4.0 * diff.std(ddof=1) / np.sqrt(len(diff))
    assert abs(rot.mean()) < 3.0 * rot.std(ddof=1) / np.sqrt(len(rot))
    assert abs(rot.mean()) < 0.2 * abs(same.mean())


def test_noise_law_is_checked():
    from radioshear.calibration.anacal import measure_field_anacal
    from radioshear.config import SimulationConfig

    with pytest.raises(ConfigError):
        measure_field_anacal(0, seed=1, cfg=SimulationConfig(), per_field=2,
                             noise_law="white")
    with pytest.raises(ConfigError):
        measure_field_anacal(0, seed=1, cfg=SimulationConfig(), per_field=2, stamp=63)
