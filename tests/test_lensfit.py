"""lensfit: model and conventions, the reduced likelihood against brute force, the
marginals against fine-grid integration, recovery, flags, multi-source fields, MS input."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import quad

from radioshear.config import PopulationConfig
from radioshear.constants import ARCSEC_TO_RAD, SPEED_OF_LIGHT, UJY_TO_JY
from radioshear.conventions import chi_to_g
from radioshear.errors import ConfigError, Flag
from radioshear.methods import get_method
from radioshear.methods.lensfit import (
    DEFAULT_PARAMS,
    Cells,
    EllipticityPrior,
    LensFit,
    LensfitParams,
    SizePrior,
    fit_field,
    fit_ml,
    initial_guess,
    log_evidence,
    log_flux_marginal,
    log_likelihood_g,
    logsumexp,
    node_statistics,
    normal_equations,
    posterior,
    radec_to_lm,
    reduce_visibilities,
)
from radioshear.methods.lensfit.kernels import predict_rows
from radioshear.observation import Observation, Visibilities
from radioshear.observation.predict import predict_exponential, shear_matrix
from radioshear.population import priors as pop_priors
from radioshear.simulate import simulate_source
from radioshear.telescope import instrument

GAL = dict(flux_jy=1e-4, scale_arcsec=0.4, g1=0.2, g2=-0.1)


@pytest.fixture(scope="module")
def cov(tiny_coverage):
    inst, c = tiny_coverage
    return inst, c, inst.sigma_rows()


def _vis(cov, model, noise=0.0, seed=0):
    inst, c, sig = cov
    rng = np.random.default_rng(seed)
    data = model + noise * sig[:, None] * (rng.standard_normal(model.shape)
                                           + 1j * rng.standard_normal(model.shape))
    return Visibilities(uvw_m=c.uvw_m, freq_hz=inst.freq_hz, vis=data, sigma=sig,
                        weight=np.ones(model.shape), ant1=c.ant1, ant2=c.ant2,
                        time_s=c.time_s, model=None)


def _obs(vis, true_image=None):
    n = 64
    return Observation(source_id=0, dirty=np.zeros((n, n)), psf=np.ones((2 * n, 2 * n)),
                       pixel_scale_arcsec=0.143, ra_rad=0.0, dec_rad=-0.5, noise_rms=1e-6,
                       true_image=true_image, visibilities=vis)


def _raw_cells(vis) -> Cells:
    """Every raw sample its own cell: the full-visibility likelihood through the kernels."""
    f = vis.freq_hz[0] / SPEED_OF_LIGHT
    u, v = vis.uvw_m[:, 0] * f, vis.uvw_m[:, 1] * f
    z = np.zeros_like(u)
    return Cells(u=u, v=v, cuu=z, cuv=z, cvv=z, w=1 / vis.sigma**2, data=vis.vis[:, 0].copy(),
                 pw=np.ones_like(u), du=0.0, aptr=np.zeros(u.size + 1, np.int64),
                 au=np.zeros(0), av=np.zeros(0), apw=np.zeros(0), scatter=0.0, l0=0.0,
                 m0=0.0, n_used=u.size, n_flagged=0, n_nonfinite=0)


def _params(flux_jy, scale_arcsec, g1, g2, x=0.0, y=0.0):
    return np.array([flux_jy, math.log(scale_arcsec * ARCSEC_TO_RAD), g1, g2,
                     x * ARCSEC_TO_RAD, y * ARCSEC_TO_RAD])


# --- model and conventions -----------------------------------------------------------------
def test_radiolensfit_matrix_is_the_inverse_shear_with_eps_equal_g():
    rng = np.random.default_rng(0)
    for _ in range(5):
        g1, g2 = rng.uniform(-0.5, 0.5, 2)
        at = np.array([[1 - g1, -g2], [-g2, 1 + g1]])  # RadioLensfit's Ã with ε = g
        s = shear_matrix(g1, g2)
        np.testing.assert_allclose(np.linalg.inv(at).T, s / math.sqrt(1 - g1 * g1 - g2 * g2),
                                   rtol=1e-12)


def test_cell_model_and_predict_rows_match_predict_exponential(cov):
    inst, c, _ = cov
    for gal, off in ((GAL, (0.0, 0.0)), (dict(flux_jy=2e-4, scale_arcsec=0.15, g1=-0.3,
                                               g2=0.4), (0.3, -0.2))):
        ref = predict_exponential(c.uvw_m, inst.freq_hz, offset_arcsec=off, **gal)
        out = np.zeros_like(ref)
        t = (2 * math.pi * gal["scale_arcsec"] * ARCSEC_TO_RAD) ** 2
        predict_rows(c.uvw_m, inst.freq_hz, gal["flux_jy"], t, gal["g1"], gal["g2"],
                     -off[0] * ARCSEC_TO_RAD, off[1] * ARCSEC_TO_RAD, 0.0, out)
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-12 * gal["flux_jy"])
        # the LM kernel on raw samples: χ² = Σ |d - m|²/σ² with m = predict_exponential
        vis = _vis(cov, ref, noise=1.0, seed=1)
        p = _params(**gal, x=off[0], y=off[1])
        chi2 = normal_equations(_raw_cells(vis), p)[0]
        brute = np.sum(np.abs(vis.vis - ref) ** 2 / vis.sigma[:, None] ** 2)
        assert chi2 == pytest.approx(brute, rel=1e-9)


def test_g1_positive_is_elongated_east_west(cov):
    inst, c, _ = cov
    uvw = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]) * 3e4 * SPEED_OF_LIGHT / 1.4e9
    v = predict_exponential(uvw, np.array([1.4e9]), flux_jy=1.0, scale_arcsec=0.5, g1=0.3)
    assert v[0, 0].real < v[1, 0].real  # narrower in u (East-West extent is larger)


def test_lm_gradient_is_the_gradient_of_chi2(cov):
    inst, c, _ = cov
    vis = _vis(cov, predict_exponential(c.uvw_m, inst.freq_hz, **GAL), noise=1.0)
    cells = reduce_visibilities(vis, du=1.44e4)
    p = _params(1.1e-4, 0.45, 0.25, -0.05, 0.02, -0.01)
    _, _, jtr = normal_equations(cells, p)
    for k, h in enumerate((1e-9, 1e-5, 1e-6, 1e-6, 1e-10, 1e-10)):
        d = np.zeros(6)
        d[k] = h
        num = -(normal_equations(cells, p + d)[0] - normal_equations(cells, p - d)[0]) / (4 * h)
        assert num == pytest.approx(jtr[k], rel=1e-5, abs=1e-6 * np.abs(jtr).max())


# --- data reduction against the full-visibility likelihood ---------------------------------
def test_reduced_cells_reproduce_the_exact_cell_means(cov):
    """Noiseless: the 2nd-order cell model equals the cell-averaged exact model to far below
    the noise (Σ W |d̄ - m̄|² ≪ 1), for every size the prior allows."""
    inst, c, _ = cov
    for alpha in (0.12, 0.4, 0.9, 2.5):
        gal = dict(GAL, scale_arcsec=alpha)
        vis = _vis(cov, predict_exponential(c.uvw_m, inst.freq_hz, **gal))
        cells = reduce_visibilities(vis, du=1.44e4)
        chi2 = normal_equations(cells, _params(**gal))[0]
        assert chi2 < 1e-4, (alpha, chi2)
        assert cells.n_used == vis.vis.size and cells.n_cells < vis.vis.size / 20


def test_reduced_likelihood_peaks_where_the_full_one_does(cov):
    """The ML of the reduced cells vs the ML of the raw samples: within 0.25 σ per parameter,
    0.1 σ on average (the averaging loses ~0.4 % of the information: ~0.06 σ expected)."""
    inst, c, _ = cov
    m = LensFit(pixel_window=None)
    diffs = []
    for seed, alpha in enumerate((0.2, 0.5, 0.9)):
        gal = dict(GAL, scale_arcsec=alpha)
        vis = _vis(cov, predict_exponential(c.uvw_m, inst.freq_hz, **gal), noise=1.0,
                   seed=seed)
        raw = _raw_cells(vis)
        full = fit_ml(raw, initial_guess(raw))
        red = fit_ml(m.reduce(vis), full.params)
        err = np.sqrt(np.diag(full.cov))
        d = np.abs(red.params - full.params) / err
        diffs.append(d)
        assert np.all(d < 0.25), (alpha, d)
    assert np.mean(diffs) < 0.1


def test_phase_rotation_moves_an_offset_source_to_the_centre(cov):
    inst, c, _ = cov
    off = (2.0, -1.5)  # arcsec, West / North
    vis = _vis(cov, predict_exponential(c.uvw_m, inst.freq_hz, offset_arcsec=off, **GAL))
    cells = reduce_visibilities(vis, du=1.44e4, l0=-off[0] * ARCSEC_TO_RAD,
                                m0=off[1] * ARCSEC_TO_RAD)
    chi2 = normal_equations(cells, _params(**GAL))[0]
    assert chi2 < 1e-3


# --- marginals against numerical integration -----------------------------------------------
def _fitted(cov, gal=GAL, seed=3, **opts):
    inst, c, _ = cov
    m = LensFit(pixel_window=None, **opts)
    vis = _vis(cov, predict_exponential(c.uvw_m, inst.freq_hz, **gal), noise=1.0, seed=seed)
    cells = m.reduce(vis)
    return m, cells, fit_ml(cells, initial_guess(cells))


@pytest.mark.parametrize("flux_prior", ["flat", "population"])
def test_flux_marginal_against_quadrature(cov, flux_prior):
    m, cells, fit = _fitted(cov, flux_prior=flux_prior)
    pop = m.population
    for la_shift, g in ((0.0, (0.2, -0.1)), (0.1, (0.1, 0.0)), (-0.2, (0.3, -0.2))):
        la = np.array([[fit.params[1] + la_shift]])
        s = node_statistics(cells, cells.rotated(*fit.params[4:6]).real, np.array([g[0]]),
                          np.array([g[1]]), (2 * np.pi * np.exp(la)) ** 2)
        b, c = s[0], s[1]
        got = log_flux_marginal(b, c, la, m.size, flux_prior, pop)[0, 0] - \
            m.size.logpdf(la)[0, 0]
        mu, sd = b[0, 0] / c[0, 0], 1 / math.sqrt(c[0, 0])
        ref_max = 0.5 * b[0, 0] * mu  # the integrand's log maximum

        def integrand(i0, b=b[0, 0], c=c[0, 0], ref=ref_max):
            val = math.exp(b * i0 - 0.5 * c * i0 * i0 - ref)
            if flux_prior == "population":
                lo, hi = pop.flux_min_ujy * UJY_TO_JY, pop.flux_max_ujy * UJY_TO_JY
                gg = pop.flux_index + 1
                val *= i0**pop.flux_index * gg / (hi**gg - lo**gg)
            return val

        lo, hi = (0.0, mu + 12 * sd) if flux_prior == "flat" else \
            (pop.flux_min_ujy * UJY_TO_JY, pop.flux_max_ujy * UJY_TO_JY)
        val, _ = quad(integrand, max(lo, mu - 12 * sd), min(hi, mu + 12 * sd), limit=200,
                      epsabs=0, epsrel=1e-10, points=[mu] if lo < mu < hi else None)
        assert got == pytest.approx(math.log(val) + ref_max, abs=1e-4)


def test_alpha_marginal_against_a_fine_grid(cov):
    m, cells, fit = _fitted(cov)
    g1 = fit.params[2] + np.array([0.0, 0.05, -0.08])
    g2 = fit.params[3] + np.array([0.0, -0.04, 0.03])
    got = log_likelihood_g(cells, fit, g1, g2, m.priors)
    la = np.linspace(m.size.lo, m.size.hi, 4001)
    ref = []
    for i in range(3):
        lz = log_evidence(cells, fit, g1[i:i + 1], g2[i:i + 1], la[None, :], m.priors)[0]
        ref.append(logsumexp(lz + math.log(la[1] - la[0]), axis=0))
    err = got - np.array(ref)
    # 7 trapezoid nodes over ±4.5 σ: ~1e-3 in ln L̄, the same at every g (the nodes follow
    # the conditional mean and width): its slope across 1 σ in g is ~1e-4, a 1e-4 σ shift
    assert np.all(np.abs(err) < 2e-3), err
    assert np.all(np.abs(err - err[0]) < 2e-4), err


def test_posterior_mean_against_a_brute_force_grid(cov):
    m, cells, fit = _fitted(cov, gal=dict(GAL, g1=0.06, g2=-0.03))  # near the prior's cusp
    post = posterior(cells, fit, m.priors)
    s = math.sqrt(fit.cov[2, 2])
    axis = np.linspace(-6 * s, 6 * s, 121)
    g1, g2 = np.meshgrid(fit.params[2] + axis, fit.params[3] + axis, indexing="ij")
    lbar = log_likelihood_g(cells, fit, g1.ravel(), g2.ravel(), m.priors)
    w = np.exp(lbar - lbar.max()) * m.eprior.density(g1.ravel(), g2.ravel())
    mean = np.array([np.sum(w * g1.ravel()), np.sum(w * g2.ravel())]) / w.sum()
    var = np.sum(w * (g1.ravel() - mean[0]) ** 2) / w.sum()
    assert post.ok
    np.testing.assert_allclose(post.mean, mean, atol=0.01 * s)
    assert post.cov[0, 0] == pytest.approx(var, rel=0.01)
    assert abs(post.mean[0]) < abs(fit.params[2])  # the prior pulls towards 0


def test_pruned_cells_give_the_same_posterior(cov):
    """Dropping the cells and alias terms without signal moves the posterior < 0.01 σ."""
    inst, c, _ = cov
    m = LensFit()
    gal = dict(GAL, scale_arcsec=0.12)
    vis = _vis(cov, predict_exponential(c.uvw_m, inst.freq_hz, **gal), noise=1.0, seed=4)
    cells = m.reduce(vis, pixel_rad=0.143 * ARCSEC_TO_RAD)
    fit = fit_ml(cells, initial_guess(cells))
    sd = math.sqrt(fit.cov[1, 1])
    pruned = cells.pruned(fit.params, fit.params[1] - DEFAULT_PARAMS.alpha_span_sigma * sd,
                          DEFAULT_PARAMS.prune_chi2_budget)
    assert pruned.au.size < cells.au.size
    a, b = posterior(cells, fit, m.priors), posterior(pruned, fit, m.priors)
    np.testing.assert_allclose(b.mean, a.mean, atol=0.01 * math.sqrt(a.cov[0, 0]))


def _tunbridge_moment(pop, k):
    """``∫ |g|^k p(e) de`` over the population's modulus prior (g = g(χ) for distortions)."""
    def integrand(e):
        g = chi_to_g(e, 0.0)[0] if pop.ellipticity_is_distortion else e
        return g**k * pop_priors.tunbridge_pdf(e, pop.ellipticity_b, pop.ellipticity_c)

    return quad(integrand, 0, pop.ellipticity_max, limit=200)[0]


