"""Self-calibration (calibration/selfcal.py) and calibrated shear runs.

Tiers: analytic (noise-free: the bias is the fitter's error, ~0, and the response is the
Jacobian of GalSim's shear addition at the fitted shape); properties (settings refused,
failed fits flagged); the pipeline (rows carry the columns, e is the corrected one,
bit-identical for a seed; refusals where the data path cannot carry it).
"""

import numpy as np
import pytest

from radioshear.calibration.selfcal import SELFCAL_COLUMNS, SelfCalibration, self_calibrate
from radioshear.errors import ConfigError
from radioshear.methods import get_method
from radioshear.methods.base import ShapeResult
from radioshear.population import Galaxy, render_galaxy


@pytest.fixture(scope="module")
def path(tiny_cfg, tiny_coverage):
    inst, cov = tiny_coverage
    lf = get_method("lensfit")
    return lf.fast_pointing(uvw_m=cov.uvw_m, freq_hz=inst.freq_hz, sigma=inst.sigma_rows(),
                            pixel_scale_arcsec=tiny_cfg.imaging.pixel_scale_arcsec,
                            image_size=tiny_cfg.imaging.image_size)


def _jacobian(g, delta=1e-4):
    import galsim

    def add(s):
        t = galsim.Shear(g1=s[0], g2=s[1]) + galsim.Shear(g1=g[0], g2=g[1])  # g, then s
        return np.array([t.g1, t.g2])

    return np.column_stack([(add((delta, 0)) - add((-delta, 0))) / (2 * delta),
                            (add((0, delta)) - add((0, -delta))) / (2 * delta)])


def test_noise_free_response_is_the_shear_addition_jacobian(path, tiny_cfg):
    img = tiny_cfg.imaging
    gal = Galaxy(flux_jy=2e-4, hlr_arcsec=0.4, sersic_n=1.0, g1=0.25, g2=-0.15, ra_rad=0.0,
                 dec_rad=np.deg2rad(-30.0))
    model = render_galaxy(gal, image_size=img.image_size,
                          pixel_scale_arcsec=img.pixel_scale_arcsec)
    res, _ = path.measure(model, None)
    assert res.flag == 0 and abs(res.e1 - 0.25) < 5e-3 and abs(res.e2 + 0.15) < 5e-3
    out = self_calibrate(path, res, None, image_size=img.image_size,
                         pixel_scale_arcsec=img.pixel_scale_arcsec)
    assert set(out) == set(SELFCAL_COLUMNS) and out["cal_flag"] == 0
    resp = np.array([[out["r11"], out["r12"]], [out["r21"], out["r22"]]])
    np.testing.assert_allclose(resp, _jacobian((res.e1, res.e2)), atol=5e-3)
    assert abs(out["b1"]) < 1e-3 and abs(out["b2"]) < 1e-3
    assert (out["e1_raw"], out["e2_raw"]) == (res.e1, res.e2)


def test_failed_measurement_is_a_flagged_calibration(path, tiny_cfg):
    img = tiny_cfg.imaging
    bad = ShapeResult.failed(2)
    out = self_calibrate(path, bad, None, image_size=img.image_size,
                         pixel_scale_arcsec=img.pixel_scale_arcsec)
    assert out["cal_flag"] != 0 and np.isnan(out["r11"]) and np.isnan(out["b1"])
    # a result without the best-fit parameters cannot be resimulated
    out = self_calibrate(path, ShapeResult(e1=0.1, e2=0.0), None, image_size=img.image_size,
                         pixel_scale_arcsec=img.pixel_scale_arcsec)
    assert out["cal_flag"] != 0


@pytest.mark.parametrize("delta", [0.0, -0.01, 0.2, True, "0.01"])
def test_settings_refuse_bad_steps(delta):
    with pytest.raises(ConfigError, match="delta"):
        SelfCalibration(delta=delta)


