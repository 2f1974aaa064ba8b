"""Tests of the galaxy population: prior samplers, draw_galaxy, render_galaxy.

Tiers: analytic (ranges, bounds, exact normalisation), fixed-seed statistics (KS tests
against analytic or independently integrated CDFs, medians and means with tolerances from
the sampling error), determinism, and cross-checks of the rendered images.
"""

import dataclasses

import numpy as np
import pytest
from scipy import integrate, interpolate, stats
from scipy.special import ndtr, ndtri

from radioshear.config import PopulationConfig
from radioshear.constants import EXPONENTIAL_HLR_PER_SCALE, UJY_TO_JY
from radioshear.conventions import (
    chi_g_area_jacobian,
    chi_modulus_from_g,
    chi_to_g,
    g_modulus_from_chi,
    g_to_chi,
)
from radioshear.population import CATALOGUE_COLUMNS, Galaxy, draw_galaxy, priors, render_galaxy
from radioshear.simulate import source_seed, source_streams

KS_P = 0.01  # accept a correct sampler at this significance (fixed seeds: deterministic)


def _power_law_cdf(x, lo, hi, index):
    a = index + 1.0
    return (x**a - lo**a) / (hi**a - lo**a)


def _trunc_lognormal_cdf(x, mu, sigma, lo, hi):
    a, b = ndtr((np.log(lo) - mu) / sigma), ndtr((np.log(hi) - mu) / sigma)
    return np.clip((ndtr((np.log(x) - mu) / sigma) - a) / (b - a), 0.0, 1.0)


@pytest.fixture(scope="module")
def tunbridge_cdf():
    """CDF of the Tunbridge prior on [0, 0.95], integrated independently with adaptive
    quadrature on a 2001-point grid, then monotone-cubic interpolated."""
    b, c, emax = 0.19, 0.58, 0.95
    grid = np.linspace(0.0, emax, 2001)
    f = lambda e: e * np.cos(0.5 * np.pi * e) ** 2 * np.exp(-((2 * e / b) ** c))  # noqa: E731
    pieces = [integrate.quad(f, grid[i], grid[i + 1], epsabs=0, epsrel=1e-11)[0]
              for i in range(len(grid) - 1)]
    cum = np.concatenate([[0.0], np.cumsum(pieces)])
    norm = integrate.quad(f, 0.0, emax, epsabs=0, epsrel=1e-12, limit=200)[0]
    assert cum[-1] == pytest.approx(norm, rel=1e-9)
    spline = interpolate.PchipInterpolator(grid, cum / norm)
    return lambda x: np.clip(spline(np.clip(x, 0.0, emax)), 0.0, 1.0)


@pytest.fixture(scope="module")
def default_draws():
    rng = np.random.default_rng(20240601)
    cfg = PopulationConfig()
    return [draw_galaxy(rng, cfg) for _ in range(4000)]


@pytest.fixture(scope="module")
def narrow_draws():
    """The ``narrow-e`` population (the modulus drawn as χ): the default before issue 12,
    with the same seed, so the draws are those the distortion test always used."""
    rng = np.random.default_rng(20240601)
    cfg = PopulationConfig(ellipticity_is_distortion=True)
    return [draw_galaxy(rng, cfg) for _ in range(4000)]


@pytest.fixture(scope="module")
def rlf_draws():
    rng = np.random.default_rng(20240602)
    cfg = PopulationConfig(size_preset="radiolensfit")
    return [draw_galaxy(rng, cfg) for _ in range(4000)]


def _col(gals, name):
    return np.array([getattr(g, name) for g in gals])


# --------------------------------------------------------------------------- flux