def test_priors_are_the_population_priors():
    """lensfit evaluates the population's own densities (population.priors), not a copy:
    the same numbers, bit for bit; the size prior is normalised on its support."""
    for distortion in (True, False):
        pop = PopulationConfig(ellipticity_is_distortion=distortion)
        prior = EllipticityPrior("population", pop)
        assert prior.g_max == pop_priors.tunbridge_g_max(pop.ellipticity_max,
                                                         distortion=distortion)
        g1, g2 = np.random.default_rng(5).uniform(-1, 1, (2, 1000))
        ref = pop_priors.tunbridge_density_g(g1, g2, pop.ellipticity_b, pop.ellipticity_c,
                                             pop.ellipticity_max, distortion=distortion)
        np.testing.assert_array_equal(prior.density(g1, g2), ref)
        # the prior's rms per component against the population's, integrated directly
        # (was: 200,000 draws, rel=0.01)
        num, den = (_tunbridge_moment(pop, k) for k in (2, 0))
        assert prior.rms == pytest.approx(math.sqrt(0.5 * num / den), rel=1e-3)
    for preset in ("reference", "radiolensfit"):
        cfg = PopulationConfig(size_preset=preset)
        size = SizePrior("population", cfg)
        la = np.linspace(size.lo, size.hi, 20001)
        dens = np.exp(size.logpdf(la, 1e-4))
        assert np.trapezoid(dens, la) == pytest.approx(1.0, rel=1e-6)
        ref = pop_priors.scale_length_prior(cfg, per_arcsec=ARCSEC_TO_RAD)
        np.testing.assert_array_equal(size.logpdf(la, 1e-4), ref.logpdf(la, 1e-4))
        assert size.flux_dependent == (preset == "radiolensfit")


