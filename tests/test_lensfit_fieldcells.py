"""The fast visibility path of lensfit (methods/lensfit/fieldcells.py) against the full one.

Tiers: the cell layout is the full reduction's (exact); the model's cell means against the
exact reduction of predicted visibilities (the truncation bound of the docstring, and that
it falls with the order); the per-cell noise law (fixed-seed statistics); the noise-free
estimates against the full path (≤ 1e-3 σ); the pipeline's cells loop (determinism,
rows, refusals).
"""

import types
from pathlib import Path

import numpy as np
import pytest

from radioshear.constants import ARCSEC_TO_RAD
from radioshear.errors import ConfigError
from radioshear.methods import get_method
from radioshear.methods.lensfit.fieldcells import FieldCells
from radioshear.observation.predict import predict_image
from radioshear.population import Galaxy, render_galaxy


@pytest.fixture(scope="module")
def setup(tiny_cfg, tiny_coverage):
    inst, cov = tiny_coverage
    lf = get_method("lensfit")
    pix = tiny_cfg.imaging.pixel_scale_arcsec * ARCSEC_TO_RAD
    n = tiny_cfg.imaging.image_size
    sigma = inst.sigma_rows()
    fcs = {o: FieldCells(cov.uvw_m, inst.freq_hz, sigma, du=lf.du, k_min=lf.k_min,
                         pixel_scale_rad=pix, image_size=n, order=o) for o in (0, 2, 3, 4)}
    return types.SimpleNamespace(inst=inst, cov=cov, lf=lf, pix=pix, n=n, sigma=sigma,
                                 fcs=fcs, cfg=tiny_cfg)


def _galaxy(hlr=0.6, n=1.6, g=(0.3, -0.2)):
    return Galaxy(flux_jy=1e-4, hlr_arcsec=hlr, sersic_n=n, g1=g[0], g2=g[1], ra_rad=0.0,
                  dec_rad=np.deg2rad(-30.0))


def _model(s, gal, shear=(0.02, -0.03)):
    return render_galaxy(gal, image_size=s.n, pixel_scale_arcsec=s.cfg.imaging.pixel_scale_arcsec,
                         shear=shear)


def _exact(s, image, l0=0.0, m0=0.0, noise=None):
    vis = predict_image(image, s.cov.uvw_m, s.inst.freq_hz, pixel_scale_rad=s.pix,
                        epsilon=1e-12)
    if noise is not None:
        vis = vis + noise
    v = types.SimpleNamespace(uvw_m=s.cov.uvw_m, freq_hz=s.inst.freq_hz, vis=vis,
                              sigma=s.sigma)
    return s.lf.reduce(v, l0=l0, m0=m0, pixel_rad=s.pix), vis


def test_template_is_the_full_reduction_layout(setup):
    s = setup
    model = _model(s, _galaxy())
    exact, _ = _exact(s, model)
    t = s.fcs[3].template
    for name in ("u", "v", "cuu", "cuv", "cvv", "w", "pw", "aptr", "au", "av", "apw"):
        np.testing.assert_array_equal(getattr(t, name), getattr(exact, name), err_msg=name)
    assert (t.n_used, t.n_flagged) == (exact.n_used, exact.n_flagged)
    # the second moments of the moment pass are the layout's covariances
    np.testing.assert_allclose(s.fcs[3].moments[:, 0], t.cuu, rtol=1e-9, atol=1e-9 * t.cuu.max())


@pytest.mark.parametrize("gal", [_galaxy(), _galaxy(hlr=0.3, n=2.0, g=(-0.5, 0.1)),
                                 _galaxy(hlr=1.2, n=0.8, g=(0.05, 0.6))])