class TestPowerLaw:
    def test_range(self):
        x = priors.sample_power_law(np.random.default_rng(1), 50.0, 200.0, -1.34, size=50_000)
        assert x.shape == (50_000,)
        assert x.min() >= 50.0 and x.max() < 200.0
        # both ends are reached (the sampler covers the range)
        assert x.min() < 50.1 and x.max() > 199.0

    def test_endpoints_of_inverse_cdf(self):
        class Fixed:  # a Generator stand-in returning the given uniforms
            def __init__(self, u):
                self.u = u

            def random(self, size=None):
                return np.asarray(self.u, float)

        x = priors.sample_power_law(Fixed([0.0, 0.5]), 50.0, 200.0, -1.34)
        assert x[0] == pytest.approx(50.0, rel=1e-14)
        a = -0.34
        assert x[1] == pytest.approx((0.5 * (50**a + 200**a)) ** (1 / a), rel=1e-13)

    def test_ks_against_analytic_cdf(self):
        n = 20_000
        x = priors.sample_power_law(np.random.default_rng(2), 50.0, 200.0, -1.34, size=n)
        assert stats.kstest(x, lambda z: _power_law_cdf(z, 50, 200, -1.34)).pvalue > KS_P
        # n is large enough that a wrong index is rejected: this is a real test
        for wrong in (-1.2, -1.5):
            p = stats.kstest(x, lambda z, w=wrong: _power_law_cdf(z, 50, 200, w)).pvalue
            assert p < 1e-6

    def test_flat_index_log_uniform(self):
        # index -1: p(x) ∝ 1/x, ln x uniform
        x = priors.sample_power_law(np.random.default_rng(3), 50.0, 200.0, -1.0, size=10_000)
        u = np.log(x / 50.0) / np.log(4.0)
        assert stats.kstest(u, "uniform").pvalue > KS_P

    def test_draw_galaxy_flux_in_range_and_jy(self, default_draws):
        f = _col(default_draws, "flux_jy") / UJY_TO_JY
        assert f.min() >= 50.0 and f.max() < 200.0
        assert stats.kstest(f, lambda z: _power_law_cdf(z, 50, 200, -1.34)).pvalue > KS_P


# --------------------------------------------------------------------------- sizes


class TestTruncatedLognormal:
    def test_bounds_median_and_ks(self):
        mu, sigma, lo, hi = np.log(0.5), 0.3, 0.4, 1.5  # truncation cuts below the median
        x = priors.sample_truncated_lognormal(np.random.default_rng(4), mu, sigma, lo, hi,
                                              size=20_000)
        assert x.min() >= lo and x.max() <= hi
        a, b = ndtr((np.log(lo) - mu) / sigma), ndtr((np.log(hi) - mu) / sigma)
        median = np.exp(mu + sigma * ndtri(0.5 * (a + b)))
        assert median > 0.5  # the truncation moved it up
        # sampling sd of the median: sqrt(1/4n)/pdf(median) ~ 0.0016 here
        assert np.median(x) == pytest.approx(median, abs=0.006)
        assert stats.kstest(x, lambda z: _trunc_lognormal_cdf(z, mu, sigma, lo, hi)).pvalue > KS_P

    def test_untruncated_limit(self):
        x = priors.sample_truncated_lognormal(np.random.default_rng(5), 0.2, 0.5, 1e-9, 1e9,
                                              size=10_000)
        assert stats.kstest(np.log(x), "norm", args=(0.2, 0.5)).pvalue > KS_P


class TestReferenceSizes:
    def test_median_and_95_percent_range(self, default_draws):
        h = _col(default_draws, "hlr_arcsec")
        cfg = PopulationConfig()
        assert h.min() >= cfg.hlr_min_arcsec and h.max() <= cfg.hlr_max_arcsec
        assert np.median(h) == pytest.approx(0.5, abs=0.03)
        q_lo, q_hi = np.quantile(h, [0.025, 0.975])
        # 0.5 exp(±1.96 x 0.3) = 0.278, 0.900; sampling sd ~0.004 and ~0.011 at n = 4000
        assert q_lo == pytest.approx(0.278, abs=0.02)
        assert q_hi == pytest.approx(0.900, abs=0.05)

    def test_ks_against_truncated_lognormal(self, default_draws):
        h = _col(default_draws, "hlr_arcsec")
        cdf = lambda z: _trunc_lognormal_cdf(z, np.log(0.5), 0.3, 0.2, 1.5)  # noqa: E731
        assert stats.kstest(h, cdf).pvalue > KS_P


