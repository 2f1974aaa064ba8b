"""Tests of the telescope: layouts, earth-rotation uvw, hour angles, the radiometer.

Tiers: analytic (counts, the pole, HA = 0 at dec = lat, hand-calculated noise),
properties (|uvw| = |b|, row order), cross-checks (the shipped ECEF columns, an
independent direction-cosine derivation, casacore.measures), malformed inputs.
"""

import math
from pathlib import Path

import numpy as np
import pytest

from radioshear import constants as K
from radioshear.config import TelescopeConfig
from radioshear.errors import ConfigError, LayoutError
from radioshear.telescope import (
    LAYOUTS,
    baseline_sigma_jy,
    compute_uvw,
    hour_angles,
    instrument,
    load_layout,
    sefd_jy,
)

DATA = Path(__file__).resolve().parents[1] / "src" / "radioshear" / "telescope" / "data"


def _shipped_columns(names):
    lines = [ln for ln in (DATA / LAYOUTS["ska_mid_aa4"]).read_text("utf-8").splitlines()
             if ln.strip() and not ln.startswith("#")]
    header = lines[0].split(",")
    return np.loadtxt(lines[1:], delimiter=",", usecols=[header.index(c) for c in names])


@pytest.fixture(scope="module")
def layout():
    return load_layout()


@pytest.fixture(scope="module")
def full_inst():
    return instrument(TelescopeConfig())


# --------------------------------------------------------------------------- layouts


class TestShippedLayouts:
    def test_default_counts_names_diameters(self, layout):
        assert layout.n_dishes == 197 == K.N_DISHES_AA4
        assert layout.n_baselines == 19306 == K.N_BASELINES_AA4
        assert layout.names[:64] == tuple(f"M{i:03d}" for i in range(64))
        assert layout.names[64:] == tuple(f"SKA{i:03d}" for i in range(1, 134))
        np.testing.assert_array_equal(layout.diameter_m[:64], 13.5)
        np.testing.assert_array_equal(layout.diameter_m[64:], 15.0)
        assert layout.enu_m.shape == (197, 3) and layout.enu_m.dtype == np.float64
        assert "ska-sdp-datamodels" in layout.provenance

    def test_ost_layout(self):
        ost = load_layout("ska_mid_aa4_ost_2.3.1")
        assert ost.n_dishes == 197 and ost.n_baselines == 19306
        assert ost.names[0] == "M000" and ost.names[63] == "M063"
        assert ost.names[64] == "SKA001" and ost.names[-1] == "SKA133"
        assert np.sum(ost.diameter_m == 13.5) == 64 and np.sum(ost.diameter_m == 15.0) == 133

    def test_layouts_agree_in_the_core(self, layout):
        """The OST 2.3.1 layout is a different design: inner MeerKAT dishes agree to a few
        metres, M022/M023 appear swapped (as its header says), outer dishes move by km."""
        ost = load_layout("ska_mid_aa4_ost_2.3.1")
        d = np.linalg.norm(ost.enu_m - layout.enu_m, axis=1)
        assert d[0] < 1e-2  # both centred on M000
        assert d[:22].max() < 3.0
        assert d[22] > 100 and d[23] > 100
        assert np.linalg.norm(ost.enu_m[23] - layout.enu_m[22]) < 5.0
        assert np.linalg.norm(ost.enu_m[22] - layout.enu_m[23]) < 5.0
        assert 1e3 < d.max() < 6e3  # "up to ~4.8 km"

    def test_longest_baseline(self, layout):
        e = layout.enu_m
        d = np.linalg.norm(e[:, None, :] - e[None, :, :], axis=2).max()
        assert d == pytest.approx(157.4e3, rel=2e-3)

    def test_read_only(self, layout):
        with pytest.raises(ValueError):
            layout.enu_m[0, 0] = 1.0

    def test_baseline_indices(self, layout):
        a1, a2 = layout.baseline_indices()
        assert a1.dtype == np.int32 and len(a1) == 19306
        assert np.all(a1 < a2)
        assert (a1[0], a2[0]) == (0, 1) and (a1[195], a2[195]) == (0, 196)
        assert (a1[196], a2[196]) == (1, 2) and (a1[-1], a2[-1]) == (195, 196)
        assert len(set(zip(a1.tolist(), a2.tolist(), strict=True))) == 19306

    def test_itrf_reproduces_shipped_ecef(self, layout):
        xyz = _shipped_columns(("x_ecef_m", "y_ecef_m", "z_ecef_m"))
        assert np.max(np.abs(layout.itrf_m() - xyz)) < 1e-3

    def test_enu_is_shipped_enu(self, layout):
        enu = _shipped_columns(("east_m", "north_m", "up_m"))
        np.testing.assert_array_equal(layout.enu_m, enu)

    def test_itrf_centre_radius(self, layout):
        r = np.linalg.norm(layout.itrf_m()[0])  # M000 is the array centre
        assert 6.37e6 < r < 6.38e6


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text, "utf-8")
    return str(p)


