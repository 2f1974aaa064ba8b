"""The shared battery every shape method must pass, plus MS-CLEAN and the metrics."""

import dataclasses
import functools
import math

import numpy as np
import pytest

from radioshear.config import SimulationConfig, TelescopeConfig
from radioshear.constants import ARCSEC_TO_RAD
from radioshear.errors import ConfigError, Flag
from radioshear.imaging import PSFConvolver
from radioshear.methods import available_methods, flag_names, get_method
from radioshear.methods.registry import method_class
from radioshear.metrics import linear_bias, ols, shape_metrics
from radioshear.observation import Observation, Visibilities, predict_image
from radioshear.simulate import observe
from radioshear.telescope import instrument

#: Noise-free recovery tolerance per method, |ê - g| / |g|.  moments measures the dirty
#: image with the dirty PSF, whose sidelobes HSM's Gaussian-PSF correction cannot remove:
#: it shrinks shapes by ~25 %, which is why the calibrated methods exist.  lensfit fits the
#: visibilities with the exact model of a pixelised exponential (pixel window and nearest
#: aliases) by maximum likelihood: noiseless it recovers g to ~1e-4; 1 % allows for the
#: aliases it drops and GalSim's rendering accuracy.
#: deepshape is a regression trained on noisy sources of the reference configuration (8 h
#: tracks).  A noise-free input is measured at the brightest SNR of its training set
#: (``max_peak_snr``, ≈ 160σ peak), where its validation RMSE per component is 0.03-0.05;
#: the battery's PSF is a 1 h track it never saw, and its estimate is a posterior mean
#: (it shrinks).  25 % (|Δe| < 0.056) is that noise level, not a noise-free promise.
RTOL = {"moments": 0.35, "supercals": 0.05, "lensfit": 0.01, "deepshape": 0.10}

OPTIONS = {"supercals": {"population": "none"}}
G = (0.2, -0.1)


def _rot90(img):
    """Rotate by +90° (x towards y) about pixel [n//2, n//2]: new[y', x'] = old[y, x] with
    (x - c, y - c) = (y' - c, -(x' - c))."""
    n = img.shape[0]
    c = n // 2
    yy, xx = np.mgrid[0:n, 0:n]
    return img[(c - (xx - c)) % n, (c + (yy - c)) % n]


def _track_psf(duration_h, integration_s):
    """The 2N PSF of a track of ``duration_h`` centred on transit, at dec −30°."""
    cfg = SimulationConfig(telescope=TelescopeConfig(duration_h=duration_h,
                                                     integration_s=integration_s,
                                                     hour_angle_start_h=-duration_h / 2))
    obs, _ = observe(np.zeros((128, 128)), dec_rad=np.deg2rad(-30.0), tel=cfg.telescope,
                     img=cfg.imaging, noise_rng=np.random.default_rng(0))
    return obs.psf


@pytest.fixture(scope="module")
def psf2():
    return _track_psf(1.0, 600.0)


def _galaxy(g, flux=1e-4, hlr=0.6):
    import galsim

    im = galsim.ImageD(128, 128, scale=0.143)
    galsim.Exponential(half_light_radius=hlr, flux=flux).shear(g1=g[0], g2=g[1]) \
        .drawImage(image=im, center=im.center)
    return im.array


#: The psf2 fixture's telescope (1 h track, 6 integrations): the visibilities' coverage.
TINY_TEL = TelescopeConfig(duration_h=1.0, integration_s=600.0, hour_angle_start_h=-0.5)


@functools.lru_cache(maxsize=1)
def _coverage():
    inst = instrument(TINY_TEL)
    return inst, inst.coverage(np.deg2rad(-30.0))


def _visibilities(true, noisy, rng):
    """The sky's visibilities on the psf2 coverage (noise σ of the instrument if ``noisy``),
    natural weights, for the methods that fit visibilities."""
    inst, cov = _coverage()
    model = predict_image(true, cov.uvw_m, inst.freq_hz, pixel_scale_rad=0.143 * ARCSEC_TO_RAD,
                          epsilon=1e-7)
    sigma = inst.sigma_rows()
    vis = model.copy()
    if noisy:
        vis += sigma[:, None] * (rng.standard_normal(model.shape)
                                 + 1j * rng.standard_normal(model.shape))
    weight = np.broadcast_to((1.0 / sigma**2)[:, None], model.shape)
    return Visibilities(uvw_m=cov.uvw_m, freq_hz=inst.freq_hz, vis=vis, sigma=sigma,
                        weight=weight, ant1=cov.ant1, ant2=cov.ant2, time_s=cov.time_s,
                        model=model)


