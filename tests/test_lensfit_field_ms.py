"""The fast lensfit field path (FieldSamples, fit_field, fit_field_ms) on small fields.

A 1 h track (the ``tiny_cfg`` of conftest: 116k rows), three or four exponential discs
20-40″ apart; the old path (``fit_field_reference``) is the reference.
"""

import dataclasses
import math

import numpy as np
import pytest

from radioshear.constants import ARCSEC_TO_RAD
from radioshear.errors import ConfigError, DataError, MeasurementSetError, RadioshearError
from radioshear.methods.lensfit import (
    FieldSamples,
    LensFit,
    SourceModel,
    fit_field,
    fit_field_ms,
    fit_field_reference,
    predict_source,
    radec_to_lm,
)
from radioshear.methods.lensfit.cells import shear_quadratic_form
from radioshear.observation import Observation, Visibilities, draw_noise

GALS = [(1.5e-4, 0.35, 0.2, -0.1), (2e-4, 0.5, -0.15, 0.25), (1.2e-4, 0.4, 0.05, 0.3),
        (1e-4, 0.3, -0.25, -0.05)]  # flux Jy, scale length ″, g1, g2
OFFSETS = [(25.0, 0.0), (-15.0, 20.0), (0.0, -30.0), (-30.0, -20.0)]  # ″ West, North
CENTRE = (1.0, -0.5)  # ra0, dec0 of the MS test, radians


def _lm(x_as, y_as):
    return -x_as * ARCSEC_TO_RAD, y_as * ARCSEC_TO_RAD


def _field(tiny_coverage, n=3, noise=True, seed=3):
    """Visibilities of ``n`` discs (w-term included) plus radiometer noise; positions."""
    inst, c = tiny_coverage
    sigma = inst.sigma_rows()
    vis = Visibilities(uvw_m=c.uvw_m, freq_hz=inst.freq_hz,
                       vis=np.zeros((c.nrow, 1), np.complex128), sigma=sigma, ant1=c.ant1,
                       ant2=c.ant2, time_s=c.time_s)
    data = draw_noise(np.random.default_rng(seed), sigma, 1) if noise else 0.0
    lm = []
    for (flux, alpha, g1, g2), (x, y) in zip(GALS[:n], OFFSETS[:n], strict=True):
        l_, m_ = _lm(x, y)
        data = data + predict_source(vis, np.array([flux, math.log(alpha * ARCSEC_TO_RAD),
                                                    g1, g2, 0, 0]), l_, m_)
        lm.append((l_, m_))
    cat = {"flux_jy": np.array([g[0] for g in GALS[:n]]),
           "scale_arcsec": np.array([g[1] for g in GALS[:n]])}
    return dataclasses.replace(vis, vis=data), np.array(lm), cat


@pytest.fixture(scope="module")
def method():
    return LensFit(pixel_window=None)


# --- FieldSamples: the facet equals reduce_visibilities --------------------------------------
def _by_centroid(c):
    """Cell order by centroid (FieldSamples stores cells by distance from the origin)."""
    return np.lexsort((np.round(c.v, 6), np.round(c.u, 6)))


@pytest.mark.parametrize("pixel", [None, 0.05])
def test_cells_equal_reduce_visibilities(tiny_coverage, method, pixel):
    """The vectorised kernels (no pixel window) and the general loop (a window)."""
    vis, lm, cat = _field(tiny_coverage)
    pixel_rad = None if pixel is None else pixel * ARCSEC_TO_RAD
    fs = FieldSamples.build(vis, method, pixel_rad)
    assert fs.template.n_cells == fs.n_cells
    own = SourceModel.round(cat["flux_jy"][1], cat["scale_arcsec"][1], *lm[1])
    fs.swap(None, own)
    for centre in (lm[1], lm[1] + np.array([2e-7, -1e-7])):  # centred and off centre
        c = fs.cells(*centre, own)
        ref = method.reduce(vis, l0=centre[0], m0=centre[1], pixel_rad=pixel_rad)
        assert c.n_cells == ref.n_cells and c.n_used == ref.n_used == vis.vis.size
        i, j = _by_centroid(c), _by_centroid(ref)
        for k in ("u", "v", "cuu", "cuv", "cvv", "w", "pw"):
            np.testing.assert_allclose(getattr(c, k)[i], getattr(ref, k)[j], rtol=1e-12,
                                       atol=1e-9)
        # single-precision residual and uvw: 1e-6 of the largest cell value
        scale = np.max(np.abs(ref.data))
        np.testing.assert_allclose(c.data[i], ref.data[j], rtol=0, atol=1e-6 * scale)
        assert c.scatter == pytest.approx(ref.scatter, rel=1e-5)


