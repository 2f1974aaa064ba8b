"""Shear from fields (issue 16 item 4): the twin, the rows, the paired-difference estimator."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from radioshear.config import FieldConfig, PopulationConfig, SimulationConfig, TelescopeConfig
from radioshear.errors import ConfigError
from radioshear.pipeline.field_shear import (
    FieldShearRun,
    fit_kwargs,
    measure_field_shear,
    nearest_neighbour_arcsec,
    rotated_sky,
    run_field_shear,
)
from radioshear.pipeline.field_shear_stats import difference_rows, field_shear_summary
from radioshear.simulate.sky import draw_sky

# A tiny pointing: two 15-minute integrations of the full array (38,612 rows), a 1′ field,
# Sérsic indices near 1 (few GalSim tables), only the weak-lensing galaxies fitted.
TEL = TelescopeConfig(duration_h=0.5, integration_s=900.0, hour_angle_start_h=-0.25)
POP = PopulationConfig(sersic_n_min=0.95, sersic_n_max=1.05)
CFG = SimulationConfig(telescope=TEL, population=POP)
FIELD = FieldConfig(size_arcmin=1.0)
RUN = FieldShearRun(seed=4, n_fields=2, config=CFG, field=FIELD, fit_flux_min_ujy=18.2)


def test_the_twin_is_the_field_rotated_by_90_degrees_exactly():
    sky = draw_sky(FieldConfig(size_arcmin=2.0), POP, seed=11, gamma=(0.0, 0.0))
    tw = rotated_sky(sky)
    assert np.array_equal(tw.g1_int, -sky.g1_int) and np.array_equal(tw.g2_int, -sky.g2_int)
    assert np.array_equal(tw.l, -sky.m) and np.array_equal(tw.m, sky.l)
    # unlensed, the twin's truth is minus the original's, to float precision
    np.testing.assert_allclose(tw.g1, -sky.g1, rtol=0, atol=1e-15)
    np.testing.assert_allclose(tw.g2, -sky.g2, rtol=0, atol=1e-15)
    # four quarter turns are the identity; distances are kept
    back = rotated_sky(rotated_sky(rotated_sky(tw)))
    assert np.array_equal(back.l, sky.l) and np.array_equal(back.m, sky.m)
    np.testing.assert_allclose(nearest_neighbour_arcsec(tw), nearest_neighbour_arcsec(sky),
                               rtol=1e-12)
    for name in ("flux_jy", "hlr_arcsec", "sersic_n", "spectral_index"):
        assert np.array_equal(getattr(tw, name), getattr(sky, name))


def test_lensed_twin_keeps_the_shear():
    g = (0.04, -0.03)
    sky = draw_sky(FieldConfig(size_arcmin=2.0), POP, seed=12, gamma=g)
    tw = rotated_sky(sky)
    assert tw.gamma == sky.gamma
    # to first order in g_int the ring average of the lensed shapes is γ
    small = np.hypot(sky.g1_int, sky.g2_int) < 0.1
    assert small.sum() >= 3
    avg = 0.5 * (sky.g1[small] + tw.g1[small])
    np.testing.assert_allclose(avg, g[0], atol=3e-3)


def _synthetic_rows(m_iso, c_iso, m_v, c_v, n_fields=12, n_units=5, seed=0):
    """Rows of a ring-2, paired-noise run whose e follow a known linear bias exactly."""
    rng = np.random.default_rng(seed)
    cols = {k: [] for k in ("field", "unit", "member", "sign", "gamma1", "gamma2",
                            "e_int", "flux_jy", "snr", "e1_isolated", "e2_isolated",
                            "e1_x", "e2_x", "weight_isolated", "weight_x", "flag_isolated",
                            "flag_x", "d_nn_arcsec", "g1_true", "g2_true")}
    for f in range(n_fields):
        gam = rng.uniform(-0.05, 0.05, 2)
        for u in range(n_units):
            gi = rng.uniform(-0.3, 0.3, 2)
            noise = rng.normal(0, 0.1, 2)  # the same at ±γ (paired noise)
            w = rng.uniform(5, 15)
            for member in (0, 1):
                for sign in (1, -1):
                    base = (gi if member == 0 else -gi) + noise
                    vals = {"field": f, "unit": u, "member": member, "sign": sign,
                            "gamma1": gam[0], "gamma2": gam[1], "e_int": np.hypot(*gi),
                            "flux_jy": 1e-4, "snr": 50.0, "weight_isolated": w,
                            "weight_x": 2 * w, "flag_isolated": 0, "flag_x": 0,
                            "d_nn_arcsec": 5.0, "g1_true": 0.0, "g2_true": 0.0}
                    for a in (0, 1):
                        vals[f"e{a + 1}_isolated"] = base[a] + (1 + m_iso[a]) * sign * gam[a] \
                            + c_iso[a]
                        vals[f"e{a + 1}_x"] = base[a] + (1 + m_v[a]) * sign * gam[a] + c_v[a]
                    for k, v in vals.items():
                        cols[k].append(v)
    return {k: np.asarray(v) for k, v in cols.items()}


def test_paired_difference_recovers_a_known_bias_exactly():
    from radioshear.shear.estimators import shear_bias, unit_table

    rows = _synthetic_rows((0.01, -0.02), (1e-3, -2e-3), (0.015, -0.005), (4e-3, 1e-3))
    iso = shear_bias(unit_table(difference_rows(rows, "isolated", reference="isolated"),
                                ring=2, protocol="paired-noise"),
                     protocol="paired-noise", n_boot=20, unit_bootstrap=False)
    np.testing.assert_allclose(iso["M"], [0.0, 0.0], atol=1e-12)  # a variant minus itself
    d = shear_bias(unit_table(difference_rows(rows, "x"), ring=2, protocol="paired-noise"),
                   protocol="paired-noise", n_boot=20, unit_bootstrap=False)
    np.testing.assert_allclose(d["M"], [0.005, 0.015], atol=1e-12)
    np.testing.assert_allclose(d["C"], [3e-3, 3e-3], atol=1e-12)
    assert max(d["M_err"]) < 1e-12  # the paired noise and the ring cancel exactly


def test_two_tiny_fields_rows_summary_and_order_independence(tmp_path):
    rows, timing = run_field_shear(RUN, tmp_path / "run", progress=False)
    n = len(rows["field"])
    assert n > 0 and n % 4 == 0 and timing["n_wl"] * 4 == n
    assert set(np.unique(rows["field"])) <= {0, 1}
    for v in RUN.variants:
        assert np.isfinite(rows[f"e1_{v}"][rows[f"flag_{v}"] == 0]).all()
    assert (rows["flag_isolated"] == 0).mean() > 0.3  # SNR ~ 10 on this short track
    # every image of a galaxy shares its distance to the nearest neighbour and its flux
    key = rows["field"] * 1000 + rows["unit"]
    for k in np.unique(key):
        assert np.ptp(rows["d_nn_arcsec"][key == k]) < 1e-9
        assert np.ptp(rows["flux_jy"][key == k]) == 0
    # field 1 alone is the same bits as field 1 of the run: no order or worker dependence
    alone = measure_field_shear(dataclasses.replace(RUN, first_field=1, n_fields=1), 1)
    sel = rows["field"] == 1
    for c in ("e1_subtract", "e2_none", "e1_isolated", "snr", "g1_true"):
        assert np.array_equal(alone[c], rows[c][sel])
    # resumed: the shards are read back, nothing is recomputed
    again, t2 = run_field_shear(RUN, tmp_path / "run", progress=False)
    assert t2["total"] == timing["total"] and np.array_equal(again["e1_none"], rows["e1_none"])
    s = field_shear_summary(rows, variants=RUN.separations, n_fields=2, area_arcmin2=1.0,
                            n_boot=10)
    assert s["density"]["wl"] == pytest.approx(timing["n_wl"] / 2.0)
    assert len(s["variants"]["subtract"]["bins"]) == 4


def test_bad_runs_name_their_parameter():
    assert fit_kwargs("none") == {"n_iter": 1, "auto_seed": False}
    with pytest.raises(ConfigError, match="field_shear.n_fields"):
        FieldShearRun(seed=1, n_fields=0)
    with pytest.raises(ConfigError, match="field_shear.fit_flux_min_ujy"):
        FieldShearRun(seed=1, n_fields=1, fit_flux_min_ujy=50.0)
    with pytest.raises(ConfigError, match="field_shear.separations"):
        FieldShearRun(seed=1, n_fields=1, separations=("subtract", "subtract"))