# --- recovery ------------------------------------------------------------------------------
@pytest.mark.parametrize("gal,off", [(GAL, (0.0, 0.0)),
                                     (dict(flux_jy=5e-5, scale_arcsec=0.12, g1=-0.4, g2=0.3),
                                      (0.05, 0.02)),
                                     (dict(flux_jy=2e-4, scale_arcsec=0.9, g1=0.05, g2=0.6),
                                      (-0.03, 0.0))])
def test_ml_recovers_noiseless_data(cov, gal, off):
    inst, c, _ = cov
    vis = _vis(cov, predict_exponential(c.uvw_m, inst.freq_hz, offset_arcsec=off, **gal))
    res = LensFit(pixel_window=None).measure(_obs(vis))
    assert res.flag == 0, res.flag_name
    assert abs(res.e1 - gal["g1"]) < 1e-4 and abs(res.e2 - gal["g2"]) < 1e-4
    assert res.extra["alpha_arcsec"] == pytest.approx(gal["scale_arcsec"], rel=1e-4)
    assert res.extra["flux_jy"] == pytest.approx(gal["flux_jy"], rel=1e-4)
    assert res.extra["x_arcsec"] == pytest.approx(off[0], abs=1e-4)
    assert res.extra["y_arcsec"] == pytest.approx(off[1], abs=1e-4)


