"""Bright sources in lensfit's field fits: the radial expansion of their profile
(:mod:`~radioshear.methods.lensfit.field_profiles`) and the peeled seeds
(:mod:`~radioshear.methods.lensfit.field_seeds`), on the 1 h track of conftest."""

import math

import numpy as np
import pytest

from radioshear.constants import ARCSEC_TO_RAD
from radioshear.methods.lensfit import FieldSamples, LensFit, SourceModel, fit_field, predict_source
from radioshear.observation import Visibilities, draw_noise


@pytest.fixture(scope="module")
def method():
    return LensFit(pixel_window=None)


def _probe(tiny_coverage):
    inst, c = tiny_coverage
    return Visibilities(uvw_m=c.uvw_m, freq_hz=inst.freq_hz,
                        vis=np.zeros((c.nrow, 1), np.complex128), sigma=inst.sigma_rows(),
                        ant1=c.ant1, ant2=c.ant2, time_s=c.time_s)


def _exp(probe, flux, alpha_as, g1, g2, x_as=0.0, y_as=0.0):
    """An exponential at ``x`` West, ``y`` North (arcsec)."""
    return predict_source(probe, np.array([flux, math.log(alpha_as * ARCSEC_TO_RAD), g1, g2,
                                           0, 0]), -x_as * ARCSEC_TO_RAD, y_as * ARCSEC_TO_RAD)


def _double(probe, flux, g1, g2, x_as=0.0, y_as=0.0):
    """A profile more concentrated than an exponential, with wider wings (as a Sérsic
    index above 1): two concentric exponentials of one ellipticity, 0.15″ and 0.9″."""
    return (_exp(probe, 0.6 * flux, 0.15, g1, g2, x_as, y_as)
            + _exp(probe, 0.4 * flux, 0.9, g1, g2, x_as, y_as))


def _ml_model(fs, method):
    """The exponential ML model of a lone source at the centre of ``fs``."""
    from radioshear.methods.lensfit.fit import fit_ml, initial_guess

    cells = fs.cells(0.0, 0.0, None)
    p = fit_ml(cells, initial_guess(cells, params=method.params), params=method.params).params
    return SourceModel(p[0], p[1], p[2], p[3], -p[4], p[5])


def test_profile_values_are_the_node_sums_model(tiny_coverage, method):
    """Σ W s² and Σ W d s of :func:`profile_values` equal :func:`node_statistics`'s C and B
    at the same scale lengths and shear."""
    from radioshear.methods.lensfit.field_kernels import profile_values
    from radioshear.methods.lensfit.fit import node_statistics

    probe = _probe(tiny_coverage)
    vis = Visibilities(**{**probe.__dict__, "vis": _exp(probe, 1e-3, 0.4, 0.2, -0.3)})
    cells = FieldSamples.build(vis, method).cells(0.0, 0.0, None)
    t = (2 * math.pi * np.array([0.1, 0.4, 1.6]) * ARCSEC_TO_RAD) ** 2
    s = np.empty((cells.n_cells, t.size))
    profile_values(*cells.arrays()[:6], *cells.alias_arrays(), 0.2, -0.3, t, s)
    ref = node_statistics(cells, cells.data.real, np.array([0.2]), np.array([-0.3]), t[None])
    np.testing.assert_allclose(np.sum(cells.w[:, None] * s * s, 0), ref[1, 0], rtol=1e-10)
    np.testing.assert_allclose(np.sum((cells.w * cells.data.real)[:, None] * s, 0), ref[0, 0],
                               rtol=1e-10)