def test_signal_cells_are_a_prefix_with_the_raw_chi2(tiny_coverage, method):
    """A facet on a model's signal cells: the same cell data there, ``χ² + scatter`` of a
    zero model the same as on every cell, and the cells left out hold ≤ CELL_BUDGET."""
    from radioshear.methods.lensfit.field_samples import CELL_BUDGET

    vis, lm, cat = _field(tiny_coverage)
    fs = FieldSamples.build(vis, method)
    own = SourceModel(2e-4, math.log(0.5 * ARCSEC_TO_RAD), 0.15, 0.25, *lm[1])
    fs.swap(None, own)
    k = fs.signal_cells(own, 1.5)
    assert 1 < k < fs.n_cells and fs.signal_cells(own, 1.0) <= k
    full, part = fs.cells(*lm[1], own), fs.cells(*lm[1], own, k)
    assert part.n_cells == k and part.n_used == full.n_used
    np.testing.assert_allclose(part.data, full.data[:k], rtol=1e-12)
    raw = np.sum(full.w * np.abs(full.data) ** 2) + full.scatter
    assert np.sum(part.w * np.abs(part.data) ** 2) + part.scatter == pytest.approx(raw,
                                                                                   rel=1e-5)
    a, b, c = shear_quadratic_form(own.g1, own.g2)
    t = (2 * math.pi * math.exp(own.ln_alpha) / 1.5) ** 2
    tpl = fs.template
    f = own.flux_jy / (1 + t * (a * tpl.u**2 + b * tpl.v**2 + c * tpl.u * tpl.v)) ** 1.5
    assert np.sum((tpl.w * f * f)[k:]) <= CELL_BUDGET < np.sum((tpl.w * f * f)[k - 1:])


def test_swap_subtracts_predict_source(tiny_coverage, method):
    """A swapped-in model: its visibilities (predict_source) subtracted on its signal
    cells, in cell space (the samples are sorted); what it leaves on the other cells is
    within the budget; swapped out again, the residual is back."""
    from radioshear.methods.lensfit.field_samples import CELL_BUDGET

    vis, lm, _ = _field(tiny_coverage, noise=False)
    fs = FieldSamples.build(vis, method)
    before = fs.resid.copy()
    m = SourceModel(2e-4, math.log(0.4 * ARCSEC_TO_RAD), 0.2, -0.3, *lm[2])
    c0 = fs.cells(*lm[2], None)
    fs.swap(None, m)
    c1 = fs.cells(*lm[2], None)
    pred = predict_source(vis, np.array([m.flux_jy, m.ln_alpha, m.g1, m.g2, 0, 0]),
                          m.l_rad, m.m_rad)
    ref = method.reduce(dataclasses.replace(vis, vis=pred), l0=lm[2][0], m0=lm[2][1])
    i, j = _by_centroid(c0), _by_centroid(ref)
    k = fs.signal_cells(m)
    inner = np.zeros(c0.n_cells, bool)
    inner[:k] = True
    delta, want = (c0.data - c1.data)[i], ref.data[j]
    np.testing.assert_allclose(delta[inner[i]], want[inner[i]], rtol=0,
                               atol=1e-5 * np.max(np.abs(want)))
    assert np.all(delta[~inner[i]] == 0)
    assert np.sum(c0.w[i][~inner[i]] * np.abs(want[~inner[i]]) ** 2) <= 2 * CELL_BUDGET
    fs.swap(m, None)
    np.testing.assert_allclose(fs.resid, before, rtol=0, atol=1e-6 * np.max(np.abs(before)))