class TestRadioLensfitSizes:
    def test_alpha_bounds(self, rlf_draws):
        alpha = _col(rlf_draws, "hlr_arcsec") / EXPONENTIAL_HLR_PER_SCALE
        assert alpha.min() >= 0.3 - 1e-12 and alpha.max() <= 3.5 + 1e-12
        assert EXPONENTIAL_HLR_PER_SCALE == pytest.approx(1.678, abs=5e-4)

    def test_mean_relation(self, rlf_draws):
        """mean(ln α - 0.33 ln I0) = -0.93 before truncation; the [0.3, 3.5]″ truncation of α
        lowers it by E over flux of σ (φ(A) - φ(B)) / (Φ(B) - Φ(A)), computed here."""
        alpha = _col(rlf_draws, "hlr_arcsec") / EXPONENTIAL_HLR_PER_SCALE
        flux = _col(rlf_draws, "flux_jy") / UJY_TO_JY
        r = np.log(alpha) - 0.33 * np.log(flux)
        s, lo, hi = 0.3136, np.log(0.3), np.log(3.5)

        def cond(i0):
            mu = -0.93 + 0.33 * np.log(i0)
            a, b = (lo - mu) / s, (hi - mu) / s
            return s * (stats.norm.pdf(a) - stats.norm.pdf(b)) / (ndtr(b) - ndtr(a))

        norm = integrate.quad(lambda i: i**-1.34, 50, 200)[0]
        shift = integrate.quad(lambda i: i**-1.34 * cond(i), 50, 200)[0] / norm
        assert -0.03 < shift < 0.0  # the truncation shift is slight
        se = r.std(ddof=1) / np.sqrt(len(r))
        assert r.mean() == pytest.approx(-0.93 + shift, abs=4 * se)
        assert r.mean() == pytest.approx(-0.93, abs=0.04)

    def test_conditional_distribution_pit(self, rlf_draws):
        """Given the flux, α is the truncated lognormal: its probability integral transform
        is uniform."""
        alpha = _col(rlf_draws, "hlr_arcsec") / EXPONENTIAL_HLR_PER_SCALE
        flux = _col(rlf_draws, "flux_jy") / UJY_TO_JY
        mu = -0.93 + 0.33 * np.log(flux)
        u = _trunc_lognormal_cdf(alpha, mu, 0.3136, 0.3, 3.5)
        assert stats.kstest(u, "uniform").pvalue > KS_P
        # and the size depends on the flux: brighter galaxies are bigger
        assert stats.spearmanr(flux, alpha).statistic > 0.2


# --------------------------------------------------------------------------- shape


class TestSersicIndex:
    def test_uniform_in_range(self, default_draws):
        n = _col(default_draws, "sersic_n")
        assert n.min() >= 0.7 and n.max() <= 2.0
        assert stats.kstest(n, "uniform", args=(0.7, 1.3)).pvalue > KS_P