def test_cell_means_match_the_exact_reduction(setup, gal):
    """χ² of (fast - exact) / SNR² falls with the order and is below the docstring's
    bounds (measured 2e-10, 8e-11, 2.5e-12 for the largest galaxy here)."""
    s = setup
    model = _model(s, gal)
    exact, _ = _exact(s, model)
    chi2 = {}
    for order, fc in s.fcs.items():
        cells, snr = fc.cells(model, None)
        chi2[order] = float(np.sum(exact.w * np.abs(cells.data - exact.data) ** 2)) / snr**2
    assert chi2[0] > 1e-8  # without the expansion the cell means are measurably wrong
    assert chi2[4] < chi2[3] < chi2[2] < chi2[0]
    assert chi2[2] < 3e-10 and chi2[3] < 1.2e-10 and chi2[4] < 4e-12


def test_snr_matches_the_visibility_sum(setup):
    s = setup
    model = _model(s, _galaxy())
    _, vis = _exact(s, model)
    exact = np.sqrt(np.sum(np.abs(vis) ** 2 / s.sigma[:, None] ** 2))
    _, snr = s.fcs[3].cells(model, None)
    assert snr == pytest.approx(exact, rel=1e-4)
    assert snr < exact  # the within-cell power is left out, never added


def test_regrid_matches_the_rotated_reduction(setup):
    s = setup
    model = _model(s, _galaxy())
    l0, m0 = 0.3 * ARCSEC_TO_RAD, -0.2 * ARCSEC_TO_RAD
    exact, _ = _exact(s, model, l0=l0, m0=m0)
    cells, _ = s.fcs[3].cells(model, None, l0=l0, m0=m0)
    assert (cells.l0, cells.m0) == (l0, m0)
    chi2 = float(np.sum(exact.w * np.abs(cells.data - exact.data) ** 2))
    assert chi2 < 1e-6


def test_cell_noise_has_the_law_of_reduced_visibility_noise(setup):
    """Per cell, W |n̄|² is χ²₂/2 per component for the drawn noise, as for the reduction of
    per-visibility noise (fixed seeds; 4σ tolerances)."""
    from radioshear.observation import draw_noise

    s = setup
    fc = s.fcs[3]
    t = fc.template
    rng = np.random.default_rng(2024)
    draws = [fc.draw_noise(rng) for _ in range(200)]
    z = np.stack([d.values for d in draws]) * np.sqrt(t.w)
    for part in (z.real, z.imag):
        assert abs(part.mean()) < 4 / np.sqrt(part.size)
        assert part.var() == pytest.approx(1.0, abs=4 * np.sqrt(2 / part.size))
    assert abs(np.mean(z.real * z.imag)) < 4 / np.sqrt(z.size)
    dof = 2 * (t.n_used - t.n_cells)
    sc = np.array([d.scatter for d in draws])
    assert sc.mean() == pytest.approx(dof, abs=4 * np.sqrt(2 * dof / sc.size))
    # the full path: per-visibility noise reduced into the same cells
    zero = np.zeros((s.n, s.n))
    full = []
    for _ in range(20):
        cells, _ = _exact(s, zero, noise=draw_noise(rng, s.sigma, len(s.inst.freq_hz)))
        full.append(cells.data * np.sqrt(cells.w))
    full = np.stack(full)
    assert np.var(full.real) == pytest.approx(1.0, abs=4 * np.sqrt(2 / full.size))


def test_noise_free_estimates_match_the_full_path(setup):
    """The acceptance criterion of issue 14: ≤ 1e-3 σ_e per galaxy without noise."""
    from radioshear.simulate import FieldPointing

    s = setup
    lf = s.lf
    dec = np.deg2rad(-30.0)
    path = lf.fast_pointing(uvw_m=s.cov.uvw_m, freq_hz=s.inst.freq_hz, sigma=s.sigma,
                            pixel_scale_arcsec=s.cfg.imaging.pixel_scale_arcsec,
                            image_size=s.n)
    fp = FieldPointing(s.cfg, dec, visibilities=True)
    zero = np.zeros((s.cov.uvw_m.shape[0], len(s.inst.freq_hz)), complex)
    for gal in (_galaxy(), _galaxy(hlr=0.4, n=1.9, g=(-0.4, -0.3))):
        model = _model(s, gal)
        fast, snr = path.measure(model, None)
        obs, snr_full = fp.observe_galaxy(model, zero)
        full = lf.measure(obs)
        assert fast.flag == full.flag == 0
        assert abs(fast.e1 - full.e1) <= 1e-3 * full.e1_err
        assert abs(fast.e2 - full.e2) <= 1e-3 * full.e2_err
        assert snr == pytest.approx(snr_full, rel=1e-4)
        assert fast.seconds > 0