# --- fit_field against the old path -------------------------------------------------------
@pytest.fixture(scope="module")
def converged_reference(tiny_coverage, method):
    vis, lm, _ = _field(tiny_coverage, n=4)
    return fit_field_reference(vis, lm, method=method, n_iter=8)


@pytest.mark.parametrize("seeded,n_iter", [(False, 8), (True, 3)])
def test_fast_path_matches_the_reference(tiny_coverage, method, converged_reference, seeded,
                                         n_iter):
    """Converged fields: the same shapes within 0.01 σ (the facets differ only in their
    centre -- the fitted position rather than the catalogue's -- and single precision;
    measured 0.003 σ).  Seeded, three sweeps suffice."""
    vis, lm, cat = _field(tiny_coverage, n=4)
    fast = fit_field(vis, lm, method=method, n_iter=n_iter, **(cat if seeded else {}))
    for a, b in zip(fast, converged_reference, strict=True):
        assert a.flag == b.flag == 0
        assert abs(a.e1 - b.e1) < 0.01 * b.e1_err and abs(a.e2 - b.e2) < 0.01 * b.e2_err
        assert a.extra["e1_mean"] == pytest.approx(b.extra["e1_mean"], abs=0.01 * b.e1_err)
        assert a.extra["l_rad"] == pytest.approx(b.extra["l_rad"], abs=1e-3 * ARCSEC_TO_RAD)
        assert a.seconds > 0


def test_noiseless_field_recovers_the_shapes(tiny_coverage, method):
    vis, lm, cat = _field(tiny_coverage, n=4, noise=False)
    for kw in ({}, cat):
        res = fit_field(vis, lm + 0.01 * ARCSEC_TO_RAD, method=method, n_iter=4, **kw)
        for r, g in zip(res, GALS, strict=True):
            assert abs(r.e1 - g[2]) < 1e-3 and abs(r.e2 - g[3]) < 1e-3


def test_single_seeded_pass_is_close(tiny_coverage, method):
    """One sweep on the seeded residual: within 1 σ of the converged shapes here."""
    vis, lm, cat = _field(tiny_coverage, n=4)
    one = fit_field(vis, lm, method=method, **cat, n_iter=1)
    conv = fit_field(vis, lm, method=method, **cat, n_iter=4)
    d = [max(abs(a.e1 - b.e1) / b.e1_err, abs(a.e2 - b.e2) / b.e2_err)
         for a, b in zip(one, conv, strict=True)]
    assert max(d) < 1.0
    assert all(r.extra["ml_iterations"] >= 1 for r in one)


# --- a Measurement Set, read once ----------------------------------------------------------
def test_measurement_set_read_once(tiny_cfg, tiny_coverage, method, tmp_path, monkeypatch):
    ms = pytest.importorskip("radioshear.io.ms")
    from radioshear.io.ms import read_lensfit as ms_read

    vis, lm, cat = _field(tiny_coverage, n=3)
    obs = Observation(source_id=0, dirty=np.zeros((1, 1)), psf=np.zeros((2, 2)),
                      pixel_scale_arcsec=1.0, ra_rad=CENTRE[0], dec_rad=CENTRE[1],
                      noise_rms=0.0, visibilities=vis)
    path = ms.write_ms(tmp_path / "field.ms", obs, telescope=tiny_cfg.telescope)
    n_reads = []
    real = ms_read._read_columns
    monkeypatch.setattr(ms_read, "_read_columns", lambda *a: n_reads.append(1) or real(*a))
    # (ra, dec) of the positions
    l_, m_ = lm.T
    n_ = np.sqrt(1 - l_ * l_ - m_ * m_)
    dec = np.arcsin(m_ * math.cos(CENTRE[1]) + n_ * math.sin(CENTRE[1]))
    ra = CENTRE[0] + np.arctan2(l_, n_ * math.cos(CENTRE[1]) - m_ * math.sin(CENTRE[1]))
    np.testing.assert_allclose(np.stack(radec_to_lm(ra, dec, *CENTRE), 1), lm, atol=1e-15)
    res = fit_field_ms(path, np.stack([ra, dec], 1), method=method, **cat)
    assert len(n_reads) == 1
    mem = fit_field(vis, lm, method=method, **cat)
    for a, b in zip(res, mem, strict=True):  # DATA is complex64 in the MS
        assert a.e1 == pytest.approx(b.e1, abs=1e-3 * b.e1_err)
        assert a.e2 == pytest.approx(b.e2, abs=1e-3 * b.e2_err)
    # bad input is refused before the MS is read
    with pytest.raises(ConfigError, match="fit_field.sources"):
        fit_field_ms(path, [(1.0,)], method=method)
    with pytest.raises(ConfigError, match="fit_field.flux_jy"):
        fit_field_ms(path, np.stack([ra, dec], 1), method=method, flux_jy=[1e-4],
                     scale_arcsec=[0.3, 0.3, 0.3])
    assert len(n_reads) == 1
    with pytest.raises(MeasurementSetError, match="no such Measurement Set"):
        fit_field_ms(tmp_path / "absent.ms", np.stack([ra, dec], 1), method=method)