def test_calibrated_field_rows(tiny_cfg):
    from radioshear.pipeline.fields import ROW_COLUMNS, measure_field_cells

    lf = get_method("lensfit")
    kw = dict(seed=5, cfg=tiny_cfg, method=lf, per_field=2, ring=2, protocol="paired-noise")
    a = measure_field_cells(0, calibration="self", **kw)
    b = measure_field_cells(0, calibration="self", **kw)
    plain = measure_field_cells(0, **kw)
    assert set(a) == set(ROW_COLUMNS) | set(SELFCAL_COLUMNS)
    for k in set(a) - {"seconds"}:  # wall time is the one column that may differ
        np.testing.assert_array_equal(a[k], b[k])
    # the image noise is the uncalibrated run's: the raw e are its e, bit for bit
    np.testing.assert_array_equal(a["e1_raw"], plain["e1"])
    ok = a["cal_flag"] == 0
    assert ok.any()
    np.testing.assert_array_equal(a["e1"], a["e1_raw"])  # the estimator divides by R only
    assert np.all(np.isfinite(a["b1"][ok]))
    # both signs of a pair share the resimulation noise: responses close, not equal
    r = a["r11"].reshape(-1, 2)
    assert np.all(np.isfinite(r[ok.reshape(-1, 2).all(axis=1)]))


def test_run_refuses_calibration_the_data_path_cannot_carry(tmp_path):
    from radioshear.pipeline.runs import ShearRun

    with pytest.raises(ConfigError, match="calibration"):
        ShearRun(out=tmp_path, method="lensfit", n_fields=1, per_field=2, vis_path="full",
                 calibration="self")
    with pytest.raises(ConfigError, match="calibration"):
        ShearRun(out=tmp_path, method="moments", n_fields=1, per_field=2, calibration="self")
    with pytest.raises(ConfigError, match="calibration"):
        ShearRun(out=tmp_path, method="lensfit", n_fields=1, per_field=2,
                 calibration="metacalx")


def test_shear_run_reports_calibrated_and_raw(tmp_path, tiny_cfg):
    from radioshear.pipeline.shear import ShearRun, run_shear

    run = ShearRun(out=tmp_path / "r", method="lensfit", n_fields=3, per_field=2,
                   protocol="paired-noise", config=tiny_cfg, calibration="self", n_boot=20,
                   plots=False, progress=False, seed=3)
    doc = run_shear(run)
    cal = doc["calibration"]
    assert cal["kind"] == "self" and len(cal["response_mean"]) == 4
    assert set(cal["uncalibrated"]) == {"M", "M_err", "C", "C_err"}
    # resuming the run reads the calibrated shards back (their identity includes it)
    again = run_shear(run)
    assert again["M"] == doc["M"] and again["timing"]["shards_run"] == 0


def test_sources_of_a_field_self_calibrated_on_its_coverage(tiny_cfg, tiny_coverage):
    """Two sources of one noise-free pointing fitted by fit_field, then self-calibrated
    on the field's own samples: the responses are the shear-addition Jacobians, the
    rows are the same for the same seed, and a flagged fit gives a flagged row."""
    import math

    from radioshear.methods.lensfit import fit_field, predict_source
    from radioshear.observation import Visibilities

    inst, cov = tiny_coverage
    n = cov.uvw_m.shape[0]
    probe = Visibilities(uvw_m=cov.uvw_m, freq_hz=inst.freq_hz,
                         vis=np.zeros((n, len(inst.freq_hz)), complex),
                         sigma=inst.sigma_rows(), ant1=np.zeros(n, np.int32),
                         ant2=np.ones(n, np.int32), time_s=np.zeros(n))
    lm = [(0.0, 0.0), (40 * 4.848e-6, -30 * 4.848e-6)]
    shapes = [(0.2, -0.1), (-0.15, 0.25)]
    data = sum(predict_source(probe, np.array([3e-4, math.log(0.25 * 4.848e-6), g1, g2, 0, 0]),
                              l0, m0) for (l0, m0), (g1, g2) in zip(lm, shapes, strict=True))
    import dataclasses

    vis = dataclasses.replace(probe, vis=data)
    lf = get_method("lensfit", pixel_window=None)
    res = fit_field(vis, np.array(lm), method=lf)
    img = tiny_cfg.imaging
    from radioshear.calibration.selfcal import self_calibrate_sources

    kw = dict(method=lf, image_size=img.image_size, pixel_scale_arcsec=img.pixel_scale_arcsec,
              seed=4)
    rows = self_calibrate_sources(vis, res, **kw)
    again = self_calibrate_sources(vis, res, **kw)
    assert rows == again and len(rows) == 2
    for r, out in zip(res, rows, strict=True):
        assert r.flag == 0 and out["cal_flag"] == 0
        resp = np.array([[out["r11"], out["r12"]], [out["r21"], out["r22"]]])
        # noisy resimulations: the response within its noise of the Jacobian
        np.testing.assert_allclose(resp, _jacobian((r.e1, r.e2)), atol=0.06)
    flagged = self_calibrate_sources(vis, [ShapeResult.failed(2)], **kw)
    assert flagged[0]["cal_flag"] != 0


