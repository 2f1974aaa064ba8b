"""`measure` on a field, checkpointed and resumable (radioshear.pipeline.field_measure):
the three-disc field of test_measure_field, lensfit and moments."""

import numpy as np
import pytest
from astropy.table import Table

from radioshear.cli import main
from radioshear.config import SimulationConfig
from radioshear.errors import OutputError
from radioshear.methods.base import ShapeResult
from radioshear.pipeline import field_measure as fm
from test_measure_field import make_field

METHODS = {"lensfit": {"pixel_window": None}, "moments": {}}


@pytest.fixture(scope="module")
def field(tiny_cfg, tiny_coverage, tmp_path_factory):
    return make_field(tiny_cfg, tiny_coverage, tmp_path_factory.mktemp("field"))


def _run(field, work, **kw):
    from radioshear.io.catalogues import read_source_catalogue
    from radioshear.io.ms import phase_centre

    path, cat, _ = field
    c = read_source_catalogue(cat, phase_centre=phase_centre(path))
    radec = np.stack([c["ra_rad"], c["dec_rad"]], axis=1)
    opts = {"methods": METHODS, "chunk": 2, "progress": False, **kw}
    return fm.FieldMeasureRun(ms=str(path), radec=radec,
                              imaging=SimulationConfig().imaging, work=str(work), **opts)


def _arrays(results):
    return {n: np.array([[r.e1, r.e2, r.e1_err, r.e2_err, r.flag] for r in res])
            for n, res in results.items()}


def test_results_table_round_trip(tmp_path):
    """Through a FITS part, as a run stores them: NaN extras come back as NaN, no mask."""
    import warnings

    from radioshear.io.tables import read_part, write_part

    res = [ShapeResult(0.1, -0.2, 0.01, 0.02, weight=3.0, flag=0, seconds=0.5,
                       extra={"flux_jy": 1e-4}),
           ShapeResult(np.nan, np.nan, flag=4, reason="too faint", extra={"size": 2.0})]
    write_part(tmp_path / "p.fits", fm.results_table([7, 9], res), "x")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        back = fm.table_results(read_part(tmp_path / "p.fits", "x", [7, 9]))
    assert back[0].e1 == 0.1 and back[0].weight == 3.0 and back[0].extra["flux_jy"] == 1e-4
    assert np.isnan(back[0].extra["size"])  # missing extras come back as NaN
    assert back[1].flag == 4 and back[1].reason == "too faint" and np.isnan(back[1].e1)


def test_resume_keeps_verified_parts_and_redoes_the_rest(field, tmp_path, monkeypatch):
    work = tmp_path / "w"
    first = fm.measure_field_run(_run(field, work), keep_work=True)
    assert [len(v) for v in first.values()] == [3, 3]
    parts = sorted((work / "parts" / "moments").glob("part-*.fits"))
    assert len(parts) == 2 and (work / "lensfit.fits").is_file()
    # a second run measures nothing: every part verifies, lensfit's fit too
    import radioshear.methods.lensfit as lf

    def refit(*a, **k):
        raise AssertionError("lensfit's fit was not resumed")

    monkeypatch.setattr(lf, "fit_field", refit)
    monkeypatch.setattr(lf, "fit_field_ms", refit)
    calls = []
    real = fm._image_task
    monkeypatch.setattr(fm, "_image_task", lambda *a: calls.append(a[3]) or real(*a))
    again = fm.measure_field_run(_run(field, work), keep_work=True)
    assert calls == []
    # a lost part and a corrupted one are measured again, nothing else
    parts[0].unlink()
    lost = fm.measure_field_run(_run(field, work), keep_work=True)
    assert calls == [[0, 1]]
    data = bytearray(parts[1].read_bytes())
    data[-100] ^= 0xFF
    parts[1].write_bytes(bytes(data))
    fixed = fm.measure_field_run(_run(field, work))
    assert calls == [[0, 1], [2]]
    for other in (again, lost, fixed):
        for name, arr in _arrays(first).items():
            np.testing.assert_array_equal(_arrays(other)[name], arr)
    assert not work.exists()  # removed once done (keep_work False)


def test_other_parameters_are_refused(field, tmp_path):
    work = tmp_path / "w"
    fm.measure_field_run(_run(field, work), keep_work=True)
    with pytest.raises(OutputError, match="different parameters"):
        fm.measure_field_run(_run(field, work, separation="none"))


def test_the_image_stage_matches_measure_field_sources(field, tmp_path):
    """The chunked, checkpointed run gives what the in-memory pipeline gives."""
    from radioshear.io.ms import read_ms
    from radioshear.methods import get_method
    from radioshear.methods.lensfit import radec_to_lm
    from radioshear.pipeline.field_sources import measure_field_sources

    run = _run(field, tmp_path / "w")
    ms = read_ms(run.ms)
    l_, m_ = radec_to_lm(run.radec[:, 0], run.radec[:, 1], ms.ra_rad, ms.dec_rad)
    ref = measure_field_sources(ms.visibilities, np.stack([l_, m_], axis=1),
                                {n: get_method(n, **o) for n, o in METHODS.items()},
                                run.imaging, radec=run.radec)
    got = fm.measure_field_run(run)
    for name in METHODS:
        np.testing.assert_allclose(_arrays(got)[name], _arrays(ref)[name], rtol=1e-12,
                                   atol=1e-15, err_msg=name)


def test_two_workers_give_the_same_catalogue(field, tmp_path):
    path, cat, _ = field
    outs = []
    for workers in ("1", "2"):
        out = tmp_path / f"s{workers}.fits"
        assert main(["measure", str(path), "--methods", "lensfit,moments", "--catalog",
                     str(cat), "--out", str(out), "--chunk", "1", "--workers", workers,
                     "--no-progress", "--method-options",
                     '{"lensfit": {"pixel_window": null}}']) == 0
        outs.append(Table.read(out))
        assert not (tmp_path / f"s{workers}.fits.parts").exists()
    for col in ("e1_lensfit", "e2_lensfit", "e1_moments", "e2_moments", "flag_moments"):
        np.testing.assert_array_equal(outs[0][col], outs[1][col], err_msg=col)


def test_lensfit_separation_reaches_the_fit(field, tmp_path):
    """--lensfit-separation is passed to fit_field: on the three well-separated discs
    'joint' groups nothing and equals 'subtract'; 'facet' fits the data as they are."""
    path, cat, _ = field
    got = {}
    for sep in ("subtract", "joint", "facet"):
        out = tmp_path / f"{sep}.fits"
        assert main(["measure", str(path), "--method", "lensfit", "--catalog", str(cat),
                     "--out", str(out), "--lensfit-separation", sep, "--no-progress",
                     "--method-options", '{"pixel_window": null}']) == 0
        got[sep] = Table.read(out)
        assert got[sep].meta["LFSEP"] == sep
    np.testing.assert_allclose(got["joint"]["e1_lensfit"], got["subtract"]["e1_lensfit"],
                               atol=1e-6)
    assert np.all(got["facet"]["flag_lensfit"] == 0)
    assert not np.array_equal(got["facet"]["e1_lensfit"], got["subtract"]["e1_lensfit"])