# --- bad input ------------------------------------------------------------------------------
@pytest.mark.parametrize("kw,name", [
    ({"n_iter": 0}, "fit_field.n_iter"), ({"n_iter": True}, "fit_field.n_iter"),
    ({"n_iter": 1.5}, "fit_field.n_iter"),
    ({"flux_jy": [1e-4, 1e-4, 1e-4]}, "fit_field.scale_arcsec"),
    ({"flux_jy": [1e-4, -1e-4, 1e-4], "scale_arcsec": [0.3] * 3}, "fit_field.flux_jy"),
    ({"flux_jy": [1e-4] * 3, "scale_arcsec": [0.3, np.nan, 0.3]}, "fit_field.scale_arcsec"),
    ({"flux_jy": "bright", "scale_arcsec": [0.3] * 3}, "fit_field.flux_jy"),
    ({"method": "lensfit"}, "fit_field.method"),
])
def test_bad_options(tiny_coverage, kw, name):
    vis, lm, _ = _field(tiny_coverage, noise=False)
    with pytest.raises(ConfigError, match=name) as info:
        fit_field(vis, lm, **kw)
    assert isinstance(info.value, RadioshearError)


@pytest.mark.parametrize("sources", [[], [[0.0, np.nan]], "abc", [[0.0, 0.0, 0.0]]])
def test_bad_sources(tiny_coverage, sources):
    vis, _, _ = _field(tiny_coverage, noise=False)
    with pytest.raises(ConfigError, match="fit_field.sources"):
        fit_field(vis, sources)


def test_unusable_visibilities(tiny_coverage, method):
    vis, lm, _ = _field(tiny_coverage, noise=False)
    flagged = dataclasses.replace(vis, sigma=np.full(vis.nrow, np.inf))
    with pytest.raises(DataError, match="none of the"):
        fit_field(flagged, lm, method=method)
    with pytest.raises(DataError, match="do not match"):
        fit_field(dataclasses.replace(vis, vis=vis.vis[:-1]), lm, method=method)


def test_zero_sigma_is_named(tiny_cfg, tiny_coverage, tmp_path):
    """A Measurement Set whose noise column is all zero (RadioLensfit2's simulator writes
    SIGMA = 0) is refused with the column's name, not as 'every visibility is flagged'."""
    ms = pytest.importorskip("radioshear.io.ms")
    from casacore import tables as ct

    vis, _, _ = _field(tiny_coverage, n=1, noise=False)
    obs = Observation(source_id=0, dirty=np.zeros((1, 1)), psf=np.zeros((2, 2)),
                      pixel_scale_arcsec=1.0, ra_rad=CENTRE[0], dec_rad=CENTRE[1],
                      noise_rms=0.0, visibilities=vis)
    path = ms.write_ms(tmp_path / "zero.ms", obs, telescope=tiny_cfg.telescope)
    with ct.table(str(path), readonly=False, ack=False) as t:
        t.putcol("SIGMA_SPECTRUM", np.zeros((t.nrows(), 1, 1), np.float32))
    for read in (ms.read_ms, ms.read_ms_lensfit):
        with pytest.raises(MeasurementSetError,
                           match="column SIGMA_SPECTRUM gives no positive"):
            read(path)