def test_expansion_removes_most_of_a_non_exponential_residual(tiny_coverage, method):
    """A bright (2 mJy) noise-free double profile: the exponential's residual χ² on the
    facet falls by more than 10× once the expansion is subtracted; an exponential gets no
    expansion (its χ² gain is far below :data:`PROFILE_MIN_DCHI2`)."""
    from radioshear.methods.lensfit.field_profiles import profile_correction, subtract_profile

    probe = _probe(tiny_coverage)
    vis = Visibilities(**{**probe.__dict__, "vis": _double(probe, 2e-3, 0.25, 0.3)})
    fs = FieldSamples.build(vis, method)
    model = _ml_model(fs, method)
    fs.add([model], [-1.0])

    def chi2():
        c = fs.cells(model.l_rad, model.m_rad, None)
        return float(np.sum(c.w * np.abs(c.data) ** 2) + c.scatter)

    before = chi2()
    comps = subtract_profile(fs, model)
    assert comps and before > 1e3
    assert chi2() < before / 10
    vis = Visibilities(**{**probe.__dict__, "vis": _exp(probe, 2e-3, 0.4, 0.25, 0.3)
                          + draw_noise(np.random.default_rng(5), probe.sigma, 1)})
    fs = FieldSamples.build(vis, method)
    model = _ml_model(fs, method)
    fs.add([model], [-1.0])
    assert profile_correction(fs, model) == []


@pytest.mark.parametrize("peel", [True, False])
def test_peeled_seeds_keep_a_faint_neighbour_of_a_bright_source(tiny_coverage, method,
                                                                 monkeypatch, peel):
    """A 40 µJy galaxy 7″ from an elongated 3 mJy double profile, noise included, no
    catalogue fluxes: with the peeled seeds (the default) its flux and shape come out
    right; fitting every first seed at once, it takes a share of the bright source."""
    import radioshear.methods.lensfit.field_seeds as seeds

    monkeypatch.setattr(seeds, "AUTO_SEED_PEEL", peel)
    monkeypatch.setattr(seeds, "AUTO_SEED_ELLIPTICAL", peel)
    probe = _probe(tiny_coverage)
    data = (_double(probe, 3e-3, -0.45, 0.55, 0.0, 7.0) + _exp(probe, 4e-5, 0.25, 0.2, -0.3)
            + draw_noise(np.random.default_rng(11), probe.sigma, 1))
    vis = Visibilities(**{**probe.__dict__, "vis": data})
    lm = np.array([[0.0, 0.0], [0.0, 7.0 * ARCSEC_TO_RAD]])
    faint = fit_field(vis, lm, method=method)[0]
    ok = (faint.flag == 0 and abs(faint.extra["flux_jy"] - 4e-5) < 1e-5
          and abs(faint.e1 - 0.2) < 0.15 and abs(faint.e2 + 0.3) < 0.15)
    assert ok == peel, (faint.flag, faint.extra["flux_jy"], faint.e1, faint.e2)


def test_sweep_order_is_brightest_seed_first(monkeypatch):
    """Decreasing seed flux, sources without a seed last, ties in catalogue order;
    ``"catalogue"`` keeps the catalogue's order."""
    import radioshear.methods.lensfit.field as field

    def m(f):
        return SourceModel(f, -12.0, 0.0, 0.0, 0.0, 0.0)

    models = [m(1e-5), None, m(3e-3), m(1e-5), m(2e-4)]
    assert field.sweep_order(models).tolist() == [2, 4, 0, 3, 1]
    monkeypatch.setattr(field, "SWEEP_ORDER", "catalogue")
    assert field.sweep_order(models).tolist() == [0, 1, 2, 3, 4]


def test_profile_candidate_follows_the_point_source_snr(tiny_coverage, method, monkeypatch):
    """A model is a candidate when flux × sqrt(Σ w) reaches PROFILE_MIN_SNR; None never."""
    import radioshear.methods.lensfit.field_profiles as fp

    probe = _probe(tiny_coverage)
    fs = FieldSamples.build(Visibilities(**{**probe.__dict__, "vis": _exp(probe, 1e-3, 0.4,
                                                                          0.0, 0.0)}), method)
    point_sigma = 1.0 / math.sqrt(float(np.sum(fs.template.w)))  # Jy
    at = fp.PROFILE_MIN_SNR * point_sigma
    assert fp.profile_candidate(fs, SourceModel(1.01 * at, -12.0, 0.0, 0.0, 0.0, 0.0))
    assert not fp.profile_candidate(fs, SourceModel(0.99 * at, -12.0, 0.0, 0.0, 0.0, 0.0))
    assert not fp.profile_candidate(fs, None)
    monkeypatch.setattr(fp, "PROFILE_EXPANSION", False)
    assert fp.subtract_profile(fs, SourceModel(1e3 * at, -12.0, 0.0, 0.0, 0.0, 0.0)) == []