class TestScaleLengthPrior:
    """The size prior as a density of ln α (what lensfit evaluates)."""

    @pytest.mark.parametrize("preset", ["reference", "radiolensfit"])
    def test_is_the_drawn_distribution(self, preset):
        cfg = PopulationConfig(size_preset=preset)
        p = priors.scale_length_prior(cfg)
        k = EXPONENTIAL_HLR_PER_SCALE
        flux_jy = 1e-4
        if preset == "reference":
            mu, sigma = np.log(cfg.hlr_median_arcsec / k), cfg.hlr_sigma_ln
            lo, hi = np.log(cfg.hlr_min_arcsec / k), np.log(cfg.hlr_max_arcsec / k)
            assert not p.flux_dependent
        else:
            mu = cfg.rlf_intercept + cfg.rlf_slope * np.log(flux_jy / UJY_TO_JY)
            sigma = cfg.rlf_sigma
            lo, hi = np.log(cfg.rlf_alpha_min_arcsec), np.log(cfg.rlf_alpha_max_arcsec)
            assert p.flux_dependent
        assert p.mean(flux_jy) == pytest.approx(mu, rel=1e-14)
        assert (p.lo, p.hi) == (pytest.approx(lo, rel=1e-14), pytest.approx(hi, rel=1e-14))
        la = np.linspace(lo - 0.1, hi + 0.1, 301)
        ref = stats.truncnorm.logpdf(la, (lo - mu) / sigma, (hi - mu) / sigma, loc=mu,
                                     scale=sigma)
        got = p.logpdf(la, flux_jy)
        inside = (la >= lo) & (la <= hi)
        np.testing.assert_allclose(got[inside], ref[inside], rtol=1e-12)
        assert np.all(np.isneginf(got[~inside]))

    def test_units(self):
        """per_arcsec moves ln α by ln(per_arcsec): the same prior in another unit."""
        for preset in ("reference", "radiolensfit"):
            cfg = PopulationConfig(size_preset=preset)
            a, b = priors.scale_length_prior(cfg), priors.scale_length_prior(cfg,
                                                                           per_arcsec=1e-3)
            assert b.lo == pytest.approx(a.lo + np.log(1e-3), rel=1e-14)
            assert b.mean(2e-4) == pytest.approx(a.mean(2e-4) + np.log(1e-3), rel=1e-14)