def test_bad_image_and_order_are_config_errors(setup):
    s = setup
    with pytest.raises(ConfigError, match="image"):
        s.fcs[3].cells(np.zeros((s.n + 1, s.n)), None)
    with pytest.raises(ConfigError, match="order"):
        FieldCells(s.cov.uvw_m, s.inst.freq_hz, s.sigma, du=s.lf.du, k_min=s.lf.k_min,
                   pixel_scale_rad=s.pix, image_size=s.n, order=5)


def test_cells_loop_is_deterministic_and_fills_every_row(tiny_cfg):
    from radioshear.pipeline.fields import ROW_COLUMNS, measure_field

    lf = get_method("lensfit", both=False)
    kw = dict(seed=5, cfg=tiny_cfg, method=lf, per_field=4, protocol="paired-noise",
              vis_path="cells")
    a = measure_field(2, **kw)
    b = measure_field(2, **kw)
    assert set(a) == set(ROW_COLUMNS) and len(a["e1"]) == 8
    for k in ROW_COLUMNS:
        if k != "seconds":
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert np.all(a["flag"] == 0) and np.all(np.isfinite(a["e1"]))
    # paired noise: the two signs of a member share galaxy and noise, differ by the shear
    assert np.all(a["sign"][::2] == 1) and np.all(a["sign"][1::2] == -1)
    assert np.all(a["g1_int"][::2] == a["g1_int"][1::2])


def test_vis_path_is_checked():
    from radioshear.methods.registry import method_class
    from radioshear.pipeline.fields import resolve_vis_path
    from radioshear.pipeline.runs import ShearRun

    assert resolve_vis_path("auto", method_class("lensfit")) == "cells"
    assert resolve_vis_path("auto", method_class("moments")) == "full"
    assert resolve_vis_path("full", method_class("lensfit")) == "full"
    with pytest.raises(ConfigError, match="vis_path"):
        resolve_vis_path("cells", method_class("moments"))
    with pytest.raises(ConfigError, match="vis_path"):
        ShearRun(out="x", method="lensfit", n_fields=1, per_field=2, vis_path="fast")


#: The tiny configuration of conftest (1 h track, 64² images) as a TOML file
TINY_TOML = (Path(__file__).parent / "tiny.toml").read_text()