GOOD = "# test layout\neast_m,north_m,up_m\n0,0,0\n100,0,1\n0,250,-2\n"


class TestUserLayouts:
    def test_good_file(self, tmp_path):
        path = _write(tmp_path, "good.csv", GOOD)
        lay = load_layout(path)
        assert lay.n_dishes == 3 and lay.n_baselines == 3
        assert lay.names == ("M000", "M001", "M002")
        np.testing.assert_array_equal(lay.diameter_m, 13.5)
        np.testing.assert_array_equal(lay.enu_m[1], [100.0, 0.0, 1.0])
        assert lay.provenance == "# test layout"

    def test_names_and_diameters_columns(self, tmp_path):
        path = _write(tmp_path, "named.csv",
                      "name,diameter_m,east_m,north_m,up_m\nA,12,0,0,0\nB,25,5,5,0\n")
        lay = load_layout(path)
        assert lay.names == ("A", "B")
        np.testing.assert_array_equal(lay.diameter_m, [12.0, 25.0])

    def test_user_layout_in_instrument(self, tmp_path):
        path = _write(tmp_path, "tel.csv", GOOD)
        inst = instrument(TelescopeConfig(layout=path, duration_h=1.0, integration_s=600.0,
                                          hour_angle_start_h=-0.5))
        cov = inst.coverage(-0.5)
        assert cov.nrow == 3 * 6

    def test_missing_file_is_config_error(self, tmp_path):
        path = str(tmp_path / "nope.csv")
        with pytest.raises(ConfigError, match="nope.csv"):
            load_layout(path)

    @pytest.mark.parametrize("text,what", [
        ("east_m,north_m\n0,0\n1,1\n", "missing column"),
        ("east_m,north_m,up_m\n0,0,0\n1,abc,0\n", "non-numeric"),
        ("east_m,north_m,up_m\n0,0,0\n1,nan,0\n", "non-finite"),
        ("east_m,north_m,up_m\n0,0,0\n10,20,0\n10,20,0\n", "share a position"),
        ("east_m,north_m,up_m\n5,5,5\n", "1 dish"),
        ("# only comments\n", "no data rows"),
        ("name,diameter_m,east_m,north_m,up_m\nA,12,0,0,0\nB,x,5,5,0\n", "diameter"),
        ("name,diameter_m,east_m,north_m,up_m\nA,12,0,0,0\nB,-3,5,5,0\n", "positive"),
    ])
    def test_malformed(self, tmp_path, text, what):
        fname = "bad_" + "".join(ch for ch in what if ch.isalnum()) + ".csv"
        path = _write(tmp_path, fname, text)
        with pytest.raises(LayoutError) as info:
            load_layout(path)
        msg = str(info.value)
        assert fname in msg and what in msg
        assert isinstance(info.value, ValueError)

    def test_missing_column_message_lists_columns(self, tmp_path):
        path = _write(tmp_path, "cols.csv", "east_m,north_m,height\n0,0,0\n1,1,1\n")
        with pytest.raises(LayoutError, match="up_m"):
            load_layout(path)


