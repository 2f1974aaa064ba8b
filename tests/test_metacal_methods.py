"""lensfit, SuperCALS' HSM and DeepShape on the metacal product: noise-free recovery, the
response, determinism, the calibrated fit."""

from __future__ import annotations

import numpy as np
import pytest

from radioshear.calibration.metacal import profile_cells
from radioshear.calibration.metacal_methods import (
    DeepShapeOnProduct,
    LensfitOnProduct,
    SuperCALSOnProduct,
    make_estimator,
)
from radioshear.calibration.metacal_methods_fields import (
    METHOD_ROW_COLUMNS,
    measure_field_methods,
    methods_bias,
)
from radioshear.config import SimulationConfig
from radioshear.errors import ConfigError, Flag
from radioshear.imaging.metacal import MetacalParams, UniformCells, cell_frequencies

N, SCALE = 128, 0.143


def _product(**kw):
    kx, ky = cell_frequencies(N)
    return UniformCells(np.where(np.hypot(kx, ky) <= 32.0, 1e12, 0.0),
                        params=MetacalParams(**kw))


def _addition_jacobian(g, gamma=0.01, *, distortion=False):
    """``∂(γ ⊕ g)/∂γ`` at γ = 0 by central differences of GalSim's shear addition with the
    lensing shear applied second (``Shear(γ) + Shear(g)``: GalSim's ``s1 + s2`` applies
    ``s2`` first), rows e_i, columns γ_j; ``distortion``: of χ instead of g."""
    import galsim

    gs = galsim.Shear(g1=g[0], g2=g[1])
    jac = np.empty((2, 2))
    for j in range(2):
        d = np.zeros(2)
        d[j] = gamma
        p, m = galsim.Shear(g1=d[0], g2=d[1]) + gs, galsim.Shear(g1=-d[0], g2=-d[1]) + gs
        if distortion:
            jac[:, j] = [(p.e1 - m.e1) / (2 * gamma), (p.e2 - m.e2) / (2 * gamma)]
        else:
            jac[:, j] = [(p.g1 - m.g1) / (2 * gamma), (p.g2 - m.g2) / (2 * gamma)]
    return jac


def _images(product, prof):
    cells = profile_cells(prof, n=N, pixel_scale_arcsec=SCALE)
    return product.metacal_images(cells, np.zeros_like(cells))


@pytest.mark.parametrize("hlr,g", [(0.5, (0.2, -0.1)), (0.3, (0.0, 0.0))])
def test_lensfit_on_product_recovers_a_sheared_exponential(hlr, g):
    """Noise-free, lensfit's model is exact for an exponential: its ML e on the product's
    cells is the galaxy's g to 2e-4, and R is the Jacobian of the shear addition (the
    identity for a round galaxy) to 2e-3."""
    import galsim

    p = _product()
    est = LensfitOnProduct(p, pixel_scale_arcsec=SCALE)
    res = est.shape(_images(p, galsim.Exponential(half_light_radius=hlr, flux=5e-5)
                           .shear(g1=g[0], g2=g[1])))
    assert res.flag == 0
    assert np.abs(res.e - np.array(g)).max() < 2e-4
    assert np.abs(res.R - _addition_jacobian(g)).max() < 2e-3
    assert res.extra["size_arcsec"] == pytest.approx(hlr, rel=2e-3)


def test_lensfit_response_sees_the_model_bias():
    """For a Sérsic n = 3 galaxy the exponential model is wrong: the e it fits is not g,
    but R predicts how that e moves when the sky is sheared (metacal's point), to 2 %."""
    import galsim

    p = _product()
    est = LensfitOnProduct(p, pixel_scale_arcsec=SCALE)
    gal = galsim.Sersic(n=3.0, half_light_radius=0.4, flux=5e-5).shear(g1=0.15, g2=0.05)
    base = est.shape(_images(p, gal))
    gam = np.array([0.01, -0.008])
    e = {s: est.shape(_images(p, gal.shear(g1=s * gam[0], g2=s * gam[1]))).e for s in (1, -1)}
    got = 0.5 * (e[1] - e[-1])
    assert np.abs(got - base.R @ gam).max() < 0.02 * np.abs(base.R @ gam).max()


def test_supercals_hsm_on_product_response():
    """SuperCALS' REGAUSS with the metacal PSF: noise-free, its corrected distortion of an
    exponential is the galaxy's χ to 5e-3 and its response the Jacobian of χ under the
    shear addition to 0.05 of R ≈ 1.8 (REGAUSS' own approximation: 0.034 measured); KSB's
    g and ∂g/∂γ to 5e-3 and 0.08 (0.053 measured)."""
    import galsim

    p = _product()
    g = (0.2, -0.1)
    imgs = _images(p, galsim.Exponential(half_light_radius=0.5, flux=5e-5)
                   .shear(g1=g[0], g2=g[1]))
    chi = galsim.Shear(g1=g[0], g2=g[1])
    res = SuperCALSOnProduct(p, pixel_scale_arcsec=SCALE).shape(imgs)
    assert res.flag == 0
    assert np.abs(res.e - np.array([chi.e1, chi.e2])).max() < 5e-3
    assert np.abs(res.R - _addition_jacobian(g, distortion=True)).max() < 0.05
    ksb = SuperCALSOnProduct(p, pixel_scale_arcsec=SCALE, estimator="KSB").shape(imgs)
    assert ksb.flag == 0
    assert np.abs(ksb.e - np.array(g)).max() < 5e-3
    assert np.abs(ksb.R - _addition_jacobian(g)).max() < 0.08