def test_lensfit_reader_matches_read_ms(tiny_cfg, tiny_coverage, tmp_path):
    """read_ms_lensfit: the rows, flags, uvw and σ of read_ms, the data rounded to single
    precision; flagged rows, a flagged visibility and an autocorrelation included."""
    ms = pytest.importorskip("radioshear.io.ms")
    from casacore import tables as ct

    vis, _, _ = _field(tiny_coverage, n=2)
    obs = Observation(source_id=0, dirty=np.zeros((1, 1)), psf=np.zeros((2, 2)),
                      pixel_scale_arcsec=1.0, ra_rad=CENTRE[0], dec_rad=CENTRE[1],
                      noise_rms=0.0, visibilities=vis)
    path = ms.write_ms(tmp_path / "f.ms", obs, telescope=tiny_cfg.telescope)
    with ct.table(str(path), readonly=False, ack=False) as t:
        flag_row = t.getcol("FLAG_ROW")
        flag_row[5:9] = True
        t.putcol("FLAG_ROW", flag_row)
        flag = t.getcol("FLAG")
        flag[20] = True
        t.putcol("FLAG", flag)
        t.putcell("ANTENNA2", 30, t.getcell("ANTENNA1", 30))
    a, b = ms.read_ms(path), ms.read_ms_lensfit(path)
    va, vb = a.visibilities, b.visibilities
    assert vb.vis.dtype == np.complex64 and vb.sigma.dtype == np.float32
    assert vb.vis.shape == va.vis.shape == (vis.nrow - 6, 1)
    np.testing.assert_array_equal(vb.uvw_m, va.uvw_m)
    np.testing.assert_array_equal(vb.flag, va.flag)
    np.testing.assert_array_equal(vb.sigma, va.sigma.astype(np.float32))
    np.testing.assert_array_equal(vb.vis, va.vis.astype(np.complex64))
    assert (b.ra_rad, b.dec_rad) == (a.ra_rad, a.dec_rad)


def test_lensfit_reader_refuses_what_read_ms_refuses(tiny_cfg, tiny_coverage, tmp_path):
    """UVW all on one line, or every row flagged: the errors of read_ms."""
    ms = pytest.importorskip("radioshear.io.ms")
    from casacore import tables as ct

    vis, _, _ = _field(tiny_coverage, n=1)
    obs = Observation(source_id=0, dirty=np.zeros((1, 1)), psf=np.zeros((2, 2)),
                      pixel_scale_arcsec=1.0, ra_rad=CENTRE[0], dec_rad=CENTRE[1],
                      noise_rms=0.0, visibilities=vis)
    path = ms.write_ms(tmp_path / "line.ms", obs, telescope=tiny_cfg.telescope)
    with ct.table(str(path), readonly=False, ack=False) as t:
        uvw = t.getcol("UVW")
        uvw[:, 1] = 0.5 * uvw[:, 0]
        t.putcol("UVW", uvw)
    for read in (ms.read_ms, ms.read_ms_lensfit):
        with pytest.raises(MeasurementSetError, match="one line"):
            read(path)
    with ct.table(str(path), readonly=False, ack=False) as t:
        t.putcol("FLAG_ROW", np.ones(t.nrows(), bool))
    for read in (ms.read_ms, ms.read_ms_lensfit):
        with pytest.raises(MeasurementSetError, match="every visibility"):
            read(path)