def test_bench_self_calibration_rows_and_refusals(tmp_path, tiny_cfg):
    from radioshear.pipeline import BenchRun
    from radioshear.pipeline.bench import run_bench

    run = BenchRun(out=tmp_path / "b", methods=("lensfit", "moments"), simulate=3, seed=2,
                   config=tiny_cfg, calibration="self", figure=False, progress=False)
    doc = run_bench(run)
    cal = doc["methods"]["lensfit"]["calibrated"]
    assert len(cal["response_mean"]) == 4 and cal["calibration_time_mean_s"] > 0
    assert "calibrated" not in doc["methods"]["moments"]
    assert doc["methods"]["lensfit"]["options"]["calibration"] == "self"
    from astropy.table import Table

    t = Table.read(tmp_path / "b" / "sources_lensfit.fits")
    ok = t["x_cal_flag"] == 0
    np.testing.assert_array_equal(t["x_e1_cal"][ok], t["e1"][ok] - t["x_b1"][ok])
    with pytest.raises(ConfigError, match="calibration"):
        BenchRun(out=tmp_path / "c", methods=("moments",), simulate=3, calibration="self")
    with pytest.raises(ConfigError, match="calibration"):
        BenchRun(out=tmp_path / "c", methods=("lensfit",), simulate=3, calibration="meta")


def test_shear_run_on_the_metacal_product(tmp_path, tiny_cfg):
    """--calibration metacal: the product's rows carry the response, the estimator divides
    by its mean (shear.json's calibrated M differs from the raw one by the response);
    only the moments method takes it."""
    from radioshear.pipeline.shear import ShearRun, run_shear

    run = ShearRun(out=tmp_path / "m", method="moments", n_fields=3, per_field=2,
                   protocol="paired-noise", config=tiny_cfg, calibration="metacal",
                   shear_max=0.02, n_boot=20, plots=False, progress=False, seed=4)
    doc = run_shear(run)
    cal = doc["calibration"]
    assert cal["kind"] == "metacal" and 0.05 < cal["response_mean"][0] < 0.9
    assert cal["uncalibrated"]["M"][0] < -0.3  # the raw adaptive moments: M ≈ -0.67
    from radioshear.pipeline.shear import load_rows, row_columns

    rows = load_rows(run.out, columns=row_columns(run))
    ok = rows["flag"] == 0
    assert ok.sum() >= 8 and np.all(np.isfinite(rows["r11"][ok]))
    np.testing.assert_array_equal(rows["e1"], rows["e1_raw"])
    with pytest.raises(ConfigError, match="moments"):
        ShearRun(out=tmp_path / "x", method="lensfit", n_fields=1, per_field=2,
                 calibration="fpfs")  # FPFS is its own estimator
    with pytest.raises(ConfigError, match="moments"):
        ShearRun(out=tmp_path / "x", method="ring", n_fields=1, per_field=2,
                 calibration="metacal")


@pytest.mark.parametrize("method", ["lensfit", "supercals"])
def test_shear_run_of_a_method_on_the_metacal_product(tmp_path, tiny_cfg, method):
    """--method lensfit|supercals --calibration metacal: that method's estimator on the
    product (calibration.metacal_methods), its response in every row."""
    from radioshear.pipeline.shear import ShearRun, load_rows, row_columns, run_shear

    run = ShearRun(out=tmp_path / method, method=method, n_fields=2, per_field=2,
                   protocol="paired-noise", config=tiny_cfg, calibration="metacal",
                   shear_max=0.02, n_boot=20, plots=False, progress=False, seed=4)
    doc = run_shear(run)
    rows = load_rows(run.out, columns=row_columns(run))
    ok = rows["flag"] == 0
    assert ok.sum() >= 4 and np.all(np.isfinite(rows["r11"][ok]))  # tiny track: some fail
    r = np.mean(rows["r11"][ok])
    # lensfit's e is g (R ≈ 1 where resolved); SuperCALS reports χ, whose R on the tiny
    # track's barely resolved galaxies is small but positive (≈ 1.7 at full size)
    assert (0.5 < r < 1.5) if method == "lensfit" else (0.1 < r < 2.5)
    assert doc["calibration"]["kind"] == "metacal"