def test_fixed_position(cov):
    inst, c, _ = cov
    vis = _vis(cov, predict_exponential(c.uvw_m, inst.freq_hz, **GAL))
    r = LensFit(pixel_window=None, position="fixed").measure(_obs(vis))
    assert r.flag == 0 and r.extra["x_arcsec"] == 0 and r.extra["y_arcsec"] == 0
    assert abs(r.e1 - GAL["g1"]) < 1e-4 and abs(r.extra["e1_mean"] - GAL["g1"]) < 0.1


def test_pixel_window_of_simulated_sources(cov):
    """A GalSim pixel image's visibilities: with the window the ML is exact, without it a
    small source is measured rounder."""
    import galsim

    from radioshear.observation import predict_image

    inst, c, _ = cov
    im = galsim.ImageD(64, 64, scale=0.143)
    galsim.Exponential(half_light_radius=0.25, flux=1e-4).shear(g1=0.3, g2=0.0) \
        .drawImage(image=im, center=im.center)
    model = predict_image(im.array, c.uvw_m, inst.freq_hz, pixel_scale_rad=0.143 * ARCSEC_TO_RAD,
                          epsilon=1e-9)
    obs = _obs(_vis(cov, model), true_image=im.array)
    with_w = LensFit().measure(obs)
    without = LensFit(pixel_window=None).measure(obs)
    assert abs(with_w.e1 - 0.3) < 5e-4 and abs(with_w.e2) < 5e-4
    assert without.e1 < 0.3 - 5e-3