# --------------------------------------------------------------------------- hour angles


class TestHourAngles:
    def test_reference_track(self):
        t, ha = hour_angles(start_h=-4.0, duration_h=8.0, integration_s=300.0)
        assert len(t) == 96 == K.N_TIMES
        assert t[0] == pytest.approx(-4 * 3600 + 150, abs=1e-9)
        assert t[-1] == pytest.approx(4 * 3600 - 150, abs=1e-9)
        np.testing.assert_allclose(np.diff(t), 300.0, atol=1e-9)
        np.testing.assert_allclose(t, -t[::-1], atol=1e-9)
        np.testing.assert_allclose(ha, t * K.EARTH_ROTATION_RATE, rtol=1e-15)
        # sidereal: 8 h of UTC time is slightly more than 8 h of hour angle
        span_h = (ha[-1] - ha[0] + 300 * K.EARTH_ROTATION_RATE) * 12 / np.pi
        assert span_h == pytest.approx(8.0 * 86400 / 86164.0905, rel=1e-12)

    def test_offset_track(self):
        t, ha = hour_angles(start_h=-1.0, duration_h=4.0, integration_s=600.0)
        assert len(t) == 24
        assert t[0] == pytest.approx(-2 * 3600 + 300, abs=1e-9)  # from the track middle
        assert ha[0] == pytest.approx((-3600 + 300) * K.EARTH_ROTATION_RATE, rel=1e-14)
        assert ha[-1] == pytest.approx((3 * 3600 - 300) * K.EARTH_ROTATION_RATE, rel=1e-14)

    def test_rotation_rate(self):
        assert K.EARTH_ROTATION_RATE * 86164.0905 == pytest.approx(2 * np.pi, rel=1e-15)
        assert K.EARTH_ROTATION_RATE == pytest.approx(7.2921159e-5, rel=1e-7)


# --------------------------------------------------------------------------- uvw


def _source_vector_enu(ha, dec, lat):
    """Unit vector towards (HA, dec) in local East, North, Up."""
    return np.array([-np.cos(dec) * np.sin(ha),
                     np.cos(lat) * np.sin(dec) - np.sin(lat) * np.cos(dec) * np.cos(ha),
                     np.sin(lat) * np.sin(dec) + np.cos(lat) * np.cos(dec) * np.cos(ha)])