class TestTunbridge:
    def test_pdf_shape(self):
        e = np.array([0.0, 0.5, 1.0])
        p = priors.tunbridge_pdf(e, 0.19, 0.58)
        assert p[0] == 0.0 and p[2] == pytest.approx(0.0, abs=1e-30)
        want = 0.5 * np.cos(np.pi / 4) ** 2 * np.exp(-((1.0 / 0.19) ** 0.58))
        assert p[1] == pytest.approx(want, rel=1e-14)

    def test_inverse_cdf_accuracy(self):
        """priors.py documents a CDF error < 1e-8: feed fixed uniforms and compare the
        CDF (adaptive quadrature) at the returned moduli with them."""
        b, c, emax = 0.19, 0.58, 0.95
        f = lambda e: e * np.cos(0.5 * np.pi * e) ** 2 * np.exp(-((2 * e / b) ** c))  # noqa: E731
        norm = integrate.quad(f, 0.0, emax, epsabs=0, epsrel=1e-13, limit=200)[0]

        class Fixed:
            def __init__(self, u):
                self.u = u

            def random(self, size=None):
                return self.u

        u = np.linspace(0.0005, 0.9995, 200)
        x = priors.sample_tunbridge_modulus(Fixed(u), b, c, emax)
        cdf = np.array([integrate.quad(f, 0.0, xi, epsabs=0, epsrel=1e-12, limit=200)[0]
                        for xi in x]) / norm
        assert np.max(np.abs(cdf - u)) < 2e-8

    def test_sampler_against_integrated_cdf(self, tunbridge_cdf):
        x = priors.sample_tunbridge_modulus(np.random.default_rng(6), 0.19, 0.58, 0.95,
                                            size=20_000)
        assert x.min() >= 0.0 and x.max() <= 0.95
        assert stats.kstest(x, tunbridge_cdf).pvalue > KS_P
        # median of the prior vs the sample (a second, coarser look)
        grid = np.linspace(0, 0.95, 20_001)
        med = grid[np.searchsorted(tunbridge_cdf(grid), 0.5)]
        assert np.median(x) == pytest.approx(med, abs=0.01)

    def test_sampler_detects_wrong_b(self, tunbridge_cdf):
        x = priors.sample_tunbridge_modulus(np.random.default_rng(7), 0.25, 0.58, 0.95,
                                            size=20_000)
        assert stats.kstest(x, tunbridge_cdf).pvalue < 1e-6

    def test_distortion_draws(self, narrow_draws, tunbridge_cdf):
        """ellipticity_is_distortion=True: χ = g_to_chi(g) follows the Tunbridge prior and
        |g| = chi_to_g(|χ|)."""
        g1, g2 = _col(narrow_draws, "g1"), _col(narrow_draws, "g2")
        c1, c2 = g_to_chi(g1, g2)
        chi = np.hypot(c1, c2)
        assert chi.max() <= 0.95 + 1e-12
        assert stats.kstest(chi, tunbridge_cdf).pvalue > KS_P
        gmod = np.hypot(g1, g2)
        np.testing.assert_allclose(gmod, chi_to_g(chi, 0.0)[0], rtol=1e-12)
        assert gmod.max() < chi_to_g(0.95, 0.0)[0] + 1e-12
        # |g| itself is not the Tunbridge law (it is smaller)
        assert stats.kstest(gmod, tunbridge_cdf).pvalue < 1e-6

    def test_reduced_shear_draws(self, tunbridge_cdf):
        rng = np.random.default_rng(8)
        cfg = PopulationConfig(ellipticity_is_distortion=False)
        gals = [draw_galaxy(rng, cfg) for _ in range(3000)]
        gmod = np.hypot(_col(gals, "g1"), _col(gals, "g2"))
        assert gmod.max() <= 0.95
        assert stats.kstest(gmod, tunbridge_cdf).pvalue > KS_P

    @pytest.mark.parametrize("distortion", [True, False])
    def test_density_in_g_is_the_drawn_distribution(self, tunbridge_cdf, distortion):
        """tunbridge_density_g (what lensfit evaluates) is the law of the population's g:
        its radial CDF is the modulus CDF at χ(|g|) (at |g| itself for reduced shears),
        and it vanishes beyond tunbridge_g_max."""
        b, c, emax = 0.19, 0.58, 0.95
        g_max = priors.tunbridge_g_max(emax, distortion=distortion)
        assert g_max == pytest.approx(chi_to_g(emax, 0.0)[0] if distortion else emax,
                                      rel=1e-15)

        def radial(r):
            return priors.tunbridge_density_g(r, 0.0, b, c, emax, distortion=distortion) * r

        norm = integrate.quad(radial, 0.0, g_max, epsabs=0, epsrel=1e-12, limit=200)[0]
        for r in (0.02, 0.1, 0.25, 0.4, 0.6, 0.7):
            if r >= g_max:
                continue
            got = integrate.quad(radial, 0.0, r, epsabs=0, epsrel=1e-12, limit=200)[0] / norm
            e = np.hypot(*g_to_chi(r, 0.0)) if distortion else r
            assert got == pytest.approx(float(tunbridge_cdf(e)), abs=1e-6)
        outside = priors.tunbridge_density_g(np.array([g_max, 0.99]), 0.0, b, c, emax,
                                             distortion=distortion)
        assert np.all(outside == 0.0)
        # isotropic
        th = np.linspace(0, np.pi, 7)
        ring = priors.tunbridge_density_g(0.3 * np.cos(th), 0.3 * np.sin(th), b, c, emax,
                                          distortion=distortion)
        np.testing.assert_allclose(ring, ring[0], rtol=1e-14)

    def test_modulus_conversions(self):
        """The modulus forms of the χ <-> g conversions and the area Jacobian d²χ/d²g."""
        r = np.linspace(0.0, 0.95, 41)
        chi = chi_modulus_from_g(r)
        np.testing.assert_allclose(chi, g_to_chi(r, 0.0)[0], rtol=1e-15, atol=0)
        np.testing.assert_allclose(g_modulus_from_chi(chi), r, rtol=1e-14, atol=1e-16)
        h = 1e-6
        rr = r[1:]
        dchi = (chi_modulus_from_g(rr + h) - chi_modulus_from_g(rr - h)) / (2 * h)
        np.testing.assert_allclose(chi_g_area_jacobian(rr),
                                   chi_modulus_from_g(rr) / rr * dchi, rtol=1e-8)

    def test_orientation_uniform(self, default_draws):
        g1, g2 = _col(default_draws, "g1"), _col(default_draws, "g2")
        theta = np.mod(0.5 * np.arctan2(g2, g1), np.pi)
        assert stats.kstest(theta, "uniform", args=(0.0, np.pi)).pvalue > KS_P
        # no preferred component: mean g consistent with zero
        se = np.std(g1) / np.sqrt(len(g1))
        assert abs(np.mean(g1)) < 4 * se and abs(np.mean(g2)) < 4 * se