def test_rotating_the_uv_coverage_flips_the_estimate(cov):
    inst, c, _ = cov
    vis = _vis(cov, predict_exponential(c.uvw_m, inst.freq_hz, **GAL), noise=1.0, seed=7)
    uvw = vis.uvw_m.copy()
    rot = dataclasses.replace(vis, uvw_m=np.stack([uvw[:, 1], -uvw[:, 0], uvw[:, 2]], 1))
    for est in ("ml", "mean"):
        m = LensFit(pixel_window=None, estimator=est)
        a, b = m.measure(_obs(vis)), m.measure(_obs(rot))
        assert a.e1 + b.e1 == pytest.approx(0, abs=1e-8)
        assert a.e2 + b.e2 == pytest.approx(0, abs=1e-8)


def test_estimators_and_extras(cov):
    inst, c, _ = cov
    obs = _obs(_vis(cov, predict_exponential(c.uvw_m, inst.freq_hz, **GAL), noise=1.0))
    ml = LensFit(pixel_window=None).measure(obs)
    mean = LensFit(pixel_window=None, estimator="mean").measure(obs)
    fast = LensFit(pixel_window=None, both=False).measure(obs)
    assert ml.e1 == ml.extra["e1_ml"] == mean.extra["e1_ml"] == fast.e1
    assert mean.e1 == mean.extra["e1_mean"] == ml.extra["e1_mean"]
    assert "e1_mean" not in fast.extra
    assert mean.e1_err == pytest.approx(mean.extra["e1_mean_err"])
    assert 0 < ml.weight and 0 < mean.weight
    assert ml.extra["chi2_per_dof"] == pytest.approx(1.0, abs=0.02)
    m = LensFit()
    assert m.options["estimator"] == "ml" and get_method("lensfit").options == m.options