class TestUVW:
    def test_full_coverage_counts(self, full_inst):
        cov = full_inst.coverage(np.deg2rad(-30.0))
        assert cov.nrow == 1_853_376 == K.N_VISIBILITIES_AA4
        assert cov.n_visibilities == K.N_VISIBILITIES_AA4
        assert cov.uvw_m.shape == (cov.nrow, 3) and cov.uvw_m.dtype == np.float64
        assert len(np.unique(cov.time_s)) == 96
        assert np.all(cov.ant1 < cov.ant2)
        np.testing.assert_array_equal(cov.freq_hz, [1.4e9])
        assert cov.chan_width_hz == pytest.approx(420e6)

    def test_length_preserved_every_row(self, full_inst, layout):
        cov = full_inst.coverage(np.deg2rad(-47.0))
        b = layout.enu_m[cov.ant2] - layout.enu_m[cov.ant1]
        np.testing.assert_allclose(np.linalg.norm(cov.uvw_m, axis=1),
                                   np.linalg.norm(b, axis=1), rtol=1e-6)

    def test_rows_time_major(self, full_inst, layout):
        cov = full_inst.coverage(-0.3)
        nb = layout.n_baselines
        assert np.all(cov.time_s[:nb] == cov.time_s[0])
        assert cov.time_s[nb] == pytest.approx(cov.time_s[0] + 300.0)
        a1, a2 = layout.baseline_indices()
        np.testing.assert_array_equal(cov.ant1[nb:2 * nb], a1)
        k = 37
        one = compute_uvw(layout.enu_m, np.deg2rad(layout.lat_deg), -0.3,
                          full_inst.ha_rad[k:k + 1], a1, a2)
        np.testing.assert_array_equal(cov.uvw_m[k * nb:(k + 1) * nb], one)

    def test_pole(self, layout):
        """At dec = +90° w is the baseline's polar component and u² + v² is constant."""
        a1, a2 = layout.baseline_indices()
        sel = slice(0, 2000)
        lat = np.deg2rad(layout.lat_deg)
        ha = np.linspace(-1.0, 1.0, 7)
        uvw = compute_uvw(layout.enu_m, lat, np.pi / 2, ha, a1[sel], a2[sel]).reshape(7, -1, 3)
        b = layout.enu_m[a2[sel]] - layout.enu_m[a1[sel]]
        z = b[:, 1] * np.cos(lat) + b[:, 2] * np.sin(lat)
        scale = np.linalg.norm(b, axis=1)
        for k in range(7):
            np.testing.assert_allclose(uvw[k, :, 2], z, atol=1e-9 * scale.max())
            np.testing.assert_allclose(np.hypot(uvw[k, :, 0], uvw[k, :, 1]),
                                       np.hypot(uvw[0, :, 0], uvw[0, :, 1]),
                                       atol=1e-9 * scale.max())
        # and the uv point rotates by the hour angle difference
        ang = np.arctan2(uvw[:, :, 1], uvw[:, :, 0])
        big = np.hypot(uvw[0, :, 0], uvw[0, :, 1]) > 100
        dang = np.angle(np.exp(1j * (ang[1] - ang[0])))[big]
        np.testing.assert_allclose(np.abs(dang), ha[1] - ha[0], atol=1e-9)

    def test_transit_at_dec_equal_lat_is_enu(self, layout):
        """At HA = 0 and dec = latitude the source is at the zenith: (u, v, w) = (E, N, U)."""
        a1, a2 = layout.baseline_indices()
        lat = np.deg2rad(layout.lat_deg)
        uvw = compute_uvw(layout.enu_m, lat, lat, np.array([0.0]), a1, a2)
        b = layout.enu_m[a2] - layout.enu_m[a1]
        np.testing.assert_allclose(uvw, b, rtol=0, atol=1e-6)

    def test_u_is_east_at_transit(self, layout):
        a1, a2 = layout.baseline_indices()
        uvw = compute_uvw(layout.enu_m, np.deg2rad(layout.lat_deg), np.deg2rad(-60.0),
                          np.array([0.0]), a1, a2)
        b = layout.enu_m[a2] - layout.enu_m[a1]
        np.testing.assert_allclose(uvw[:, 0], b[:, 0], atol=1e-6)

    def test_against_direction_cosines(self, layout):
        """Independent derivation: w = b·s, v = b·∂s/∂δ, u = -b·∂s/∂H / cos δ (u towards
        increasing RA = East), s the ENU unit vector of the source; derivatives numerical."""
        rng = np.random.default_rng(31)
        lat = np.deg2rad(layout.lat_deg)
        a1, a2 = layout.baseline_indices()
        pick = rng.choice(len(a1), 40, replace=False)
        b = layout.enu_m[a2[pick]] - layout.enu_m[a1[pick]]
        h = 1e-6
        for _ in range(6):
            ha, dec = rng.uniform(-1.2, 1.2), rng.uniform(-1.4, 0.3)
            s = _source_vector_enu(ha, dec, lat)
            ds_dh = (_source_vector_enu(ha + h, dec, lat)
                     - _source_vector_enu(ha - h, dec, lat)) / (2 * h)
            ds_dd = (_source_vector_enu(ha, dec + h, lat)
                     - _source_vector_enu(ha, dec - h, lat)) / (2 * h)
            want = np.stack([-b @ ds_dh / np.cos(dec), b @ ds_dd, b @ s], axis=1)
            got = compute_uvw(layout.enu_m, lat, dec, np.array([ha]), a1[pick], a2[pick])
            scale = np.linalg.norm(b, axis=1)[:, None]
            np.testing.assert_allclose(got / scale, want / scale, atol=1e-8)

    def test_antisymmetric_in_antenna_order(self, layout):
        lat = np.deg2rad(layout.lat_deg)
        a = np.array([0, 5, 100], dtype=np.int32)
        c = np.array([7, 150, 196], dtype=np.int32)
        ha = np.array([-0.5, 0.2])
        np.testing.assert_allclose(compute_uvw(layout.enu_m, lat, -0.4, ha, a, c),
                                   -compute_uvw(layout.enu_m, lat, -0.4, ha, c, a), atol=1e-9)

    def test_uvw_lambda(self, full_inst):
        cov = full_inst.coverage(-0.5)
        np.testing.assert_allclose(cov.uvw_lambda(0)[:100],
                                   cov.uvw_m[:100] * 1.4e9 / K.SPEED_OF_LIGHT, rtol=1e-15)


