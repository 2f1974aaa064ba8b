"""FITS export: files, units, data, and a celestial WCS that follows conventions.py."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from astropy.io import fits
from astropy.wcs import WCS

from radioshear.config import ImagingConfig, SimulationConfig, TelescopeConfig
from radioshear.constants import ARCSEC_TO_RAD
from radioshear.errors import DataError, OutputError
from radioshear.io.fits import image_wcs, write_fits
from radioshear.simulate import simulate_source

N = 64
CFG = SimulationConfig(telescope=TelescopeConfig(duration_h=1.0, integration_s=600.0),
                       imaging=ImagingConfig(image_size=N))


@pytest.fixture(scope="module")
def obs():
    o, _ = simulate_source(0, 1, CFG, path="visibility", keep_visibilities=True)
    return o


@pytest.fixture()
def written(obs, tmp_path):
    return write_fits(tmp_path / "src0", obs)


def _direction_cosines(ra_deg, dec_deg, ra0, dec0):
    """(l, m) of (ra, dec) about the phase centre (ra0, dec0), radians in; l East."""
    ra, dec = np.deg2rad(ra_deg), np.deg2rad(dec_deg)
    da = ra - ra0
    l = np.cos(dec) * np.sin(da)
    m = np.sin(dec) * np.cos(dec0) - np.cos(dec) * np.sin(dec0) * np.cos(da)
    return l, m


def test_files_units_and_data(obs, written, tmp_path):
    assert [p.name for p in written] == ["src0-true.fits", "src0-dirty.fits", "src0-psf.fits"]
    expected = {"true": (obs.true_image, "JY/PIXEL"), "dirty": (obs.dirty, "JY/BEAM"),
                "psf": (obs.psf_n, "JY/BEAM")}
    for path in written:
        kind = path.stem.split("-")[-1]
        data, bunit = expected[kind]
        with fits.open(path) as hdul:
            hdr = hdul[0].header
            assert hdr["BUNIT"] == bunit
            assert hdr["NAXIS"] == 2 and hdr["NAXIS1"] == N and hdr["NAXIS2"] == N
            assert hdr["BITPIX"] == -64
            np.testing.assert_array_equal(hdul[0].data, data)  # [iy, ix] unchanged
            assert hdr["TELESCOP"] == "SKA-Mid"
            assert hdr["OBJECT"] == f"radioshear-{obs.source_id}"
            assert hdr["SRCID"] == obs.source_id
            assert hdr["ORIGIN"] == "radioshear"
            assert hdr["NOISERMS"] == pytest.approx(obs.noise_rms)
            assert hdr["RADESYS"] == "FK5" and hdr["EQUINOX"] == 2000.0
    with fits.open(written[2]) as hdul:
        psf = hdul[0].data
        assert psf[N // 2, N // 2] == pytest.approx(1.0) and psf.max() == pytest.approx(1.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in written)


def test_wcs_orientation(obs, written):
    hdr = fits.getheader(written[1])
    assert hdr["CTYPE1"] == "RA---SIN" and hdr["CTYPE2"] == "DEC--SIN"
    assert hdr["CRPIX1"] == hdr["CRPIX2"] == N / 2 + 1
    scale_deg = obs.pixel_scale_arcsec / 3600.0
    assert hdr["CDELT1"] == pytest.approx(-scale_deg) and hdr["CDELT2"] == pytest.approx(scale_deg)
    w = WCS(hdr)
    c = N // 2  # the phase centre, 0-based (x, y) = (c, c)
    ra0, dec0 = w.pixel_to_world_values(c, c)
    assert ra0 == pytest.approx(np.rad2deg(obs.ra_rad) % 360.0, abs=1e-10)
    assert dec0 == pytest.approx(np.rad2deg(obs.dec_rad), abs=1e-10)
    ra_right, dec_right = w.pixel_to_world_values(c + 5, c)  # larger x index: West
    ra_up, dec_up = w.pixel_to_world_values(c, c + 5)  # larger y index: North
    assert ((ra_right - ra0 + 180) % 360 - 180) < 0
    assert dec_up > dec0
    # exact SIN: pixel (x, y) offsets sit at l = -x θ, m = y θ (conventions.py)
    theta = obs.pixel_scale_arcsec * ARCSEC_TO_RAD
    rng = np.random.default_rng(0)
    dx, dy = rng.uniform(-c, c, size=(2, 50))
    ra, dec = w.pixel_to_world_values(c + dx, c + dy)
    l, m = _direction_cosines(ra, dec, obs.ra_rad, obs.dec_rad)
    np.testing.assert_allclose(l, -dx * theta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(m, dy * theta, rtol=0, atol=1e-12)


def test_point_source_lands_where_the_wcs_says(obs, tmp_path):
    """A source placed at (l, m) in the sky model is at that sky position per the WCS."""
    true = np.zeros((N, N))
    true[N // 2 + 3, N // 2 - 9] = 1.0  # 3 pixels North, 9 East
    path = write_fits(tmp_path / "pt", dataclasses.replace(obs, true_image=true))[0]
    w = WCS(fits.getheader(path))
    iy, ix = np.unravel_index(np.argmax(fits.getdata(path)), (N, N))
    ra, dec = w.pixel_to_world_values(ix, iy)
    l, m = _direction_cosines(ra, dec, obs.ra_rad, obs.dec_rad)
    theta = obs.pixel_scale_arcsec * ARCSEC_TO_RAD
    assert l == pytest.approx(9 * theta, abs=1e-12)  # East: l > 0, RA larger
    assert m == pytest.approx(3 * theta, abs=1e-12)


def test_without_true_image(obs, tmp_path):
    paths = write_fits(tmp_path / "x", dataclasses.replace(obs, true_image=None))
    assert [p.name for p in paths] == ["x-dirty.fits", "x-psf.fits"]


def test_overwrite(obs, written):
    prefix = written[0].parent / "src0"
    stamp = [p.stat().st_mtime_ns for p in written]
    with pytest.raises(OutputError, match="already exists") as err:
        write_fits(prefix, obs)
    assert "src0-true.fits" in str(err.value)
    assert [p.stat().st_mtime_ns for p in written] == stamp
    other = dataclasses.replace(obs, dirty=obs.dirty * 2)
    assert write_fits(prefix, other, overwrite=True) == written
    np.testing.assert_array_equal(fits.getdata(written[1]), obs.dirty * 2)
    assert sorted(p.name for p in prefix.parent.iterdir()) == sorted(p.name for p in written)


def test_missing_directory(obs, tmp_path):
    with pytest.raises(OutputError, match="does not exist"):
        write_fits(tmp_path / "no" / "x", obs)


def test_bad_shapes(obs, tmp_path):
    with pytest.raises(DataError, match="2N, 2N"):
        write_fits(tmp_path / "x", dataclasses.replace(obs, psf=obs.psf_n))


def test_image_wcs_wraps_ra():
    w = image_wcs(32, 0.5, -0.1, 0.2)
    assert w.wcs.crval[0] == pytest.approx(360.0 - np.rad2deg(0.1))
    assert list(w.wcs.crpix) == [17.0, 17.0]