def test_shear_command_runs_lensfit_on_cells_and_refuses_cells_for_image_methods(
        tmp_path, capsys):
    import json

    from radioshear.cli import main

    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY_TOML)
    out = tmp_path / "run"
    assert main(["shear", "--method", "lensfit", "--fields", "2", "--per-field", "2",
                 "--protocol", "paired-noise", "--bootstrap", "20", "--config", str(cfg),
                 "--no-progress", "--out", str(out)]) == 0
    doc = json.loads((out / "shear.json").read_text())
    assert doc["vis_path"] == "cells" and doc["n_images"] == 8
    assert json.loads((out / "manifest.json").read_text())["vis_path"] == "cells"
    capsys.readouterr()
    bad = tmp_path / "bad"
    assert main(["shear", "--method", "moments", "--fields", "1", "--per-field", "2",
                 "--vis-path", "cells", "--config", str(cfg), "--no-progress",
                 "--out", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--vis-path" in err[0] and "Traceback" not in err[0]
    assert not bad.exists()


def test_flagged_rows_and_several_channels(tiny_cfg):
    """Flags (σ = inf) and a multi-channel band: the same cells as the full reduction, and
    cell means within the order-4 bound."""
    import dataclasses

    from radioshear.telescope import instrument

    cfg = dataclasses.replace(tiny_cfg, telescope=dataclasses.replace(tiny_cfg.telescope,
                                                                      n_channels=3))
    inst = instrument(cfg.telescope)
    cov = inst.coverage(np.deg2rad(-45.0))
    sigma = np.broadcast_to(inst.sigma_rows()[:, None], (cov.uvw_m.shape[0], 3)).copy()
    sigma[::7, 1] = np.inf
    lf = get_method("lensfit")
    pix = cfg.imaging.pixel_scale_arcsec * ARCSEC_TO_RAD
    n = cfg.imaging.image_size
    fc = FieldCells(cov.uvw_m, inst.freq_hz, sigma, du=lf.du, k_min=lf.k_min,
                    pixel_scale_rad=pix, image_size=n)
    s = types.SimpleNamespace(cov=cov, inst=inst, pix=pix, n=n, sigma=sigma, lf=lf, cfg=cfg)
    model = _model(s, _galaxy())
    exact, _ = _exact(s, model)
    assert exact.n_flagged == fc.template.n_flagged > 0
    np.testing.assert_array_equal(fc.template.w, exact.w)
    cells, snr = fc.cells(model, None)
    assert float(np.sum(exact.w * np.abs(cells.data - exact.data) ** 2)) / snr**2 < 4e-12


@pytest.mark.slow
def test_noisy_estimates_scatter_as_on_the_full_path(setup):
    """End to end through the fit: with noise, (e - e_noise-free) / σ scatters alike on
    both paths (the cell noise has the law of reduced visibility noise), and the two
    paths' reported σ agree (fixed seeds; 24 galaxy images, 48 values per path).

    On this 1 h track (SNR ~ 70) lensfit's σ is ~15 % low on both paths: χ²/N = 1.36
    (fast) and 1.34 (full) over 300 values (same galaxies, other seeds).  The bounds: the
    ratio of the two χ²₄₈ inside [0.40, 2.5] (F(48, 48) puts 99.9 % in [0.38, 2.65]).
    """
    from radioshear.observation import draw_noise
    from radioshear.simulate import FieldPointing

    s = setup
    lf = s.lf
    path = lf.fast_pointing(uvw_m=s.cov.uvw_m, freq_hz=s.inst.freq_hz, sigma=s.sigma,
                            pixel_scale_arcsec=s.cfg.imaging.pixel_scale_arcsec,
                            image_size=s.n)
    fp = FieldPointing(s.cfg, np.deg2rad(-30.0), visibilities=True)
    rng_fast, rng_full = np.random.default_rng(11), np.random.default_rng(12)
    pops = np.random.default_rng(13)
    z = {"fast": [], "full": []}
    sig_ratio = []
    for _ in range(24):
        gal = _galaxy(hlr=pops.uniform(0.3, 0.9), n=pops.uniform(0.7, 2.0),
                      g=tuple(pops.uniform(-0.4, 0.4, 2)))
        model = _model(s, gal)
        truth, _ = path.measure(model, None)
        fast, _ = path.measure(model, path.draw_noise(rng_fast))
        obs, _ = fp.observe_galaxy(model, draw_noise(rng_full, s.sigma, len(s.inst.freq_hz)))
        full = lf.measure(obs)
        assert fast.flag == full.flag == truth.flag == 0
        for name, r in (("fast", fast), ("full", full)):
            z[name] += [(r.e1 - truth.e1) / r.e1_err, (r.e2 - truth.e2) / r.e2_err]
        sig_ratio.append(fast.e1_err / full.e1_err)
    chi2 = {name: float(np.sum(np.square(v))) for name, v in z.items()}
    assert 0.4 < chi2["fast"] / chi2["full"] < 2.5, chi2
    assert all(0.6 * 48 < v < 2.5 * 48 for v in chi2.values()), chi2
    # σ comes from the Fisher matrix at the fit: the same data law, the same σ to ~1/SNR
    assert np.median(sig_ratio) == pytest.approx(1.0, abs=0.05)