# casacore ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ecef():
    return _shipped_columns(("x_ecef_m", "y_ecef_m", "z_ecef_m"))


def _casacore_vs_ours(layout, ecef, epoch, ra_deg, dec_deg, ha_offset_rad=0.0):
    cm = pytest.importorskip("casacore.measures")
    dm = cm.measures()
    dm.do_frame(dm.epoch("utc", epoch))
    dm.do_frame(dm.position("wgs84", f"{layout.lon_deg}deg", f"{layout.lat_deg}deg",
                            f"{layout.height_m}m"))
    direction = dm.direction("J2000", f"{ra_deg}deg", f"{dec_deg}deg")
    dm.do_frame(direction)
    hadec = dm.measure(direction, "HADEC")
    ha, dec = hadec["m0"]["value"] + ha_offset_rad, hadec["m1"]["value"]
    pairs = [(0, 1), (0, 150), (10, 190), (70, 196), (64, 65)]
    a1 = np.array([p[0] for p in pairs], dtype=np.int32)
    a2 = np.array([p[1] for p in pairs], dtype=np.int32)
    ours = compute_uvw(layout.enu_m, np.deg2rad(layout.lat_deg), dec, np.array([ha]), a1, a2)
    theirs = []
    for i, j in pairs:
        b = ecef[j] - ecef[i]
        res = dm.to_uvw(dm.baseline("itrf", f"{b[0]}m", f"{b[1]}m", f"{b[2]}m"))
        theirs.append(np.ravel(res["xyz"].get_value("m")))
    theirs = np.array(theirs)
    blen = np.linalg.norm(ecef[a2] - ecef[a1], axis=1)
    return np.max(np.abs(ours - theirs), axis=1) / blen


@pytest.mark.parametrize("epoch", ["2000/01/01/12:00:00", "2000/01/01/20:00:00"])
@pytest.mark.parametrize("ra_deg,dec_deg", [(0.0, -45.0), (100.0, -10.0), (30.0, -70.0)])
def test_uvw_against_casacore_measures(layout, ecef, epoch, ra_deg, dec_deg):
    """casacore computes uvw of the ITRF baselines (the shipped ECEF columns) towards a J2000
    direction, returned in the J2000 frame.  At an epoch at J2000.0 precession is negligible,
    so radioshear's compute_uvw at casacore's apparent HA and dec must agree; what is left is
    nutation/aberration, ~1e-4 rad (measured <= 6e-5 of |b|).  At epoch 2025 the J2000 frame is
    rotated by precession (~0.35°) and the difference grows to ~2e-3 of |b|, as expected."""
    rel = _casacore_vs_ours(layout, ecef, epoch, ra_deg, dec_deg)
    assert np.all(rel < 2e-4), rel


def test_casacore_comparison_is_sensitive(layout, ecef):
    """The 2e-4 tolerance is meaningful: 1 minute of hour angle (4.4e-3 rad) breaks it."""
    rel = _casacore_vs_ours(layout, ecef, "2000/01/01/12:00:00", 0.0, -45.0,
                            ha_offset_rad=60.0 * K.EARTH_ROTATION_RATE)
    assert np.max(rel) > 1e-3