def test_pixel_window_path_matches_the_reference(tiny_coverage):
    """With a pixel window (the general loops, alias terms in the signal cells): the
    shapes of the old path within 0.02 σ."""
    pw = LensFit(pixel_window=0.1)
    vis, lm, cat = _field(tiny_coverage, n=3)
    fast = fit_field(vis, lm, method=pw, n_iter=4, **cat)
    ref = fit_field_reference(vis, lm, method=pw, n_iter=4)
    for a, b in zip(fast, ref, strict=True):
        assert a.flag == b.flag == 0
        assert abs(a.e1 - b.e1) < 0.02 * b.e1_err and abs(a.e2 - b.e2) < 0.02 * b.e2_err


def test_auto_seeds_keep_a_close_neighbour_from_being_swallowed(tiny_cfg, tiny_coverage):
    """Two noise-free exponentials 13″ apart on the 1 h track, no catalogue fluxes or
    sizes: with the data's own round seeds (the default) both shapes are recovered; from
    an empty sky model (auto_seed=False) the first fit swallows its neighbour."""
    import math

    from radioshear.constants import ARCSEC_TO_RAD
    from radioshear.methods import get_method
    from radioshear.methods.lensfit import fit_field, predict_source
    from radioshear.observation import Visibilities

    inst, cov = tiny_coverage
    n = cov.uvw_m.shape[0]
    probe = Visibilities(uvw_m=cov.uvw_m, freq_hz=inst.freq_hz,
                         vis=np.zeros((n, len(inst.freq_hz)), complex),
                         sigma=inst.sigma_rows(), ant1=np.zeros(n, np.int32),
                         ant2=np.ones(n, np.int32), time_s=np.zeros(n))
    lm = np.array([[0.0, 0.0], [12 * ARCSEC_TO_RAD, 6 * ARCSEC_TO_RAD]])
    truth = [(2e-4, 0.5, 0.3, -0.1), (3e-4, 0.4, -0.2, 0.25)]
    data = sum(predict_source(probe, np.array([f, math.log(a * ARCSEC_TO_RAD), g1, g2, 0, 0]),
                              l0, m0) for (l0, m0), (f, a, g1, g2) in zip(lm, truth, strict=True))
    vis = Visibilities(uvw_m=cov.uvw_m, freq_hz=inst.freq_hz, vis=data,
                       sigma=inst.sigma_rows(), ant1=probe.ant1, ant2=probe.ant2,
                       time_s=probe.time_s)
    lf = get_method("lensfit", pixel_window=None)
    auto = fit_field(vis, lm, method=lf)
    empty = fit_field(vis, lm, method=lf, auto_seed=False)
    for r, (_, _, g1, g2) in zip(auto, truth, strict=True):
        assert r.flag == 0 and abs(r.e1 - g1) < 1e-2 and abs(r.e2 - g2) < 1e-2
    assert max(abs(r.e1 - t[2]) + abs(r.e2 - t[3]) for r, t in zip(empty, truth, strict=True)) > 0.1


def test_field_fit_without_extras_reports_the_same(tiny_cfg, tiny_coverage):
    """extras=False (what `measure` writes needs no posterior) gives the same e, errors,
    weight and flag as the full fit, and no posterior numbers."""
    import math

    from radioshear.constants import ARCSEC_TO_RAD
    from radioshear.methods import get_method
    from radioshear.methods.lensfit import fit_field, predict_source
    from radioshear.observation import Visibilities

    inst, cov = tiny_coverage
    n = cov.uvw_m.shape[0]
    probe = Visibilities(uvw_m=cov.uvw_m, freq_hz=inst.freq_hz,
                         vis=np.zeros((n, len(inst.freq_hz)), complex),
                         sigma=inst.sigma_rows(), ant1=np.zeros(n, np.int32),
                         ant2=np.ones(n, np.int32), time_s=np.zeros(n))
    lm = np.array([[0.0, 0.0], [30 * ARCSEC_TO_RAD, -20 * ARCSEC_TO_RAD]])
    rng = np.random.default_rng(9)
    data = sum(predict_source(probe, np.array([3e-4, math.log(0.5 * ARCSEC_TO_RAD), g1, g2,
                                               0, 0]), l0, m0)
               for (l0, m0), (g1, g2) in zip(lm, [(0.2, -0.1), (-0.1, 0.3)], strict=True))
    sig = inst.sigma_rows()[:, None]
    data = data + sig * (rng.normal(size=data.shape) + 1j * rng.normal(size=data.shape))
    vis = Visibilities(**{**probe.__dict__, "vis": data})
    lf = get_method("lensfit", pixel_window=None)
    full = fit_field(vis, lm, method=lf)
    lean = fit_field(vis, lm, method=lf, extras=False)
    for a, b in zip(full, lean, strict=True):
        assert (a.e1, a.e2, a.e1_err, a.e2_err, a.weight, a.flag) == \
            (b.e1, b.e2, b.e1_err, b.e2_err, b.weight, b.flag)
        assert "e1_mean" in a.extra and "e1_mean" not in b.extra


