"""The fast path's noise: tiles cut from large exact noise images vs the visibility path."""

import numpy as np
import pytest

from radioshear.constants import ARCSEC_TO_RAD
from radioshear.imaging import (
    NoiseTiler,
    PointingGridder,
    imaging_weights,
    noise_rms,
    psf_image,
    tile_correlation,
)
from radioshear.observation import draw_noise

PIX = 0.143 * ARCSEC_TO_RAD
LAGS = [(0, 1), (1, 0), (1, 1), (2, -3), (5, 0)]


@pytest.fixture(scope="module")
def setup(tiny_coverage):
    inst, cov = tiny_coverage
    sigma = inst.sigma_rows()
    w = imaging_weights(cov.uvw_m, inst.freq_hz, sigma, weighting="briggs", robust=-0.5,
                        n=64, pixel_scale_rad=PIX)
    # analytic covariance: the PSF made with weights w² σ², normalised by (Σw)²
    cov_img = psf_image(cov.uvw_m, inst.freq_hz, w**2 * sigma[:, None] ** 2, npix=256,
                        pixel_scale_rad=PIX, epsilon=1e-8)
    cov_img *= np.sum(w**2 * sigma[:, None] ** 2) / w.sum() ** 2
    return inst, cov, sigma, w, cov_img


def _lag_cov(tiles, dy, dx):
    n = tiles.shape[-1]
    a = tiles[:, max(0, -dy):n - max(0, dy), max(0, -dx):n - max(0, dx)]
    b = tiles[:, max(0, dy):n + min(0, dy), max(0, dx):n + min(0, dx)]
    return np.mean(a * b)


def _check(tiles, cov_img, rms, label):
    c0 = 128  # lag 0 of the 256² covariance image
    var = np.mean(tiles**2)
    # ~30 independent beams per 64² tile at this resolution: >1e4 effective samples
    assert var == pytest.approx(rms**2, rel=0.05), label
    assert cov_img[c0, c0] == pytest.approx(rms**2, rel=1e-6)
    for dy, dx in LAGS:
        expected = cov_img[c0 + dy, c0 + dx]
        got = _lag_cov(tiles, dy, dx)
        assert abs(got - expected) < 0.05 * rms**2, (label, dy, dx, got, expected)


def test_tiles_and_visibility_path_share_variance_and_correlation(setup):
    inst, cov, sigma, w, cov_img = setup
    rms = noise_rms(w, sigma)
    tiler = NoiseTiler(cov.uvw_m, inst.freq_hz, w, sigma, tile=64, pixel_scale_rad=PIX,
                       big=256, gap=0, epsilon=1e-6)
    tiles = tiler.tiles(np.random.default_rng(1), 96)  # 6 large images
    _check(tiles, cov_img, rms, "tiles")
    gr = PointingGridder(cov.uvw_m, inst.freq_hz, n=64, pixel_scale_rad=PIX, epsilon=1e-6)
    rng = np.random.default_rng(2)
    direct = np.stack([gr.image(draw_noise(rng, sigma, 1), w) / w.sum() for _ in range(48)])
    _check(direct, cov_img, rms, "visibility path")
    # and the two agree with each other within sampling error
    assert np.var(tiles) == pytest.approx(np.var(direct), rel=0.08)


def test_tiles_are_reproducible_and_fields_independent(setup):
    inst, cov, sigma, w, _ = setup
    tiler = NoiseTiler(cov.uvw_m, inst.freq_hz, w, sigma, tile=64, pixel_scale_rad=PIX,
                       big=256, gap=0)
    a = tiler.tiles(np.random.default_rng(5), 20)
    b = tiler.tiles(np.random.default_rng(5), 20)
    c = tiler.tiles(np.random.default_rng(6), 20)
    np.testing.assert_array_equal(a, b)
    assert np.abs(np.corrcoef(a.ravel(), c.ravel())[0, 1]) < 0.02
    assert tiler.tiles_per_image == 16


def test_tile_correlation_reports_sidelobe_level(setup):
    *_, cov_img = setup
    near = tile_correlation(cov_img, tile=16, pitch=16)  # touching tiles share neighbours
    far = tile_correlation(cov_img, tile=16, pitch=48)  # a 32-pixel guard gap
    assert near > 0.3  # adjacent pixels across the border are strongly correlated
    assert far < near / 3