def _rot90_vis(vis):
    """The visibilities of the sky rotated by +90° (x towards y): the same values at
    ``k' = R k``, i.e. ``(u, v) -> (v, -u)`` (k = (-u, v) in the (West, North) frame)."""
    uvw = vis.uvw_m
    return dataclasses.replace(vis, uvw_m=np.stack([uvw[:, 1], -uvw[:, 0], uvw[:, 2]], 1))


def _obs(true, psf2, noise=None, rng=None):
    dirty = PSFConvolver(psf2)(true)
    rms = 1e-9
    if noise is not None:
        from scipy.ndimage import gaussian_filter

        field = gaussian_filter(rng.standard_normal(dirty.shape), 1.5)
        dirty = dirty + noise * field / field.std()
        rms = noise
    return Observation(source_id=0, dirty=dirty, psf=psf2, pixel_scale_arcsec=0.143,
                       ra_rad=0.0, dec_rad=-0.5, noise_rms=rms, true_image=true,
                       visibilities=_visibilities(true, noise is not None, rng))


METHODS = [m for m in available_methods() if m in RTOL]


def test_every_builtin_method_is_in_the_battery():
    assert set(available_methods()) >= {"moments", "supercals"}
    missing = set(available_methods()) - set(METHODS)
    assert not missing, f"add {missing} to RTOL"


#: Learned methods, checked for noise-free recovery with the PSF of the observation they
#: were trained on (the reference's 8 h track) rather than psf2's 1 h, 6-integration
#: track.  The shipped three-channel DeepShape reads the dirty image, so it is tied to
#: training-like PSFs: measured 2026-12-13, noise-free error |ê - g| = 0.007 with the
#: 8 h PSF, 0.073 with psf2's (the two-channel model: 0.005 / 0.031); docs/deepshape.md.
TRAINED_ON_SURVEY_PSF = {"deepshape"}


@pytest.fixture(scope="module")
def survey_psf2():
    return _track_psf(8.0, 300.0)


@pytest.mark.parametrize("name", METHODS)
def test_noise_free_recovery(name, psf2, request):
    if name in TRAINED_ON_SURVEY_PSF:
        psf2 = request.getfixturevalue("survey_psf2")
    res = get_method(name, **OPTIONS.get(name, {})).measure(_obs(_galaxy(G), psf2))
    assert res.flag == 0, res.flag_name
    assert math.hypot(res.e1 - G[0], res.e2 - G[1]) < RTOL[name] * math.hypot(*G)
    assert res.seconds > 0 and res.weight > 0


@pytest.mark.parametrize("name", METHODS)
def test_rotation_by_90_degrees_flips_the_ellipticity(name, psf2, request):
    if name in TRAINED_ON_SURVEY_PSF:  # psf2 lies outside its domain: OUTSIDE_DOMAIN
        psf2 = request.getfixturevalue("survey_psf2")
    m = get_method(name, **OPTIONS.get(name, {}))
    rng = np.random.default_rng(4)
    base = _obs(_galaxy(G), psf2, noise=1e-6, rng=rng)
    rot = dataclasses.replace(base, dirty=_rot90(base.dirty), psf=_rot90(base.psf),
                              visibilities=_rot90_vis(base.visibilities))
    a, b = m.measure(base), m.measure(rot)
    assert a.flag == 0 and b.flag == 0
    assert abs(a.e1 + b.e1) < 2e-3 and abs(a.e2 + b.e2) < 2e-3, (a, b)
    assert abs(a.e1) > 0.05  # and the estimate was not trivially zero


#: Garbage only a method that reads the visibilities can see.
VIS_GARBAGE = ("nan_vis", "no_vis")


@pytest.mark.parametrize("name", METHODS)
@pytest.mark.parametrize("garbage", ["nan", "zeros", "noise_only", "bad_psf", "inf_psf",
                                     *VIS_GARBAGE])