def test_statistics_on_tiny_simulated_sources(tiny_cfg):
    """30 simulated sources (Sérsic 0.7-2, the tiny track, SNR 40-140): residuals consistent
    with the errors, and the prior-weighted mean with a lower RMSE."""
    m = LensFit()
    res, true = [], []
    for i in range(30):
        obs, row = simulate_source(i, 11, tiny_cfg, keep_visibilities=True)
        r = m.measure(obs)
        res.append((r.e1, r.e2, r.e1_err, r.e2_err, r.extra["e1_mean"], r.extra["e2_mean"],
                    r.flag))
        true.append((row["g1"], row["g2"]))
    res, true = np.array(res), np.array(true)
    assert np.all(res[:, 6] == 0)
    pull = (res[:, :2] - true) / res[:, 2:4]
    # Gaussian errors: median |pull| = 0.674 (at SNR 40-140 the tails are a little wider)
    assert 0.5 < np.median(np.abs(pull)) < 0.9
    rmse_ml = np.sqrt(np.mean((res[:, :2] - true) ** 2))
    rmse_mean = np.sqrt(np.mean((res[:, 4:6] - true) ** 2))
    assert rmse_ml < 1.6 * np.sqrt(np.mean(res[:, 2:4] ** 2))
    assert rmse_mean < 0.8 * rmse_ml  # the prior helps the per-source error


# --- flags and options ---------------------------------------------------------------------
def test_flags_keep_the_estimate(cov):
    inst, c, sig = cov
    model = predict_exponential(c.uvw_m, inst.freq_hz, **GAL)
    m = LensFit(pixel_window=None)
    bad = _vis(cov, model, noise=1.0)
    bad.vis[::1000] = np.nan
    r = m.measure(_obs(bad))
    assert r.flag & Flag.NON_FINITE and r.weight == 0
    assert abs(r.e1 - GAL["g1"]) < 0.3 and math.isfinite(r.e1_err)
    assert r.extra["n_nonfinite"] == len(bad.vis[::1000])
    line = predict_exponential(c.uvw_m, inst.freq_hz, flux_jy=2e-4, scale_arcsec=0.8,
                               g1=0.97, g2=0.0)
    r = m.measure(_obs(_vis(cov, line)))
    assert r.flag & Flag.MEASUREMENT_FAILED and r.weight == 0 and r.e1 > 0.9
    for data in (np.zeros_like(model), _vis(cov, 0 * model, noise=1.0, seed=2).vis):
        r = m.measure(_obs(_vis(cov, data)))
        assert r.flag & Flag.NO_SIGNAL and r.weight == 0
    flagged = _vis(cov, model)
    sig_inf = flagged.sigma.copy()
    sig_inf[::2] = np.inf  # flagged samples are skipped, not an error
    r = m.measure(_obs(dataclasses.replace(flagged, sigma=sig_inf)))
    assert r.flag == 0 and abs(r.e1 - GAL["g1"]) < 1e-4


@pytest.mark.parametrize("opts,name", [({"estimator": "median"}, "lensfit.estimator"),
                                       ({"flux_prior": "x"}, "lensfit.flux_prior"),
                                       ({"size_prior": 3}, "lensfit.size_prior"),
                                       ({"position": "free"}, "lensfit.position"),
                                       ({"facet_arcsec": -1.0}, "lensfit.facet_arcsec"),
                                       ({"pixel_window": "yes"}, "lensfit.pixel_window"),
                                       ({"min_snr": -1}, "lensfit.min_snr"),
                                       ({"population": "nope"}, "lensfit.population"),
                                       ({"population": {"bogus": 1}}, "lensfit.population"),
                                       ({"both": 1}, "lensfit.both")])
def test_bad_options(opts, name):
    with pytest.raises(ConfigError, match=name):
        LensFit(**opts)


def test_radiolensfit_population_prior(cov):
    m = LensFit(pixel_window=None, population="radiolensfit", estimator="mean",
                flux_prior="population")
    inst, c, _ = cov
    obs = _obs(_vis(cov, predict_exponential(c.uvw_m, inst.freq_hz, **GAL), noise=1.0))
    r = m.measure(obs)
    assert r.flag == 0 and abs(r.e1 - GAL["g1"]) < 0.3
    assert m.size.flux_dependent and m.options["population"]["size_preset"] == "radiolensfit"