# --------------------------------------------------------------------------- positions


class TestPositions:
    def test_dec_uniform_on_sphere(self, default_draws):
        dec = _col(default_draws, "dec_rad")
        assert dec.min() >= np.deg2rad(-60.0) and dec.max() <= 0.0
        s = np.sin(dec)
        lo = np.sin(np.deg2rad(-60.0))
        assert stats.kstest(s, "uniform", args=(lo, -lo)).pvalue > KS_P
        # dec itself is not uniform (detects a uniform-in-dec sampler)
        assert stats.kstest(dec, "uniform", args=(np.deg2rad(-60), np.deg2rad(60))).pvalue < 1e-3

    def test_ra_uniform(self, default_draws):
        ra = _col(default_draws, "ra_rad")
        assert ra.min() >= 0.0 and ra.max() < 2 * np.pi
        assert stats.kstest(ra, "uniform", args=(0.0, 2 * np.pi)).pvalue > KS_P

    def test_custom_dec_range(self):
        rng = np.random.default_rng(9)
        cfg = PopulationConfig(dec_min_deg=-10.0, dec_max_deg=20.0)
        dec = np.rad2deg([draw_galaxy(rng, cfg).dec_rad for _ in range(500)])
        assert dec.min() >= -10.0 and dec.max() <= 20.0
        assert dec.min() < -8.0 and dec.max() > 18.0


# --------------------------------------------------------------------------- determinism


class TestDeterminism:
    def test_same_seed_same_galaxy(self):
        cfg = PopulationConfig()
        a = draw_galaxy(np.random.default_rng(1234), cfg)
        b = draw_galaxy(np.random.default_rng(1234), cfg)
        assert a == b
        c = draw_galaxy(np.random.default_rng(1235), cfg)
        assert c != a

    def test_galaxy_fields(self):
        g = draw_galaxy(np.random.default_rng(1), PopulationConfig())
        assert isinstance(g, Galaxy)
        assert CATALOGUE_COLUMNS == tuple(f.name for f in dataclasses.fields(Galaxy))
        assert all(type(getattr(g, k)) is float for k in CATALOGUE_COLUMNS)

    def test_source_seed_streams(self):
        s = source_seed(42, 3)
        assert s == source_seed(42, 3)
        assert 0 <= s < 2**64
        assert len({source_seed(42, i) for i in range(100)}) == 100
        assert source_seed(43, 3) != s
        cfg = PopulationConfig()
        a = draw_galaxy(source_streams(s)[0], cfg)
        b = draw_galaxy(source_streams(s)[0], cfg)
        assert a == b
        assert draw_galaxy(source_streams(source_seed(42, 4))[0], cfg) != a
        # population and noise streams differ
        p, n = source_streams(s)
        assert p.random() != n.random()


# --------------------------------------------------------------------------- rendering


def _centroid(arr):
    y, x = np.mgrid[0:arr.shape[0], 0:arr.shape[1]].astype(float)
    f = arr.sum()
    return (arr * y).sum() / f, (arr * x).sum() / f


def _round(**kw):
    base = dict(flux_jy=100e-6, hlr_arcsec=0.5, sersic_n=1.0, g1=0.0, g2=0.0, ra_rad=0.0,
                dec_rad=-0.5)
    base.update(kw)
    return Galaxy(**base)