def test_garbage_input_is_a_flagged_row(name, garbage, psf2):
    if garbage in VIS_GARBAGE and not method_class(name).needs_visibilities:
        pytest.skip(f"{name} does not read visibilities")
    rng = np.random.default_rng(9)
    obs = _obs(_galaxy(G), psf2)
    if garbage == "nan_vis":
        v = obs.visibilities.vis.copy()
        v[::500] = np.nan
        obs = dataclasses.replace(obs, visibilities=dataclasses.replace(obs.visibilities, vis=v))
    elif garbage == "no_vis":
        obs = dataclasses.replace(obs, visibilities=None)
    elif garbage == "nan":
        d = obs.dirty.copy()
        d[3, 5] = np.nan
        obs = dataclasses.replace(obs, dirty=d)
    elif garbage == "zeros":
        vz = dataclasses.replace(obs.visibilities, vis=np.zeros_like(obs.visibilities.vis))
        obs = dataclasses.replace(obs, dirty=np.zeros_like(obs.dirty), noise_rms=1e-6,
                                  visibilities=vz)
    elif garbage == "noise_only":
        obs = _obs(np.zeros((128, 128)), psf2, noise=1e-6, rng=rng)
    elif garbage == "bad_psf":
        obs = dataclasses.replace(obs, psf=obs.psf[:10, :10])
    else:
        p = obs.psf.copy()
        p[0, 0] = np.inf
        obs = dataclasses.replace(obs, psf=p)
    res = get_method(name, **OPTIONS.get(name, {})).measure(obs)
    assert res.flag != 0, (garbage, res)
    assert res.weight == 0 and flag_names(res.flag) != "OK"


def test_unknown_method_and_bad_options():
    with pytest.raises(ConfigError, match="^method = "):
        get_method("nonesuch")
    with pytest.raises(ConfigError, match="moments.estimator"):
        get_method("moments", estimator="XYZ")
    with pytest.raises(ConfigError, match="supercals.population"):
        get_method("supercals", population="/no/such/calibration.json")
    with pytest.raises(ConfigError, match="supercals.grid"):  # (0.8, 0.8) has |g| > 1
        get_method("supercals", population="none", grid=(0.0, 0.8))


def test_flag_names():
    assert flag_names(0) == "OK"
    assert flag_names(Flag.NO_SIGNAL | Flag.NON_FINITE) == "NO_SIGNAL|NON_FINITE"


# --- MS-CLEAN ----------------------------------------------------------------------------
def test_msclean_recovers_a_point_source(psf2):
    from radioshear.deconvolution import msclean

    true = np.zeros((128, 128))
    true[66, 61] = 5e-5
    res = msclean(PSFConvolver(psf2)(true), psf2, noise_rms=1e-8)
    assert res.model.sum() == pytest.approx(5e-5, rel=0.01)
    assert np.unravel_index(res.model.argmax(), res.model.shape) == (66, 61)
    assert np.abs(res.residual).max() < 0.02 * 5e-5
    assert res.restored.max() == pytest.approx(5e-5, rel=0.02)  # peak 1 beam: Jy/beam


def test_msclean_extended_source_flux_and_residual(psf2):
    from radioshear.deconvolution import msclean

    true = _galaxy((0.1, 0.2), flux=1e-4, hlr=0.8)
    dirty = PSFConvolver(psf2)(true)
    res = msclean(dirty, psf2, noise_rms=1e-8)
    assert res.model.sum() == pytest.approx(1e-4, rel=0.03)
    assert np.abs(res.residual).max() < 0.05 * np.abs(dirty).max()
    assert res.n_iter > 10 and res.n_major >= 1


def test_clean_beam_fit_recovers_a_gaussian():
    from radioshear.deconvolution import CleanBeam, fit_clean_beam

    beam = CleanBeam(2.5, 1.6, 0.4)
    got = fit_clean_beam(beam.image(128))
    assert got.sigma_major == pytest.approx(2.5, rel=1e-3)
    assert got.sigma_minor == pytest.approx(1.6, rel=1e-3)
    assert got.theta == pytest.approx(0.4, abs=1e-3)


# --- metrics -----------------------------------------------------------------------------
def test_linear_bias_recovers_known_m_and_c():
    rng = np.random.default_rng(1)
    e = rng.normal(0, 0.2, 20000)
    est = (1 + 0.03) * e - 0.002 + rng.normal(0, 0.05, e.size)
    fit = linear_bias(e, est)
    assert abs(fit["m"] - 0.03) < 4 * fit["m_err"] and fit["m_err"] < 0.002
    assert abs(fit["c"] + 0.002) < 4 * fit["c_err"]


