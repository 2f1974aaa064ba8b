"""`radioshear measure FIELD.ms --catalog CAT.fits --out SHAPES.fits`: a field of the tiny
track (three exponential discs 20-40″ apart, noise-free), measured from its MS."""

import math
from pathlib import Path

import numpy as np
import pytest
from astropy.table import Table

from radioshear.cli import main
from radioshear.constants import ARCSEC_TO_RAD
from radioshear.methods.lensfit import predict_source
from radioshear.observation import Observation, Visibilities

GALS = [(1.5e-4, 0.35, 0.2, -0.1), (2e-4, 0.5, -0.15, 0.25), (1.2e-4, 0.4, 0.05, 0.3)]
OFFSETS = [(25.0, 0.0), (-15.0, 20.0), (0.0, -30.0)]  # ″ West, North
CENTRE = (1.0, -0.5)


@pytest.fixture(scope="module")
def field(tiny_cfg, tiny_coverage, tmp_path_factory):
    return make_field(tiny_cfg, tiny_coverage, tmp_path_factory.mktemp("field"))


def make_field(tiny_cfg, tiny_coverage, root):
    """``(field.ms, cat.fits, root)``: the three discs written under ``root``."""
    from radioshear.io import ms

    inst, c = tiny_coverage
    vis = Visibilities(uvw_m=c.uvw_m, freq_hz=inst.freq_hz,
                       vis=np.zeros((c.nrow, 1), np.complex128), sigma=inst.sigma_rows(),
                       ant1=c.ant1, ant2=c.ant2, time_s=c.time_s)
    data, ra, dec = 0.0, [], []
    for (flux, alpha, g1, g2), (x, y) in zip(GALS, OFFSETS, strict=True):
        l_, m_ = -x * ARCSEC_TO_RAD, y * ARCSEC_TO_RAD
        data = data + predict_source(vis, np.array([flux, math.log(alpha * ARCSEC_TO_RAD),
                                                    g1, g2, 0, 0]), l_, m_)
        n_ = math.sqrt(1 - l_ * l_ - m_ * m_)
        dec.append(math.asin(m_ * math.cos(CENTRE[1]) + n_ * math.sin(CENTRE[1])))
        ra.append(CENTRE[0] + math.atan2(l_, n_ * math.cos(CENTRE[1])
                                         - m_ * math.sin(CENTRE[1])))
    obs = Observation(source_id=0, dirty=np.zeros((1, 1)), psf=np.zeros((2, 2)),
                      pixel_scale_arcsec=1.0, ra_rad=CENTRE[0], dec_rad=CENTRE[1],
                      noise_rms=0.0, visibilities=Visibilities(**{**vis.__dict__, "vis": data}))
    path = ms.write_ms(root / "field.ms", obs, telescope=tiny_cfg.telescope)
    cat = Table({"ra_deg": np.rad2deg(ra), "dec_deg": np.rad2deg(dec),
                 "flux_jy": [g[0] for g in GALS], "scale_arcsec": [g[1] for g in GALS]})
    cat.write(root / "cat.fits")
    return path, root / "cat.fits", root


def test_measure_field_writes_the_shape_catalogue(field, capsys):
    path, cat, root = field
    out = root / "shapes.fits"
    assert main(["measure", str(path), "--method", "lensfit", "--catalog", str(cat),
                 "--out", str(out), "--method-options", '{"pixel_window": null}']) == 0
    t = Table.read(out)
    for col in ("ra_deg", "dec_deg", "flux_jy", "e1_lensfit", "e2_lensfit", "e1_err_lensfit",
                "e2_err_lensfit", "flag_lensfit"):
        assert col in t.colnames, col
    assert "RL2" in t.meta["ELLCONV"] and t.meta["METHODS"] == "lensfit"
    assert np.all(t["flag_lensfit"] == 0)
    # noise-free: the true g (radioshear's convention) and flux come back
    np.testing.assert_allclose(t["e1_lensfit"], [g[2] for g in GALS], atol=2e-3)
    np.testing.assert_allclose(t["e2_lensfit"], [g[3] for g in GALS], atol=2e-3)
    np.testing.assert_allclose(t["flux_jy"], [g[0] for g in GALS], rtol=1e-2)
    assert "measured 3 sources (0 flagged)" in capsys.readouterr().out


def test_measure_field_bad_input_is_one_line(field, tmp_path, capsys):
    path, cat, root = field
    bad = tmp_path / "bad.fits"
    Table({"ra": [1.0], "dec_deg": [0.0]}).write(bad)
    cases = [
        ["--method", "lensfit", "--catalog", str(bad), "--out", str(tmp_path / "a.fits")],
        ["--methods", "moments", "--calibration", "self", "--catalog", str(cat), "--out",
         str(tmp_path / "b.fits")],  # self-calibration needs lensfit
        ["--methods", "lensfit,lensfit", "--catalog", str(cat), "--out",
         str(tmp_path / "b.fits")],
        ["--method", "lensfit", "--catalog", str(cat)],
        ["--method", "lensfit", "--catalog", str(tmp_path / "none.fits"), "--out",
         str(tmp_path / "c.fits")],
    ]
    for args in cases:
        capsys.readouterr()
        assert main(["measure", str(path), *args]) == 2, args
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "Traceback" not in err[0], (args, err)
    assert not any(tmp_path.glob("[abc].fits"))