# --------------------------------------------------------------------------- radiometer


class TestRadiometer:
    HAND = 2 * 1.380649e-23 / (0.98 * 10.1) / 1e-26 / math.sqrt(2 * 300 * 420e6)

    def test_reference_sigma_hand_calculation(self):
        assert K.REFERENCE_SIGMA_VIS_JY == pytest.approx(self.HAND, rel=1e-14)
        assert K.REFERENCE_SIGMA_VIS_JY == pytest.approx(5.557e-4, rel=1e-3)

    def test_reference_model_every_baseline(self, layout, full_inst):
        sefd = sefd_jy(layout.diameter_m, model="reference")
        assert sefd.shape == (197,)
        np.testing.assert_allclose(sefd, 2 * 1.380649e-23 / 10.1 / 1e-26, rtol=1e-14)
        a1, a2 = layout.baseline_indices()
        sig = baseline_sigma_jy(sefd, a1, a2, integration_s=300.0, bandwidth_hz=420e6)
        np.testing.assert_allclose(sig, self.HAND, rtol=1e-13)
        np.testing.assert_allclose(full_inst.sigma_baseline, self.HAND, rtol=1e-13)
        assert full_inst.sigma_rows().shape == (K.N_VISIBILITIES_AA4,)

    def test_channel_width_sets_noise(self):
        inst = instrument(TelescopeConfig(n_channels=4, duration_h=1.0, integration_s=600.0,
                                          hour_angle_start_h=-0.5))
        # channel width 105 MHz and tau = 600 s: sqrt(4 / 2) x the reference sigma
        np.testing.assert_allclose(inst.sigma_baseline, self.HAND * math.sqrt(2.0), rtol=1e-13)
        np.testing.assert_allclose(inst.freq_hz, 1.4e9 + np.array([-1.5, -0.5, 0.5, 1.5]) * 105e6)

    def test_per_dish(self, layout):
        sefd = sefd_jy(layout.diameter_m, model="per_dish")
        k = 1.380649e-23
        ska = 2 * k * 20.0 / (0.88 * math.pi * 7.5**2) / 1e-26
        mk = 2 * k * 22.0 / (0.84 * math.pi * 6.75**2) / 1e-26
        np.testing.assert_allclose(sefd[:64], mk, rtol=1e-13)
        np.testing.assert_allclose(sefd[64:], ska, rtol=1e-13)
        a1, a2 = layout.baseline_indices()
        kw = dict(integration_s=300.0, bandwidth_hz=420e6)
        sig = baseline_sigma_jy(sefd, a1, a2, **kw)
        mm = (a1 < 64) & (a2 < 64)
        ss = (a1 >= 64) & (a2 >= 64)
        ms = (a1 < 64) & (a2 >= 64)
        assert sig[mm].min() > sig[ms].max() >= sig[ms].min() > sig[ss].max()
        # sigma_ij = sqrt(sigma_ii sigma_jj), with sigma_ii the single-dish value
        idx = np.arange(197)
        auto = baseline_sigma_jy(sefd, idx, idx, **kw)
        np.testing.assert_allclose(sig, np.sqrt(auto[a1] * auto[a2]), rtol=1e-13)
        np.testing.assert_allclose(auto, sefd / (0.98 * math.sqrt(2 * 300 * 420e6)), rtol=1e-13)

    def test_per_dish_instrument(self):
        inst = instrument(TelescopeConfig(radiometer="per_dish", duration_h=1.0,
                                          integration_s=600.0, hour_angle_start_h=-0.5))
        mm = (inst.ant1 < 64) & (inst.ant2 < 64)
        assert inst.sigma_baseline[mm].mean() > inst.sigma_baseline[~mm].mean()

    def test_unknown_model(self):
        with pytest.raises(ConfigError, match="radiometer"):
            sefd_jy(np.array([15.0]), model="perfect")
        with pytest.raises(ConfigError, match="telescope.radiometer"):
            TelescopeConfig(radiometer="perfect")