def test_ols_against_polyfit_and_the_textbook_errors():
    rng = np.random.default_rng(3)
    x = rng.normal(0, 0.3, (4, 2, 50))
    y = 0.7 + 1.3 * x + rng.normal(0, 0.1, x.shape)
    b, a, b_err, a_err = ols(x, y)
    assert b.shape == a.shape == b_err.shape == a_err.shape == (4, 2)
    for i in np.ndindex(4, 2):
        (pb, pa), cov = np.polyfit(x[i], y[i], 1, cov="unscaled")
        res = y[i] - pa - pb * x[i]
        s2 = res @ res / (x.shape[-1] - 2)
        np.testing.assert_allclose([b[i], a[i]], [pb, pa], rtol=1e-12)
        np.testing.assert_allclose([b_err[i], a_err[i]], np.sqrt(s2 * np.diag(cov)),
                                   rtol=1e-10)


def test_linear_bias_is_ols_of_the_residual():
    rng = np.random.default_rng(4)
    g = rng.normal(0, 0.3, 200)
    e = 1.02 * g + 0.001 + rng.normal(0, 0.05, g.size)
    fit = linear_bias(g, e)
    want = ols(g, e - g)
    assert [fit[k] for k in ("m", "c", "m_err", "c_err")] == [float(v) for v in want]
    assert all(np.isnan(v) for v in linear_bias(g[:2], e[:2]).values())
    _, _, b_err, a_err = ols(g[:2], e[:2])
    assert np.isnan(b_err) and np.isnan(a_err)


def test_shape_metrics_against_numpy():
    rng = np.random.default_rng(2)
    t = rng.normal(0, 0.2, (500, 2))
    e = t + rng.normal(0, 0.05, t.shape)
    flags = np.zeros(500, int)
    flags[:10] = 2
    e[:10] = np.nan
    m = shape_metrics(t, e, flags, np.full(500, 0.1))
    ok = slice(10, None)
    assert m["rmse"][0] == pytest.approx(np.sqrt(np.mean((e[ok, 0] - t[ok, 0]) ** 2)))
    assert m["pearson"][1] == pytest.approx(np.corrcoef(e[ok, 1], t[ok, 1])[0, 1])
    assert m["resolved_fraction"] == pytest.approx(0.98)
    assert m["time_per_source_s"] == pytest.approx(0.1)


# --- validated domains (issue 13, case 10) -----------------------------------------------

def test_direct_methods_have_no_trained_domain():
    from radioshear.methods.domain import NO_DOMAIN

    for name in ("moments", "lensfit"):
        assert method_class(name).domain is NO_DOMAIN and not NO_DOMAIN.trained
    assert get_method("supercals", population="none").domain.trained is False


def test_supercals_flags_a_calibration_made_for_another_population(tmp_path, survey_psf2):
    import json

    from radioshear.errors import Flag
    from radioshear.methods.supercals import DEFAULT_CALIBRATION, load_calibration

    obs = _obs(_galaxy(G, flux=1e-4), survey_psf2, noise=2e-6, rng=np.random.default_rng(3))
    shipped = get_method("supercals")
    assert shipped.domain.trained and shipped.domain.psf is not None
    ok = shipped.measure(obs)
    assert ok.flag == 0, (ok.flag_name, ok.reason)
    cal = load_calibration("default")
    bright = json.loads(json.dumps(cal))
    bright["dataset_config"]["population"].update(flux_min_ujy=2000.0, flux_max_ujy=8000.0)
    path = tmp_path / "bright.json"
    path.write_text(json.dumps(bright))
    res = get_method("supercals", population=str(path)).measure(obs)
    assert res.flag == Flag.OUTSIDE_DOMAIN and "measured flux" in res.reason
    assert (res.e1, res.e2, res.weight) == (ok.e1, ok.e2, ok.weight)  # values unchanged
    assert DEFAULT_CALIBRATION.endswith(".json")
    # the shipped calibration on a 1 h track's PSF: outside (m, c were fitted on 8 h tracks)
    short = get_method("supercals").measure(_obs(_galaxy(G), _track_psf(1.0, 600.0),
                                                 noise=2e-6, rng=np.random.default_rng(3)))
    assert short.flag & Flag.OUTSIDE_DOMAIN and "PSF" in short.reason