def test_measure_field_writes_radiolensfit2s_convention(field):
    path, cat, root = field
    a, b, c = root / "g.fits", root / "e.fits", root / "c.fits"
    opts = ["--method-options", '{"pixel_window": null}']
    for out, conv in ((a, "radioshear"), (b, "radiolensfit2"), (c, "radec")):
        assert main(["measure", str(path), "--method", "lensfit", "--catalog", str(cat),
                     "--out", str(out), "--convention", conv, *opts]) == 0
    g, e = Table.read(a), Table.read(b)
    np.testing.assert_array_equal(e["e1_lensfit"], g["e1_lensfit"])
    np.testing.assert_array_equal(e["e2_lensfit"], -g["e2_lensfit"])
    np.testing.assert_array_equal(e["e2_err_lensfit"], g["e2_err_lensfit"])
    assert e.meta["ELLCONV"].startswith("RadioLensfit2")
    # the celestial frame measures angles from East, as RadioLensfit2 does
    r = Table.read(c)
    np.testing.assert_array_equal(r["e2_lensfit"], e["e2_lensfit"])
    assert "+RA (East)" in r.meta["ELLCONV"]


def test_measure_field_reads_a_radiolensfit2_text_catalogue(field):
    """RadioLensfit2's `SNR l m flux[µJy] scale[″] e1 e2` lines, in its own convention
    (e = (g1, -g2), α_RL2 = α sqrt(1 - |g|²)), give the same shapes as the FITS catalogue."""
    from radioshear.conventions import g_to_radiolensfit, lm_to_radec, scale_to_radiolensfit

    path, cat, root = field
    lines = []
    for (flux, alpha, g1, g2), (x, y) in zip(GALS, OFFSETS, strict=True):
        e1, e2 = g_to_radiolensfit(g1, g2)
        lines.append(f"30.0 {-x * ARCSEC_TO_RAD:.17g} {y * ARCSEC_TO_RAD:.17g} {flux * 1e6:.17g} "
                     f"{float(scale_to_radiolensfit(alpha, g1, g2)):.17g} {e1:.17g} {e2:.17g}")
    text = root / "rl2.txt"
    text.write_text("\n".join(lines) + "\n")
    opts = ["--method-options", '{"pixel_window": null}']
    a, b = root / "from-fits.fits", root / "from-text.fits"
    assert main(["measure", str(path), "--method", "lensfit", "--catalog", str(cat),
                 "--out", str(a), *opts]) == 0
    assert main(["measure", str(path), "--method", "lensfit", "--catalog", str(text),
                 "--out", str(b), *opts]) == 0
    fa, fb = Table.read(a), Table.read(b)
    np.testing.assert_allclose(fb["ra_deg"], fa["ra_deg"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(fb["dec_deg"], fa["dec_deg"], rtol=0, atol=1e-10)
    for col in ("e1_lensfit", "e2_lensfit"):  # the seeds agree, so the fits do
        np.testing.assert_allclose(fb[col], fa[col], atol=1e-6)
    ra, dec = lm_to_radec(-OFFSETS[0][0] * ARCSEC_TO_RAD, OFFSETS[0][1] * ARCSEC_TO_RAD,
                          *CENTRE)
    assert float(ra) == pytest.approx(np.deg2rad(fa["ra_deg"][0]), abs=1e-12)
    bad = root / "bad.txt"
    bad.write_text("1 2 3\n")
    assert main(["measure", str(path), "--method", "lensfit", "--catalog", str(bad),
                 "--out", str(root / "never.fits")]) == 2
    assert not (root / "never.fits").exists()


def test_measure_field_with_several_methods_separated(field, tiny_cfg, tmp_path):
    """--methods lensfit,moments --separation subtract --calibration self: lensfit's field
    fit, moments on each source's neighbour-subtracted data (noise-free: each source's
    moments shape equals its isolated one's), lensfit's response columns."""
    from radioshear.methods import get_method
    from radioshear.pipeline.field_sources import source_observations

    path, cat, root = field
    out = tmp_path / "multi.fits"
    opts = '{"lensfit": {"pixel_window": null}}'
    assert main(["measure", str(path), "--methods", "lensfit,moments", "--catalog", str(cat),
                 "--out", str(out), "--method-options", opts, "--config",
                 str(Path(__file__).parent / "tiny.toml"), "--calibration", "self"]) == 0
    t = Table.read(out)
    assert t.meta["METHODS"] == "lensfit,moments" and t.meta["SEPARATE"] == "subtract"
    for col in ("e1_moments", "flag_moments", "r11_lensfit", "b1_lensfit", "cal_flag_lensfit"):
        assert col in t.colnames, col
    assert np.all(t["cal_flag_lensfit"] == 0)
    np.testing.assert_allclose(t["r11_lensfit"], 1.0, atol=0.15)
    # the isolated moments shape of each source, from its own model alone
    inst, c = _tiny(tiny_cfg)
    moments = get_method("moments")
    for k, ((flux, alpha, g1, g2), (x, y)) in enumerate(zip(GALS, OFFSETS, strict=True)):
        l_, m_ = -x * ARCSEC_TO_RAD, y * ARCSEC_TO_RAD
        probe = Visibilities(uvw_m=c.uvw_m, freq_hz=inst.freq_hz,
                             vis=np.zeros((c.nrow, 1), np.complex128),
                             sigma=inst.sigma_rows(), ant1=c.ant1, ant2=c.ant2,
                             time_s=c.time_s)
        own = predict_source(probe, np.array([flux, math.log(alpha * ARCSEC_TO_RAD), g1, g2,
                                              0, 0]), l_, m_)
        alone = next(source_observations(Visibilities(**{**probe.__dict__, "vis": own}),
                                         [[l_, m_]], tiny_cfg.imaging))[1]
        ref = moments.measure(alone)
        assert abs(t["e1_moments"][k] - ref.e1) < 5e-3 and abs(t["e2_moments"][k] - ref.e2) < 5e-3


def _tiny(tiny_cfg):
    from radioshear.telescope import instrument

    inst = instrument(tiny_cfg.telescope)
    return inst, inst.coverage(CENTRE[1])
