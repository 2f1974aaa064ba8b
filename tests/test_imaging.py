"""Imaging and prediction: analytic cases, adjointness, brute-force DFT, weights, fast path."""

import numpy as np
import pytest

from radioshear.constants import ARCSEC_TO_RAD, SPEED_OF_LIGHT
from radioshear.errors import DataError
from radioshear.imaging import (
    PointingGridder,
    PointingImager,
    PSFConvolver,
    PSFOperator,
    grid_image,
    image_visibilities,
    imaging_weights,
    noise_rms,
    psf_image,
)
from radioshear.observation import Visibilities, predict_exponential, predict_image

PIX = 0.143 * ARCSEC_TO_RAD


def _dft_predict(image, uvw_lambda):
    """Brute force V = Σ I exp(-2πi(u l + v m)), l = -x θ, m = y θ."""
    n = image.shape[0]
    iy, ix = np.nonzero(image)
    l = -(ix - n // 2) * PIX
    m = (iy - n // 2) * PIX
    phase = uvw_lambda[:, 0:1] * l[None] + uvw_lambda[:, 1:2] * m[None]
    return (image[iy, ix][None] * np.exp(-2j * np.pi * phase)).sum(axis=1)


def _dft_image(vis, weights, uvw_lambda, n):
    """Brute force Re Σ w V exp(+2πi(u l + v m)) on the n×n grid, [iy, ix]."""
    y, x = np.mgrid[0:n, 0:n]
    l = (-(x - n // 2) * PIX).ravel()
    m = ((y - n // 2) * PIX).ravel()
    phase = np.outer(uvw_lambda[:, 0], l) + np.outer(uvw_lambda[:, 1], m)
    return ((weights * vis)[:, None] * np.exp(2j * np.pi * phase)).real.sum(0).reshape(n, n)


@pytest.fixture(scope="module")
def subset(tiny_coverage):
    inst, cov = tiny_coverage
    rows = np.random.default_rng(7).choice(cov.nrow, 400, replace=False)
    uvw = cov.uvw_m[rows]
    return uvw, inst.freq_hz, uvw * inst.freq_hz[0] / SPEED_OF_LIGHT


# --- analytic ----------------------------------------------------------------------------
def test_point_source_at_phase_centre_has_constant_visibility(tiny_coverage):
    inst, cov = tiny_coverage
    img = np.zeros((64, 64))
    img[32, 32] = 1e-4
    vis = predict_image(img, cov.uvw_m, inst.freq_hz, pixel_scale_rad=PIX, epsilon=1e-7)
    assert vis.shape == (cov.nrow, 1)
    np.testing.assert_allclose(vis, 1e-4, rtol=0, atol=1e-4 * 1e-6)


def test_exponential_at_zero_spacing_is_flux_and_decreases():
    uvw = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0], [1000.0, 0.0, 0.0]])
    v = predict_exponential(uvw, np.array([1.4e9]), flux_jy=2e-4, scale_arcsec=0.4)[:, 0]
    assert v[0] == pytest.approx(2e-4)
    assert v[0] > abs(v[1]) > abs(v[2])


def test_snr_identity_matches_direct_sum(tiny_cfg):
    """Parseval-type identity: Σ|V|²/σ² = Σ_Δ A(Δ) Q(Δ) (fast path) equals the direct sum."""
    from radioshear.simulate import simulate_source

    _, fast = simulate_source(3, 9, tiny_cfg, path="fast")
    _, vis = simulate_source(3, 9, tiny_cfg, path="visibility")
    assert fast["snr"] == pytest.approx(vis["snr"], rel=1e-7)


# --- cross-checks against brute force ----------------------------------------------------
def test_predict_matches_brute_force_dft(subset, rng):
    uvw, freq, uvl = subset
    img = np.zeros((64, 64))
    for _ in range(5):
        img[rng.integers(0, 64), rng.integers(0, 64)] = rng.uniform(1e-5, 1e-4)
    got = predict_image(img, uvw, freq, pixel_scale_rad=PIX, epsilon=1e-9)[:, 0]
    np.testing.assert_allclose(got, _dft_predict(img, uvl), rtol=0, atol=1e-9 * img.sum())
    gr = PointingGridder(uvw, freq, n=64, pixel_scale_rad=PIX, epsilon=1e-9)
    np.testing.assert_allclose(gr.predict(img)[:, 0], _dft_predict(img, uvl), rtol=0,
                               atol=1e-9 * img.sum())


def test_dirty_image_matches_brute_force_dft(subset, rng):
    uvw, freq, uvl = subset
    vis = rng.standard_normal(len(uvw)) + 1j * rng.standard_normal(len(uvw))
    w = rng.uniform(0.5, 2.0, len(uvw))
    ref = _dft_image(vis, w, uvl, 64)
    got = grid_image(vis[:, None], uvw, freq, w[:, None], npix=64, pixel_scale_rad=PIX,
                     epsilon=1e-9)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-8 * np.abs(ref).max())
    gr = PointingGridder(uvw, freq, n=64, pixel_scale_rad=PIX, epsilon=1e-9)
    np.testing.assert_allclose(gr.image(vis[:, None], w[:, None]), ref, rtol=0,
                               atol=1e-8 * np.abs(ref).max())


def test_psf_pair_matches_wgridder(tiny_coverage, rng):
    inst, cov = tiny_coverage
    wa = rng.uniform(0.5, 2.0, (cov.nrow, 1))
    wb = rng.uniform(0.5, 2.0, (cov.nrow, 1))
    gr = PointingGridder(cov.uvw_m, inst.freq_hz, n=64, pixel_scale_rad=PIX, epsilon=1e-8)
    pa, pb = gr.psf_pair(wa, wb)
    ra = psf_image(cov.uvw_m, inst.freq_hz, wa, npix=128, pixel_scale_rad=PIX, epsilon=1e-8)
    rb = psf_image(cov.uvw_m, inst.freq_hz, wb, npix=128, pixel_scale_rad=PIX, epsilon=1e-8)
    np.testing.assert_allclose(pa / wa.sum(), ra, atol=1e-7)
    np.testing.assert_allclose(pb / wb.sum(), rb, atol=1e-7)
    assert ra[64, 64] == pytest.approx(1.0, abs=1e-7) and ra.max() == pytest.approx(1.0, 1e-7)


def test_exponential_analytic_matches_galsim_image(tiny_coverage):
    """The analytic disc equals ducc0's prediction of GalSim's pixelised image × pixel sinc."""
    import galsim

    from radioshear.conventions import to_ducc  # noqa: F401 - documents the axis handling

    inst, cov = tiny_coverage
    uvl = cov.uvw_m[:, :2] * inst.freq_hz[0] / SPEED_OF_LIGHT
    keep = np.hypot(uvl[:, 0], uvl[:, 1]) < 2.0e5  # where the disc has signal
    uvw = cov.uvw_m[keep]
    alpha, g1, g2, flux = 0.35, 0.25, -0.15, 1e-4
    im = galsim.ImageD(128, 128, scale=0.143)
    prof = galsim.Exponential(scale_radius=alpha, flux=flux).shear(g1=g1, g2=g2)
    prof.drawImage(image=im, center=im.center, method="auto")
    num = predict_image(im.array, uvw, inst.freq_hz, pixel_scale_rad=PIX, epsilon=1e-9)[:, 0]
    ana = predict_exponential(uvw, inst.freq_hz, flux_jy=flux, scale_arcsec=alpha, g1=g1,
                              g2=g2)[:, 0]
    u, v = uvl[keep, 0], uvl[keep, 1]
    ana *= np.sinc(u * PIX) * np.sinc(v * PIX)  # GalSim's "auto" integrates over pixels
    assert np.abs(num - ana).max() < 2e-3 * flux
    # a wrong sign convention for g2 would fail this by far
    ana_wrong = predict_exponential(uvw, inst.freq_hz, flux_jy=flux, scale_arcsec=alpha,
                                    g1=g1, g2=-g2)[:, 0] * np.sinc(u * PIX) * np.sinc(v * PIX)
    assert np.abs(num - ana_wrong).max() > 2e-2 * flux


# --- properties --------------------------------------------------------------------------
def test_predict_and_image_are_adjoint(tiny_coverage, rng):
    inst, cov = tiny_coverage
    model = rng.standard_normal((64, 64))
    vis = rng.standard_normal((cov.nrow, 1)) + 1j * rng.standard_normal((cov.nrow, 1))
    w = rng.uniform(0.5, 2.0, (cov.nrow, 1))
    pv = predict_image(model, cov.uvw_m, inst.freq_hz, pixel_scale_rad=PIX, epsilon=1e-10)
    lhs = np.sum(w * (vis * np.conj(pv)).real)
    rhs = np.sum(model * grid_image(vis, cov.uvw_m, inst.freq_hz, w, npix=64,
                                    pixel_scale_rad=PIX, epsilon=1e-10))
    assert lhs == pytest.approx(rhs, rel=1e-8)


def test_briggs_limits(tiny_coverage):
    inst, cov = tiny_coverage
    sigma = np.full(cov.nrow, 5e-4)
    args = dict(n=64, pixel_scale_rad=PIX)
    nat = imaging_weights(cov.uvw_m, inst.freq_hz, sigma, weighting="natural", robust=0, **args)
    uni = imaging_weights(cov.uvw_m, inst.freq_hz, sigma, weighting="uniform", robust=0, **args)
    plus2 = imaging_weights(cov.uvw_m, inst.freq_hz, sigma, weighting="briggs", robust=2, **args)
    minus2 = imaging_weights(cov.uvw_m, inst.freq_hz, sigma, weighting="briggs", robust=-2,
                             **args)

    def psf(w):
        return psf_image(cov.uvw_m, inst.freq_hz, w, npix=64, pixel_scale_rad=PIX,
                         epsilon=1e-7)

    def rel(a, b):
        return np.abs(psf(a) - psf(b)).max()

    # the PSFs (what weighting is for) agree to a few per cent of the peak at the limits
    assert rel(plus2, nat) < 0.01
    assert rel(minus2, uni) < 0.03
    assert rel(minus2, nat) > 0.2  # and the two limits are really different
    assert rel(plus2, uni) > 0.2


def test_briggs_formula_on_a_hand_case():
    """Three visibilities: two share a cell, one alone; f² from its definition."""
    pix = PIX
    du = 1.0 / (64 * pix)
    lam = SPEED_OF_LIGHT / 1.4e9
    uvw = np.array([[3 * du, 0, 0], [3 * du + 0.1 * du, 0, 0], [-10 * du, 5 * du, 0]]) * lam
    sigma = np.array([1.0, 1.0, 0.5])
    w = 1 / sigma**2
    wk = np.array([2.0, 2.0, 4.0])  # densities of the cells (mirror cells are distinct)
    r = 0.5
    f2 = (5 * 10**-r) ** 2 / ((2 * (2.0**2 + 4.0**2)) / (2 * w.sum()))
    got = imaging_weights(uvw, np.array([1.4e9]), sigma, weighting="briggs", robust=r, n=64,
                          pixel_scale_rad=pix)[:, 0]
    np.testing.assert_allclose(got, w / (1 + wk * f2), rtol=1e-12)


def test_psf_is_even_with_unit_peak(tiny_coverage):
    inst, cov = tiny_coverage
    w = imaging_weights(cov.uvw_m, inst.freq_hz, np.full(cov.nrow, 5e-4), weighting="briggs",
                        robust=-0.5, n=64, pixel_scale_rad=PIX)
    psf = psf_image(cov.uvw_m, inst.freq_hz, w, npix=128, pixel_scale_rad=PIX, epsilon=1e-8)
    assert np.unravel_index(psf.argmax(), psf.shape) == (64, 64)
    inner = psf[1:, 1:]  # lags -63..63: point-reflect about [63, 63] of the inner block
    np.testing.assert_allclose(inner, inner[::-1, ::-1], atol=1e-7)


# --- fast path ---------------------------------------------------------------------------
def test_fast_path_equals_visibility_path(tiny_cfg):
    from radioshear.simulate import simulate_source

    fast, _ = simulate_source(1, 5, tiny_cfg, path="fast")
    slow, _ = simulate_source(1, 5, tiny_cfg, path="visibility")
    peak = np.abs(slow.dirty).max()
    assert np.abs(fast.dirty - slow.dirty).max() < 1e-8 * peak
    np.testing.assert_array_equal(fast.psf, slow.psf)


def test_psf_convolver_equals_gridding_of_predicted_visibilities(tiny_coverage, rng):
    inst, cov = tiny_coverage
    w = rng.uniform(0.5, 2.0, (cov.nrow, 1))
    model = np.zeros((64, 64))
    model[20:40, 25:45] = rng.uniform(0, 1e-5, (20, 20))
    psf2 = psf_image(cov.uvw_m, inst.freq_hz, w, npix=128, pixel_scale_rad=PIX, epsilon=1e-9)
    fast = PSFConvolver(psf2)(model)
    vis = predict_image(model, cov.uvw_m, inst.freq_hz, pixel_scale_rad=PIX, epsilon=1e-9)
    slow = grid_image(vis, cov.uvw_m, inst.freq_hz, w, npix=64, pixel_scale_rad=PIX,
                      epsilon=1e-9) / w.sum()
    assert np.abs(fast - slow).max() < 1e-8 * np.abs(slow).max()


def test_noise_rms_formula_matches_empirical(tiny_cfg, tiny_coverage):
    """The analytic RMS sqrt(Σw²σ²)/Σw against many pure-noise dirty images."""
    from radioshear.observation import draw_noise

    inst, cov = tiny_coverage
    sigma = inst.sigma_rows()
    w = imaging_weights(cov.uvw_m, inst.freq_hz, sigma, weighting="briggs", robust=-0.5,
                        n=64, pixel_scale_rad=PIX)
    gr = PointingGridder(cov.uvw_m, inst.freq_hz, n=64, pixel_scale_rad=PIX, epsilon=1e-6)
    rng = np.random.default_rng(3)
    pix_values = [gr.image(draw_noise(rng, sigma, 1), w)[32, 32] / w.sum() for _ in range(400)]
    expected = noise_rms(w, sigma)
    # sample std of 400 Gaussians: relative error ~ 1/sqrt(800) = 3.5 %; allow 4 sigma
    assert np.std(pix_values) == pytest.approx(expected, rel=0.15)


def test_reference_noise_level_is_071_microjansky():
    """Full reference set-up (1,853,376 visibilities, R = -0.5): pixel RMS ≈ 0.71 µJy."""
    from radioshear.config import SimulationConfig
    from radioshear.constants import REFERENCE_PIXEL_NOISE_JY
    from radioshear.simulate import observe

    cfg = SimulationConfig()
    obs, snr = observe(np.zeros((128, 128)), dec_rad=np.deg2rad(-30.0), tel=cfg.telescope,
                       img=cfg.imaging, noise_rng=np.random.default_rng(2026))
    assert snr == 0.0
    measured = obs.dirty.std()
    assert measured == pytest.approx(REFERENCE_PIXEL_NOISE_JY, rel=0.15)
    # ~3000 independent beams in a 128² image: the empirical RMS is within ~3 % of exact
    assert measured == pytest.approx(obs.noise_rms, rel=0.06)
    assert obs.noise_rms == pytest.approx(0.6995e-6, rel=0.005)  # δ = -30°, docs/simulator.md


# --- the one PSF operator and the one imaging step ---------------------------------------
def test_psf_operator_is_adjoint_and_symmetric(tiny_coverage, rng):
    """<A x, y> = <x, Aᵀ y> to float precision (deepinv's adjointness test), on a PSF that
    is not even (a random one) and on a real, even PSF (A = Aᵀ)."""
    x, y = rng.standard_normal((2, 3, 64, 64))
    op = PSFOperator(rng.standard_normal((128, 128)))
    lhs, rhs = np.sum(op.A(x) * y), np.sum(x * op.A_adjoint(y))
    assert lhs == pytest.approx(rhs, rel=1e-12)
    inst, cov = tiny_coverage
    w = rng.uniform(0.5, 2.0, (cov.nrow, 1))
    even = PointingGridder(cov.uvw_m, inst.freq_hz, n=64, pixel_scale_rad=PIX,
                           epsilon=1e-9).psf_pair(w, w)[0] / w.sum()
    op = PSFOperator(even)
    np.testing.assert_allclose(op.A_adjoint(y[0]), op.A(y[0]), atol=1e-13)
    assert np.sum(op.A(x[0]) * y[0]) == pytest.approx(np.sum(x[0] * op.A_adjoint(y[0])),
                                                      rel=1e-12)
    assert PSFConvolver is PSFOperator
    with pytest.raises(DataError, match="2N"):
        PSFOperator(np.ones((66, 66)))
    with pytest.raises(DataError, match="image must be"):
        op.A(np.ones((32, 32)))


def test_torch_psf_operator_is_the_same_operator(rng):
    """The torch backend (HQS) runs the same definition: equal to numpy, and adjoint."""
    torch = pytest.importorskip("torch")
    from radioshear.learn.hqs import psf_transfer

    psf = rng.standard_normal((2, 64, 64))
    x, y = rng.standard_normal((2, 2, 64, 64))
    for size in (32, 64):  # linear (2N PSF) and circular (N PSF)
        np_op = PSFOperator(psf, image_size=size)
        t_op = PSFOperator(torch.tensor(psf), image_size=size, backend="torch")
        xs, ys = x[..., :size, :size], y[..., :size, :size]
        np.testing.assert_allclose(t_op.A(torch.tensor(xs)).numpy(), np_op.A(xs), atol=1e-12)
        at = t_op.A_adjoint(torch.tensor(ys)).numpy()
        np.testing.assert_allclose(at, np_op.A_adjoint(ys), atol=1e-12)
        lhs = float((t_op.A(torch.tensor(xs)) * torch.tensor(ys)).sum())
        assert lhs == pytest.approx(float(np.sum(xs * at)), rel=1e-12)
    np.testing.assert_array_equal(psf_transfer(torch.tensor(psf)).numpy(),
                                  PSFOperator(torch.tensor(psf), image_size=64,
                                              backend="torch").transfer.numpy())


def test_pointing_gridder_predict_and_image_are_adjoint(tiny_coverage, rng):
    """<W P x, v> = <x, Re Pᴴ W v>: PointingGridder.predict against .image (as for the
    wgridder functions above)."""
    inst, cov = tiny_coverage
    model = rng.standard_normal((64, 64))
    vis = rng.standard_normal((cov.nrow, 1)) + 1j * rng.standard_normal((cov.nrow, 1))
    w = rng.uniform(0.5, 2.0, (cov.nrow, 1))
    gr = PointingGridder(cov.uvw_m, inst.freq_hz, n=64, pixel_scale_rad=PIX, epsilon=1e-10)
    lhs = np.sum(w * (vis * np.conj(gr.predict(model))).real)
    rhs = np.sum(model * gr.image(vis, w))
    assert lhs == pytest.approx(rhs, rel=1e-8)


def test_snr_lag_sum_and_parseval_agree(tiny_cfg, rng):
    from radioshear.simulate import Pointing

    p = Pointing(tiny_cfg.telescope, tiny_cfg.imaging, dec_rad=np.deg2rad(-40.0))
    model = np.zeros((64, 64))
    model[28:36, 30:38] = rng.uniform(0, 1e-5, (8, 8))
    dirty, snr = p.imager.operator.A_and_snr(model)
    np.testing.assert_array_equal(dirty, p.imager.operator.A(model))
    assert p.imager.operator.snr(model) == pytest.approx(snr, rel=1e-12)
    mv = p.imager.predict(model)
    direct = np.sqrt(np.sum(np.abs(mv) ** 2 / p.sigma[:, None] ** 2))
    assert snr == pytest.approx(direct, rel=1e-7)


@pytest.mark.parametrize("wgridding", [False, True])
def test_image_visibilities_is_the_one_imaging_step(tiny_cfg, tiny_coverage, rng, wgridding):
    """image_visibilities = weights + dirty/Σw + PSF/Σw + sqrt(Σw²σ²)/Σw, flags weight 0."""
    import dataclasses

    inst, cov = tiny_coverage
    img = dataclasses.replace(tiny_cfg.imaging, wgridding=wgridding)
    sigma = inst.sigma_rows()
    vis = rng.standard_normal((cov.nrow, 1)) + 1j * rng.standard_normal((cov.nrow, 1))
    rec = Visibilities(uvw_m=cov.uvw_m, freq_hz=inst.freq_hz, vis=vis, sigma=sigma,
                       ant1=cov.ant1, ant2=cov.ant2, time_s=cov.time_s)
    out = image_visibilities(rec, img)
    w = imaging_weights(cov.uvw_m, inst.freq_hz, sigma, weighting=img.weighting,
                        robust=img.robust, n=64, pixel_scale_rad=img.pixel_scale_rad)
    np.testing.assert_array_equal(out.weights, w)
    assert out.wsum == pytest.approx(w.sum(), rel=1e-15)
    assert out.noise_rms == noise_rms(w, sigma)
    grid = dict(pixel_scale_rad=img.pixel_scale_rad, epsilon=img.epsilon, wgridding=wgridding)
    ref = grid_image(vis, cov.uvw_m, inst.freq_hz, w, npix=64, **grid) / w.sum()
    np.testing.assert_allclose(out.dirty, ref, atol=1e-6 * np.abs(ref).max())
    psf = psf_image(cov.uvw_m, inst.freq_hz, w, npix=128, **grid)
    np.testing.assert_allclose(out.psf, psf, atol=1e-6)
    assert (out.lag_natural is None) == wgridding
    obs = out.observation(visibilities=rec, source_id=4, dec_rad=-0.5)
    assert obs.visibilities.weight is out.weights and obs.source_id == 4
    assert obs.noise_rms == out.noise_rms and obs.psf is out.psf
    # flagged visibilities get weight 0 and no noise; the imager images more data
    flag = np.zeros((cov.nrow, 1), bool)
    flag[:5] = True
    fl = image_visibilities(dataclasses.replace(rec, flag=flag), img)
    assert np.all(fl.weights[:5] == 0) and np.all(fl.weights[5:] > 0)
    np.testing.assert_array_equal(fl.imager.dirty(vis), fl.dirty)
    with pytest.raises(DataError, match="weight 0"):
        PointingImager(cov.uvw_m, inst.freq_hz, sigma, img,
                       flag=np.ones((cov.nrow, 1), bool))