# --- fields and Measurement Sets -----------------------------------------------------------
def test_field_of_three_sources(cov):
    inst, c, sig = cov
    gals = [dict(flux_jy=1e-4, scale_arcsec=0.3, g1=0.2, g2=-0.1),
            dict(flux_jy=2e-4, scale_arcsec=0.5, g1=-0.15, g2=0.25),
            dict(flux_jy=1.5e-4, scale_arcsec=0.4, g1=0.05, g2=0.3)]
    offs = [(30.0, 0.0), (-20.0, 25.0), (0.0, -40.0)]  # arcsec West, North
    w = c.uvw_m[:, 2] * inst.freq_hz[0] / SPEED_OF_LIGHT
    data, lm = 0, []
    for g, (x, y) in zip(gals, offs, strict=True):
        l_, m_ = -x * ARCSEC_TO_RAD, y * ARCSEC_TO_RAD
        nm1 = math.sqrt(1 - l_ * l_ - m_ * m_) - 1
        data = data + predict_exponential(c.uvw_m, inst.freq_hz, offset_arcsec=(x, y), **g) \
            * np.exp(-2j * np.pi * w * nm1)[:, None]  # the w-term of the convention
        lm.append((l_ + 0.01 * ARCSEC_TO_RAD, m_))  # catalogue positions 0.01″ off
    vis = _vis(cov, data)
    method = LensFit(pixel_window=None)
    res = fit_field(vis, lm, method=method)
    for r, g, (x, _y) in zip(res, gals, offs, strict=True):
        assert r.flag == 0
        assert abs(r.e1 - g["g1"]) < 1e-3 and abs(r.e2 - g["g2"]) < 1e-3
        assert r.extra["l_rad"] == pytest.approx(-x * ARCSEC_TO_RAD, abs=1e-3 * ARCSEC_TO_RAD)
    # without subtracting the neighbours the first source is visibly biased on this track
    alone = method.fit_cells(method.reduce(vis, l0=lm[0][0], m0=lm[0][1])).result
    assert abs(alone.e1 - gals[0]["g1"]) > 0.02
    # (ra, dec) input with a phase centre gives the same
    ra0, dec0 = 1.0, -0.5
    l_, m_ = np.array(lm).T
    n_ = np.sqrt(1 - l_ * l_ - m_ * m_)  # the inverse SIN projection
    dec = np.arcsin(m_ * math.cos(dec0) + n_ * math.sin(dec0))
    ra = ra0 + np.arctan2(l_, n_ * math.cos(dec0) - m_ * math.sin(dec0))
    l2, m2 = radec_to_lm(ra, dec, ra0, dec0)
    np.testing.assert_allclose(l2, l_, rtol=0, atol=1e-15)
    np.testing.assert_allclose(m2, m_, rtol=0, atol=1e-15)
    res2 = fit_field(vis, np.stack([ra, dec], 1), phase_centre=(ra0, dec0), method=method)
    # positions equal to 1e-15 rad; the data-found seeds pass through float32 residuals
    assert [r.e1 for r in res2] == pytest.approx([r.e1 for r in res], abs=1e-8)
    with pytest.raises(ConfigError, match="fit_field.sources"):
        fit_field(vis, [(0.0,)])


def test_measurement_set_input(tiny_cfg, tmp_path):
    ms = pytest.importorskip("radioshear.io.ms", reason="radioshear.io.ms (read_ms) missing")
    obs, row = simulate_source(3, 5, tiny_cfg, keep_visibilities=True)
    path = ms.write_ms(tmp_path / "src.ms", obs, telescope=tiny_cfg.telescope)
    back = ms.read_ms_observation(path, imaging=tiny_cfg.imaging)
    m = LensFit(pixel_window=tiny_cfg.imaging.pixel_scale_arcsec)  # the sky was pixels
    a, b = m.measure(obs), m.measure(back)
    assert b.flag == 0
    assert b.e1 == pytest.approx(a.e1, abs=1e-4) and b.e2 == pytest.approx(a.e2, abs=1e-4)
    res = fit_field(back.visibilities, [(back.ra_rad, back.dec_rad)], method=m,
                    phase_centre=(back.ra_rad, back.dec_rad))
    assert res[0].e1 == pytest.approx(a.e1, abs=1e-3)


def test_instrument_noise_matches_the_fitted_chi2(tiny_cfg):
    obs, _ = simulate_source(0, 2, tiny_cfg, keep_visibilities=True)
    r = LensFit().measure(obs)
    assert r.extra["chi2_per_dof"] == pytest.approx(1.0, abs=0.02)
    assert instrument(tiny_cfg.telescope).sigma_rows().shape == obs.visibilities.sigma.shape