# --- threads: the same bits for any number ----------------------------------------------

_TWO_THREADS = pytest.mark.skipif(
    __import__("numba").config.NUMBA_NUM_THREADS < 2,
    reason="numba has one thread here (NUMBA_NUM_THREADS), so 1 and 2 cannot differ")


@_TWO_THREADS
def test_sample_kernels_are_the_same_bits_on_two_threads():
    """Every prefix length, model count and share edge of the threaded loops: a sample's
    result does not depend on which thread's share (vector body or remainder) it is in."""
    from radioshear.methods.lensfit.field_facets import (
        add_models,
        field_threads,
        rotate_samples,
        sum_cells,
    )

    rng = np.random.default_rng(20261215)
    n = 200_003
    resid = (rng.normal(size=n) + 1j * rng.normal(size=n)).astype(np.complex64) * 1e-3
    wt = rng.uniform(0.5, 2.0, n).astype(np.float32) * 1e6
    iuvw = rng.integers(-2**30, 2**30, (3, n)).astype(np.int32)
    q, fold = np.array([7e-4, 7e-4, 1e-4]), rng.random(n) < 0.5
    ptr = np.concatenate([[0], np.sort(rng.integers(0, n, 500)), [n]]).astype(np.int64)
    runs = []
    for threads in (1, 2):
        got, r2 = [], np.random.default_rng(7)  # the same trials on each thread count
        with field_threads(threads):
            for _ in range(8):
                facet = r2.normal(size=3) * 1e-3 * q
                own = np.array([1e-4, r2.uniform(1e-12, 1e-10), 1.1, 0.9, 0.05])
                own_dir = r2.normal(size=3) * 1e-7 * q
                n_own, stop, c2 = (int(x) for x in r2.integers(n // 3, n, 3))
                tmp = np.zeros((3, n), np.float32)
                rotate_samples(resid, wt, iuvw, q, fold, facet, own, own_dir, n_own, stop, tmp)
                out = np.zeros((501, 3))
                sum_cells(ptr, 400, tmp, out)
                res = resid.copy()
                add_models(res, iuvw, q, np.array([own, own * [-1, 2, 1, 1, 1]]),
                           np.array([facet, own_dir]), np.array([stop, c2], np.int64))
                got.append((tmp, out, res))
        runs.append(got)
    for one, two in zip(*runs, strict=True):
        for a, b in zip(one, two, strict=True):
            np.testing.assert_array_equal(a, b)
    assert np.any(runs[0][0][0] != 0) and np.any(runs[0][0][2] != resid)  # not a no-op


@_TWO_THREADS
def test_fit_field_is_the_same_bits_on_two_threads(tiny_coverage, method):
    vis, lm, _ = _field(tiny_coverage, n=3)
    one, two = (fit_field(vis, lm, method=method, threads=t) for t in (1, 2))
    for a, b in zip(one, two, strict=True):
        assert (a.e1, a.e2, a.e1_err, a.e2_err, a.flag) == (b.e1, b.e2, b.e1_err, b.e2_err,
                                                            b.flag)


@pytest.mark.parametrize("threads", [0, -1, 1.5, True, "2"])
def test_bad_threads(tiny_coverage, threads):
    vis, lm, _ = _field(tiny_coverage, noise=False)
    with pytest.raises(ConfigError, match="fit_field.threads"):
        fit_field(vis, lm, threads=threads)
