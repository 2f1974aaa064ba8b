"""Measurement Set export/import: round trip, contents, geometry, errors, and WSClean."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess

import numpy as np
import pytest

ct = pytest.importorskip("casacore.tables")

from radioshear.config import ImagingConfig, SimulationConfig, TelescopeConfig  # noqa: E402
from radioshear.constants import EARTH_ROTATION_RATE, SPEED_OF_LIGHT  # noqa: E402
from radioshear.errors import DataError, MeasurementSetError  # noqa: E402
from radioshear.imaging import PointingGridder, image_visibilities, imaging_weights  # noqa: E402
from radioshear.io import ms as msio  # noqa: E402
from radioshear.io.fits import write_fits  # noqa: E402
from radioshear.io.ms import (  # noqa: E402
    MeasurementSetVisibilities,
    read_ms,
    read_ms_observation,
    track_middle_mjd_s,
    write_ms,
)
from radioshear.io.ms import epoch as ms_epoch  # noqa: E402
from radioshear.io.ms import read as ms_read  # noqa: E402
from radioshear.io.ms import write as ms_write  # noqa: E402
from radioshear.simulate import observe, simulate_source  # noqa: E402
from radioshear.telescope import instrument, load_layout  # noqa: E402

N = 64
TEL = TelescopeConfig(duration_h=1.0, integration_s=600.0)  # default track: HA -4 h .. -3 h
CFG = SimulationConfig(telescope=TEL, imaging=ImagingConfig(image_size=N))


@pytest.fixture(scope="module")
def sim():
    obs, _ = simulate_source(0, 1, CFG, path="visibility", keep_visibilities=True)
    return obs


@pytest.fixture(scope="module")
def ms_path(sim, tmp_path_factory):
    return write_ms(tmp_path_factory.mktemp("ms") / "src0.ms", sim, telescope=TEL)


@pytest.fixture()
def ms_copy(ms_path, tmp_path):
    dst = tmp_path / "copy.ms"
    shutil.copytree(ms_path, dst)
    return dst


def _rel_max(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


# -- round trip -------------------------------------------------------------------------

def test_round_trip(sim, ms_path):
    back = read_ms_observation(ms_path, imaging=CFG.imaging, source_id=sim.source_id)
    v, w = sim.visibilities, back.visibilities
    np.testing.assert_array_equal(w.uvw_m, v.uvw_m)
    np.testing.assert_array_equal(w.freq_hz, v.freq_hz)
    np.testing.assert_array_equal(w.ant1, v.ant1)
    np.testing.assert_array_equal(w.ant2, v.ant2)
    assert w.vis.shape == v.vis.shape
    assert _rel_max(w.vis, v.vis) < 1e-6  # DATA is complex64
    assert w.sigma.shape == v.sigma.shape
    np.testing.assert_allclose(w.sigma, v.sigma, rtol=1e-6)  # SIGMA is float32
    np.testing.assert_allclose(w.time_s, v.time_s, rtol=0, atol=1e-5)
    np.testing.assert_allclose(w.weight, v.weight, rtol=1e-6)
    assert w.model is None
    assert back.source_id == sim.source_id
    assert back.ra_rad == pytest.approx(sim.ra_rad % (2 * np.pi), abs=1e-12)
    # read_ms gives the visibilities only; imaging them is one call, the same image
    raw = read_ms(ms_path)
    assert isinstance(raw, MeasurementSetVisibilities) and raw.visibilities.weight is None
    assert raw.visibilities.flag.shape == raw.visibilities.vis.shape
    assert not raw.visibilities.flag.any() and raw.field_id == 0 and raw.ra_rad == back.ra_rad
    imaged = image_visibilities(raw.visibilities, CFG.imaging)
    np.testing.assert_array_equal(imaged.dirty, back.dirty)
    np.testing.assert_array_equal(imaged.psf, back.psf)
    assert imaged.noise_rms == back.noise_rms
    np.testing.assert_array_equal(imaged.weights, back.visibilities.weight)
    assert back.dec_rad == pytest.approx(sim.dec_rad, abs=1e-12)
    assert back.pixel_scale_arcsec == sim.pixel_scale_arcsec
    assert back.true_image is None
    assert back.dirty.shape == (N, N) and back.psf.shape == (2 * N, 2 * N)
    assert _rel_max(back.dirty, sim.dirty) < 1e-6
    assert _rel_max(back.psf, sim.psf) < 1e-6
    assert back.psf[N, N] == pytest.approx(1.0, abs=1e-9)
    assert back.noise_rms == pytest.approx(sim.noise_rms, rel=1e-6)


def test_contents(sim, ms_path):
    v = sim.visibilities
    layout = load_layout(TEL.layout)
    with ct.table(str(ms_path), ack=False) as t:
        assert t.nrows() == v.nrow
        np.testing.assert_allclose(t.getcol("DATA")[:, :, 0], np.conj(v.vis), rtol=1e-6,
                                   atol=1e-6 * np.abs(v.vis).max())
        sigma = t.getcol("SIGMA")[:, 0]
        np.testing.assert_allclose(sigma, v.sigma, rtol=1e-6)
        np.testing.assert_allclose(t.getcol("WEIGHT")[:, 0], 1 / v.sigma**2, rtol=1e-6)
        np.testing.assert_allclose(t.getcol("WEIGHT_SPECTRUM")[:, 0, 0], 1 / v.sigma**2,
                                   rtol=1e-6)
        assert not t.getcol("FLAG").any() and not t.getcol("FLAG_ROW").any()
        time, interval = t.getcol("TIME"), t.getcol("INTERVAL")
        np.testing.assert_array_equal(t.getcol("TIME_CENTROID"), time)
        assert np.all(interval == TEL.integration_s)
        assert np.all(t.getcol("EXPOSURE") == TEL.integration_s)
        mid = 0.5 * ((time - interval / 2).min() + (time + interval / 2).max())
        assert mid == pytest.approx(track_middle_mjd_s(sim.ra_rad, sim.dec_rad, TEL), abs=1e-6)
    with ct.table(f"{ms_path}::ANTENNA", ack=False) as t:
        assert t.nrows() == layout.n_dishes
        np.testing.assert_allclose(t.getcol("POSITION"), layout.itrf_m(), atol=1e-6)
        assert list(t.getcol("NAME")) == list(layout.names)
        np.testing.assert_array_equal(t.getcol("DISH_DIAMETER"), layout.diameter_m)
    with ct.table(f"{ms_path}::FIELD", ack=False) as t:
        np.testing.assert_allclose(t.getcol("PHASE_DIR")[0, 0],
                                   [sim.ra_rad % (2 * np.pi), sim.dec_rad], atol=1e-15)
        assert t.getcolkeyword("PHASE_DIR", "MEASINFO")["Ref"] == "J2000"
    with ct.table(f"{ms_path}::POLARIZATION", ack=False) as t:
        assert list(t.getcol("CORR_TYPE")[0]) == [1]  # Stokes I
    with ct.table(f"{ms_path}::SPECTRAL_WINDOW", ack=False) as t:
        np.testing.assert_array_equal(t.getcol("CHAN_FREQ")[0], v.freq_hz)
        np.testing.assert_array_equal(t.getcol("CHAN_WIDTH")[0], [TEL.channel_width_hz])
        assert t.getcol("NUM_CHAN")[0] == len(v.freq_hz)
    with ct.table(f"{ms_path}::OBSERVATION", ack=False) as t:
        assert t.getcol("TELESCOPE_NAME")[0] == msio.TELESCOPE_NAME


def test_track_middle_is_the_simulated_hour_angle():
    import astropy.units as u
    from astropy.time import Time

    ha_mid = (TEL.hour_angle_start_h + TEL.duration_h / 2) * 3600.0 * EARTH_ROTATION_RATE
    for ra, dec in ((0.3, -0.5), (5.9, 0.1)):
        mjd = track_middle_mjd_s(ra, dec, TEL) / 86400.0
        epoch = Time(msio.REFERENCE_EPOCH_UTC, scale="utc").mjd
        assert epoch - 1e-3 <= mjd < epoch + 1.0
        t = Time(mjd, format="mjd", scale="utc")
        lst = t.sidereal_time("apparent", longitude=load_layout(TEL.layout).lon_deg * u.deg)
        ra_app = ms_epoch._apparent_ra_rad(ra, dec, mjd)
        assert abs(ra_app - ra) < 1e-3  # tens of arcsec at the 2000 epoch
        d = (lst.to_value(u.rad) - ra_app - ha_mid + np.pi) % (2 * np.pi) - np.pi
        assert abs(d) < 1e-8


def test_uvw_agrees_with_casacore_geometry(sim, ms_path):
    """casacore recomputes UVW (and the hour angle) from ANTENNA, FIELD and TIME."""
    with ct.table(str(ms_path), ack=False) as t:
        try:
            q = ct.taql("select mscal.UVWJ2000() as U, mscal.HA() as H from $1", tables=[t])
            uvw, ha = q.getcol("U"), q.getcol("H")
        except RuntimeError as exc:  # no casacore measures data
            pytest.skip(f"casacore cannot compute UVW here: {exc}")
    v = sim.visibilities
    # same sign and size: r[ANTENNA2] - r[ANTENNA1]; the simulator ignores precession,
    # nutation and aberration (tens of arcsec at the 2000 epoch) in its uvw frame
    assert _rel_max(uvw, v.uvw_m) < 2e-4  # measured 8e-5
    ha_sim = np.repeat(instrument(TEL).ha_rad, len(instrument(TEL).ant1))
    assert np.max(np.abs((ha - ha_sim + np.pi) % (2 * np.pi) - np.pi)) < 1e-5  # ~1e-6 rad


# -- flags and other MSs ----------------------------------------------------------------

def test_flags_are_honoured(sim, ms_copy):
    nflag = 5000
    with ct.table(str(ms_copy), readonly=False, ack=False) as t:
        flag = t.getcol("FLAG")
        flag[:nflag] = True
        t.putcol("FLAG", flag)
        data = t.getcol("DATA")
        data[:nflag] = np.nan  # flagged garbage must not reach the image
        t.putcol("DATA", data)
    back = read_ms_observation(ms_copy, imaging=CFG.imaging)
    v = sim.visibilities
    keep = slice(nflag, None)
    assert back.visibilities.nrow == v.nrow - nflag  # fully flagged rows are dropped
    w = imaging_weights(v.uvw_m[keep], v.freq_hz, v.sigma[keep], weighting="briggs",
                        robust=CFG.imaging.robust, n=N, pixel_scale_rad=CFG.imaging.pixel_scale_rad)
    gr = PointingGridder(v.uvw_m[keep], v.freq_hz, n=N,
                         pixel_scale_rad=CFG.imaging.pixel_scale_rad, epsilon=CFG.imaging.epsilon)
    expected = gr.image(v.vis[keep], w) / w.sum()
    assert np.all(np.isfinite(back.dirty))
    assert _rel_max(back.dirty, expected) < 1e-6


def test_flag_row_and_invalid_sigma_drop_the_row(ms_copy):
    with ct.table(str(ms_copy), readonly=False, ack=False) as t:
        t.putcell("FLAG_ROW", 3, True)
        t.putcell("SIGMA_SPECTRUM", 7, np.zeros((1, 1), np.float32))  # invalid σ: flagged
    back = read_ms(ms_copy)
    assert back.visibilities.nrow == instrument(TEL).sigma_rows().size - 2


def test_stokes_i_from_linear_feeds():
    data = np.array([[[1 + 2j, 3 - 1j, 0, 5]]])  # XX, XY, YX, YY
    flag = np.zeros(data.shape, bool)
    flag[..., 3] = True
    sigma = np.full(data.shape, 2.0)
    vis, f, s = ms_read._stokes_i(data, flag, sigma, [9, 10, 11, 12], "x.ms")
    assert vis[0, 0] == pytest.approx(0.5 * (1 + 2j + 5))
    assert f[0, 0]  # flagged when either correlation is
    assert s[0, 0] == pytest.approx(np.sqrt(2.0))
    with pytest.raises(MeasurementSetError, match="Stokes I"):
        ms_read._stokes_i(data[..., :2], flag[..., :2], sigma[..., :2], [9, 10], "x.ms")


# -- errors -----------------------------------------------------------------------------

def test_missing_path(tmp_path):
    with pytest.raises(MeasurementSetError, match="no such Measurement Set") as err:
        read_ms(tmp_path / "nothere.ms")
    assert "nothere.ms" in str(err.value)


def test_not_an_ms(tmp_path):
    d = tmp_path / "plain"
    d.mkdir()
    (d / "notes.txt").write_text("hello")
    with pytest.raises(MeasurementSetError, match="not a Measurement Set"):
        read_ms(d)
    with pytest.raises(MeasurementSetError, match="not a Measurement Set"):
        read_ms(d / "notes.txt")


def test_missing_subtable(ms_copy):
    shutil.rmtree(ms_copy / "SPECTRAL_WINDOW")
    with pytest.raises(MeasurementSetError, match="SPECTRAL_WINDOW") as err:
        read_ms(ms_copy)
    assert str(ms_copy) in str(err.value)


def test_missing_column(ms_copy):
    with ct.table(str(ms_copy), readonly=False, ack=False) as t:
        t.removecols("DATA")
    with pytest.raises(MeasurementSetError, match="lacks column.*DATA"):
        read_ms(ms_copy)
    with pytest.raises(MeasurementSetError, match="CORRECTED_DATA"):
        read_ms(ms_copy, data_column="CORRECTED_DATA")


@pytest.mark.parametrize("what", ["table.f0", "table.dat"])
def test_truncated(ms_copy, what):
    f = ms_copy / what
    os.truncate(f, f.stat().st_size // 2)
    with pytest.raises(MeasurementSetError, match="copy.ms"):
        read_ms(ms_copy)


def test_zero_rows(tmp_path):
    ct.default_ms(str(tmp_path / "empty.ms"), ms_write._main_tabdesc(1, 1)).close()
    with pytest.raises(MeasurementSetError, match="no rows"):
        read_ms(tmp_path / "empty.ms")


def test_unknown_field(ms_path):
    with pytest.raises(MeasurementSetError, match="FIELD_ID == 3"):
        read_ms(ms_path, field_id=3)


def test_existing_path_without_overwrite(sim, ms_path, tmp_path):
    before = sorted(p.name for p in ms_path.iterdir())
    with pytest.raises(MeasurementSetError, match="already exists"):
        write_ms(ms_path, sim, telescope=TEL)
    assert sorted(p.name for p in ms_path.iterdir()) == before
    (tmp_path / "file.ms").write_text("x")
    with pytest.raises(MeasurementSetError, match="already exists"):
        write_ms(tmp_path / "file.ms", sim, telescope=TEL)


def test_overwrite_refuses_a_plain_directory(sim, tmp_path):
    d = tmp_path / "mydata"
    d.mkdir()
    (d / "precious.txt").write_text("keep me")
    with pytest.raises(MeasurementSetError, match="not a Measurement Set"):
        write_ms(d, sim, telescope=TEL, overwrite=True)
    assert (d / "precious.txt").read_text() == "keep me"


def test_overwrite(sim, ms_copy):
    write_ms(ms_copy, sim, telescope=TEL, overwrite=True)
    assert read_ms(ms_copy).visibilities.nrow == sim.visibilities.nrow
    assert [p.name for p in ms_copy.parent.iterdir()] == ["copy.ms"]


def test_failed_write_leaves_nothing(sim, tmp_path, monkeypatch):
    def boom(*args, **kwargs):
        raise RuntimeError("simulated casacore failure")

    monkeypatch.setattr(ms_write, "_put_subtables", boom)
    with pytest.raises(MeasurementSetError, match="simulated casacore failure"):
        write_ms(tmp_path / "bad.ms", sim, telescope=TEL)
    assert list(tmp_path.iterdir()) == []


def test_bad_input(sim, tmp_path):
    with pytest.raises(DataError, match="no visibilities"):
        write_ms(tmp_path / "a.ms", dataclasses.replace(sim, visibilities=None), telescope=TEL)
    with pytest.raises(DataError, match="channel"):
        write_ms(tmp_path / "a.ms", sim, telescope=dataclasses.replace(TEL, n_channels=2))
    with pytest.raises(MeasurementSetError, match="does not exist"):
        write_ms(tmp_path / "no" / "a.ms", sim, telescope=TEL)


# -- WSClean ----------------------------------------------------------------------------

WSCLEAN = shutil.which("wsclean")
OFFSET = (7, 4)  # the point source: 7 pixels North (+y), 4 West (+x) of the phase centre


@pytest.fixture(scope="module")
def point_ms(tmp_path_factory):
    true = np.zeros((N, N))
    true[N // 2 + OFFSET[0], N // 2 + OFFSET[1]] = 1e-3  # 1 mJy
    obs, _ = observe(true, dec_rad=np.deg2rad(-30.0), tel=TEL, img=CFG.imaging,
                     noise_rng=np.random.default_rng(3), path="visibility",
                     keep_visibilities=True, source_id=7, ra_rad=1.0)
    path = write_ms(tmp_path_factory.mktemp("point") / "point.ms", obs, telescope=TEL)
    return path, obs


def _wsclean(ms, out, *args):
    """Run WSClean 3.1 on ``ms``; return its dirty image and PSF as radioshear arrays."""
    from astropy.io import fits

    cmd = [WSCLEAN, "-quiet", "-size", str(N), str(N),
           "-scale", f"{CFG.imaging.pixel_scale_arcsec}asec", *args,
           "-weighting-rank-filter", "0", "-no-update-model-required", "-pol", "I",
           "-make-psf", "-use-wgridder", "-wgridder-accuracy", "1e-6", "-j", "2",
           "-temp-dir", str(out.parent), "-name", str(out), str(ms)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    with fits.open(f"{out}-dirty.fits") as d, fits.open(f"{out}-psf.fits") as p:
        # FITS (STOKES, FREQ, y, x) -> radioshear [iy, ix]: no flip, as conventions.py says
        return d[0].data[0, 0].astype(float), p[0].data[0, 0].astype(float), d[0].header


def _wsclean_briggs_weights(uvw_m, freq_hz, natural, *, width, pixel_scale_rad, robust):
    """WSClean 3.1's Briggs weights (ImageWeights): half-plane, floor()ed cells, padded grid."""
    lam = np.asarray(freq_hz)[None, :] / SPEED_OF_LIGHT
    u, v = uvw_m[:, 0:1] * lam, uvw_m[:, 1:2] * lam
    u, v = np.where(v < 0, -u, u), np.abs(v)
    x = np.floor(u * width * pixel_scale_rad + width // 2).astype(np.int64)
    y = np.floor(v * width * pixel_scale_rad).astype(np.int64)
    ok = (x >= 0) & (x < width) & (y < width // 2)
    idx = np.where(ok, x + y * width, 0)
    nat = np.broadcast_to(natural, idx.shape)
    grid = np.bincount(idx[ok], weights=nat[ok], minlength=width * width // 2)
    f2 = (5.0 * 10.0 ** -robust) ** 2 / (np.dot(grid, grid) / nat[ok].sum())
    return np.where(ok, nat / (1.0 + grid[idx] * f2), 0.0)


@pytest.mark.wsclean
@pytest.mark.skipif(WSCLEAN is None, reason="wsclean is not installed")
def test_wsclean_natural_matches_pixel_by_pixel(point_ms, tmp_path):
    path, _ = point_ms
    img = dataclasses.replace(CFG.imaging, weighting="natural")
    ours = read_ms_observation(path, imaging=img)
    dirty, psf, _ = _wsclean(path, tmp_path / "nat", "-weight", "natural")
    peak = ours.dirty.max()
    expected = (N // 2 + OFFSET[0], N // 2 + OFFSET[1])
    assert np.unravel_index(np.argmax(ours.dirty), ours.dirty.shape) == expected
    assert np.unravel_index(np.argmax(dirty), dirty.shape) == expected  # same orientation
    # measured 5.5e-5 and 5.0e-5: WSClean's single-precision w-gridder (its w-term is on;
    # ours is off, which alone accounts for 1.6e-5 here)
    assert np.max(np.abs(dirty - ours.dirty)) < 1.5e-4 * peak
    assert np.max(np.abs(psf - ours.psf_n)) < 1.5e-4


@pytest.mark.wsclean
@pytest.mark.skipif(WSCLEAN is None, reason="wsclean is not installed")
def test_wsclean_briggs(point_ms, tmp_path):
    """WSClean's Briggs image equals ours made with WSClean's weights; radioshear's own
    Briggs cells (rounded, N cells) differ from WSClean's (floored), which shows at a few
    per cent of the peak."""
    path, _ = point_ms
    img = CFG.imaging  # briggs -0.5
    ours = read_ms_observation(path, imaging=img)
    dirty, psf, header = _wsclean(path, tmp_path / "briggs", "-weight", "briggs",
                                  str(img.robust), "-padding", "1")
    v = ours.visibilities
    natural = 1.0 / v.sigma[:, None] ** 2
    w = _wsclean_briggs_weights(v.uvw_m, v.freq_hz, natural, width=N,
                                pixel_scale_rad=img.pixel_scale_rad, robust=img.robust)
    gr = PointingGridder(v.uvw_m, v.freq_hz, n=N, pixel_scale_rad=img.pixel_scale_rad,
                         epsilon=img.epsilon)
    same_weights = gr.image(v.vis, w) / w.sum()
    peak = same_weights.max()
    assert np.max(np.abs(dirty - same_weights)) < 1.5e-4 * peak  # measured 4.6e-5
    expected = (N // 2 + OFFSET[0], N // 2 + OFFSET[1])
    assert np.unravel_index(np.argmax(dirty), dirty.shape) == expected
    assert np.unravel_index(np.argmax(ours.dirty), ours.dirty.shape) == expected
    # radioshear's Briggs definition vs WSClean's: measured 8.7 % of the peak at most
    assert np.max(np.abs(dirty - ours.dirty)) < 0.15 * ours.dirty.max()
    assert dirty.max() == pytest.approx(ours.dirty.max(), rel=0.01)

    # WSClean's image WCS is the one write_fits writes
    (dirty_fits,) = [p for p in write_fits(tmp_path / "rs", ours) if "dirty" in p.name]
    from astropy.io import fits

    mine = fits.getheader(dirty_fits)
    for key in ("CTYPE1", "CTYPE2", "CUNIT1", "CUNIT2", "RADESYS"):
        if key in header:
            assert mine[key].strip() == header[key].strip(), key
    for key in ("CRPIX1", "CRPIX2", "CDELT1", "CDELT2", "CRVAL1", "CRVAL2", "EQUINOX"):
        assert mine[key] == pytest.approx(header[key], rel=1e-9, abs=1e-12), key
    assert mine["CDELT1"] < 0 < mine["CDELT2"]