# --- the accuracy settings -----------------------------------------------------------------
def test_default_params_are_the_measured_settings():
    """The default LensfitParams are the numbers radioshear's lensfit was measured with."""
    p = LensfitParams()
    assert p == DEFAULT_PARAMS and eval(repr(p), {"LensfitParams": LensfitParams}) == p
    assert (p.facet_scales, p.nest_eps, p.k_min_fraction, p.alias_min_udelta) == \
        (16.0, 0.14, 0.1, 0.05)
    assert (p.alpha_fit_min_arcsec, p.alpha_fit_max_arcsec, p.flat_alpha_min_arcsec,
            p.flat_alpha_max_arcsec) == (0.01, 10.0, 0.01, 10.0)
    assert (p.n_alpha_scan, p.lm_max_iter, p.lm_tol, p.g_step_max, p.rail_g) == \
        (24, 60, 1e-9, 0.99, 0.95)
    assert (p.regrid_offset_arcsec, p.prune_chi2_budget, p.field_tol) == (0.05, 1e-3, 0.01)
    assert (p.n_g, p.g_span_sigma, p.n_fine, p.n_alpha_nodes, p.alpha_span_sigma,
            p.n_flux_nodes, p.flux_span_sigma) == (9, 4.5, 81, 7, 4.5, 13, 6.0)
    m = LensFit()
    assert m.params is DEFAULT_PARAMS and "params" not in m.options
    assert m.options["facet_arcsec"] == pytest.approx(16 * 1.5 / 1.678, rel=1e-3)


@pytest.mark.parametrize("kw,name", [({"n_g": 8}, "lensfit.n_g"), ({"n_g": 9.0}, "lensfit.n_g"),
                                     ({"nest_eps": 0.0}, "lensfit.nest_eps"),
                                     ({"lm_tol": float("nan")}, "lensfit.lm_tol"),
                                     ({"rail_g": 0.995}, "lensfit.rail_g"),
                                     ({"g_step_max": 1.0}, "lensfit.g_step_max"),
                                     ({"n_fine": True}, "lensfit.n_fine"),
                                     ({"alpha_fit_max_arcsec": 0.005},
                                      "lensfit.alpha_fit_max_arcsec")])
def test_bad_params(kw, name):
    with pytest.raises(ConfigError, match=name):
        LensfitParams(**kw)
    with pytest.raises(ConfigError, match=name):
        LensFit(params=kw)  # a dict of fields, as --method-options gives it


def test_params_reach_the_fit(cov):
    inst, c, _ = cov
    with pytest.raises(ConfigError, match="lensfit.params"):
        LensFit(params={"n_gg": 9})
    with pytest.raises(ConfigError, match="lensfit.params"):
        LensFit(params=3)
    coarse = LensFit(pixel_window=None, params={"facet_scales": 8.0, "lm_max_iter": 1})
    assert coarse.params.facet_scales == 8.0 and coarse.options["params"]["lm_max_iter"] == 1
    assert coarse.du == pytest.approx(2 * LensFit().du)
    obs = _obs(_vis(cov, predict_exponential(c.uvw_m, inst.freq_hz, **GAL), noise=1.0))
    assert coarse.measure(obs).extra["ml_iterations"] == 1
    vis = obs.visibilities
    with pytest.raises(ConfigError, match="fit_field.params"):
        fit_field(vis, [(0.0, 0.0)], method=coarse, params=DEFAULT_PARAMS)
    a = fit_field(vis, [(0.0, 0.0)], params={"lm_max_iter": 1}, n_iter=1)[0]
    assert a.extra["ml_iterations"] == 1


def test_initial_guess_with_a_size_prior_stays_in_its_support(cov):
    """MAP round fit (the field's auto seeds): equal to the ML node where the prior is
    broad, and inside the prior's support where the data would take it beyond."""
    inst, c, _ = cov
    m = LensFit(pixel_window=None)
    big = dict(GAL, scale_arcsec=3.0, g1=0.0, g2=0.0)
    for gal, inside in ((dict(GAL, g1=0.0, g2=0.0), True), (big, False)):
        cells = m.reduce(_vis(cov, predict_exponential(c.uvw_m, inst.freq_hz, **gal)))
        ml = initial_guess(cells)
        mp = initial_guess(cells, size_prior=m.size)
        la_true = math.log(gal["scale_arcsec"] * ARCSEC_TO_RAD)
        assert abs(ml[1] - la_true) < 0.15  # a scan node near the truth (ratio 1.3)
        if inside:
            np.testing.assert_array_equal(mp, ml)
        else:
            assert m.size.lo <= mp[1] <= m.size.hi < ml[1]