def test_failed_images_flag_the_galaxy():
    p = _product()
    zero = {k: np.zeros((64, 64)) for k in ("noshear", "1p", "1m", "2p", "2m")}
    for est in (LensfitOnProduct(p, pixel_scale_arcsec=SCALE),
                SuperCALSOnProduct(p, pixel_scale_arcsec=SCALE)):
        res = est.shape(zero)
        assert res.flag != 0 and np.isnan(res.e).all() and np.isnan(res.R).all()


def test_options_are_checked():
    p = _product()
    with pytest.raises(ConfigError):
        make_estimator("moments", p, pixel_scale_arcsec=SCALE)
    with pytest.raises(ConfigError):
        SuperCALSOnProduct(p, pixel_scale_arcsec=SCALE, estimator="BJ")
    with pytest.raises(ConfigError):
        LensfitOnProduct(p, pixel_scale_arcsec=SCALE, stamp=63)
    with pytest.raises(ConfigError):  # DeepShape reads N² images
        DeepShapeOnProduct(p, pixel_scale_arcsec=SCALE)
    with pytest.raises(ConfigError):
        measure_field_methods(0, seed=1, cfg=SimulationConfig(), per_field=2,
                              methods=("lensfit", "metacal"))


def test_deepshape_observation_is_the_metacal_image():
    """DeepShape's input: the image in Jy/beam of the metacal PSF (peak 1 at [N, N] of its
    2N grid), the exact noise RMS."""
    p = _product(stamp=N)
    est = DeepShapeOnProduct(p, pixel_scale_arcsec=SCALE)
    img = np.random.default_rng(3).normal(size=(N, N))
    obs = est.observation(img)
    assert obs.psf.shape == (2 * N, 2 * N) and obs.psf[N, N] == pytest.approx(1.0)
    assert np.unravel_index(np.argmax(obs.psf), obs.psf.shape) == (N, N)
    assert np.allclose(obs.dirty * est.peak, img)
    assert obs.noise_rms == pytest.approx(np.sqrt(p.noise_variance(metacal=True)) / est.peak)


def _synthetic_rows(r=((0.7, 0.05), (0.0, 0.6)), m_true=(0.0, 0.0), n_fields=8):
    rng = np.random.default_rng(2)
    rows = {k: [] for k in METHOD_ROW_COLUMNS}
    r = np.array(r)
    for f in range(n_fields):
        gam = rng.uniform(-0.02, 0.02, 2)
        for u in range(3):
            for mem in range(2):
                for s in (1, -1):
                    e = r @ ((1 + np.array(m_true)) * (s * gam))
                    vals = dict.fromkeys(METHOD_ROW_COLUMNS, 0.0)
                    vals.update(field=f, unit=u, member=mem, sign=s, gamma1=gam[0],
                                gamma2=gam[1], e1=e[0], e2=e[1], weight=1.0, flag=0,
                                r11=r[0, 0], r12=r[0, 1], r21=r[1, 0], r22=r[1, 1])
                    for k in METHOD_ROW_COLUMNS:
                        rows[k].append(vals[k])
    return {k: np.asarray(v) for k, v in rows.items()}


def test_methods_bias_divides_by_the_mean_response():
    b = methods_bias(_synthetic_rows(), n_boot=10)
    assert b["calibrated"]["M"] == pytest.approx([0.0, 0.0], abs=1e-12)
    assert b["uncalibrated"]["M"][1] == pytest.approx(-0.4, abs=1e-12)
    b2 = methods_bias(_synthetic_rows(m_true=(0.01, -0.02)), n_boot=10)
    assert b2["calibrated"]["M"] == pytest.approx([0.01, -0.02], abs=1e-12)
    assert b["response"]["mean"] == pytest.approx([0.7, 0.05, 0.0, 0.6])


def test_field_rows_are_deterministic():
    cfg = SimulationConfig()
    kw = dict(seed=5150, cfg=cfg, per_field=2, dec_deg=-30.0, methods=("lensfit", "supercals"))
    a = measure_field_methods(0, **kw)
    b = measure_field_methods(0, **kw)
    assert set(a) == {"lensfit", "supercals"}
    for m in a:
        assert set(a[m]) == set(METHOD_ROW_COLUMNS) and len(a[m]["e1"]) == 4
        assert np.all(a[m]["flag"] == 0)
        for k in ("e1", "e2", "r11", "r12", "r22", "snr", "size_arcsec"):
            assert np.array_equal(a[m][k], b[m][k])
    # the galaxies and shears of the metacal-moments rows of the same seed
    assert np.array_equal(a["lensfit"]["g1_int"], a["supercals"]["g1_int"])
    assert not np.allclose(a["lensfit"]["e1"], a["supercals"]["e1"])
    assert Flag.OUTSIDE_DOMAIN not in Flag(int(a["lensfit"]["flag"].max()))