class TestRender:
    @pytest.mark.parametrize("n", [32, 64, 128])
    def test_shape_flux_centroid(self, n):
        gal = _round(sersic_n=1.5)
        img = render_galaxy(gal, image_size=n, pixel_scale_arcsec=0.143)
        assert img.shape == (n, n) and img.dtype == np.float64
        assert img.sum() == pytest.approx(gal.flux_jy, rel=1e-12)
        cy, cx = _centroid(img)
        assert cy == pytest.approx(n // 2, abs=0.05)
        assert cx == pytest.approx(n // 2, abs=0.05)
        assert np.unravel_index(np.argmax(img), img.shape) == (n // 2, n // 2)

    def test_random_draws_flux_exact(self):
        rng = np.random.default_rng(10)
        cfg = PopulationConfig()
        for _ in range(10):
            gal = draw_galaxy(rng, cfg)
            img = render_galaxy(gal, image_size=64, pixel_scale_arcsec=0.143)
            assert img.sum() == pytest.approx(gal.flux_jy, rel=1e-12)
            assert np.all(np.isfinite(img))

    def test_offset_moves_centroid(self):
        img = render_galaxy(_round(hlr_arcsec=0.3), image_size=64, pixel_scale_arcsec=0.143,
                            offset_pix=(4.0, -3.0))
        cy, cx = _centroid(img)
        assert cx == pytest.approx(32 + 4.0, abs=0.05)  # x offset -> columns
        assert cy == pytest.approx(32 - 3.0, abs=0.05)

    def test_ellipticity_orientation(self):
        img = render_galaxy(_round(g1=0.3), image_size=64, pixel_scale_arcsec=0.143)
        y, x = np.mgrid[0:64, 0:64].astype(float) - 32
        ixx, iyy = (img * x * x).sum(), (img * y * y).sum()
        assert ixx > 1.5 * iyy  # g1 > 0: elongated along x (columns)

    def test_shear_argument_composes(self):
        gal = _round(g1=0.1)
        a = render_galaxy(gal, image_size=64, pixel_scale_arcsec=0.143, shear=(0.0, 0.2))
        b = render_galaxy(gal, image_size=64, pixel_scale_arcsec=0.143)
        y, x = np.mgrid[0:64, 0:64].astype(float) - 32
        assert (a * x * y).sum() > 0.1 * (a * x * x).sum()  # g2 shear: x=y diagonal
        assert abs((b * x * y).sum()) < 1e-6 * (b * x * x).sum()
        assert a.sum() == pytest.approx(gal.flux_jy, rel=1e-12)

    def test_deterministic(self):
        gal = draw_galaxy(np.random.default_rng(11), PopulationConfig())
        a = render_galaxy(gal, image_size=64, pixel_scale_arcsec=0.143)
        b = render_galaxy(gal, image_size=64, pixel_scale_arcsec=0.143)
        np.testing.assert_array_equal(a, b)


def test_render_falls_back_to_real_space_instead_of_a_huge_fft():
    """A galaxy GalSim would need an FFT beyond its maximum_fft_size for (small, n = 2,
    |g| = 0.95: ~2 GB) is integrated in real space: no warning, bounded memory, the flux
    exact, and the same image as the FFT to ~2e-4 of the peak where both fit."""
    import resource
    import warnings

    from radioshear.population import Galaxy, render_galaxy

    gal = Galaxy(flux_jy=1e-4, hlr_arcsec=0.2, sersic_n=2.0, g1=0.95, g2=0.0, ra_rad=0.0,
                 dec_rad=-0.5)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        img = render_galaxy(gal, image_size=64, pixel_scale_arcsec=0.143, shear=(0.05, 0.0))
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert grown_mb < 500
    assert np.all(np.isfinite(img)) and img.sum() == pytest.approx(1e-4, rel=1e-12)
    assert img[32, 32] == img.max()
