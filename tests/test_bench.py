"""The benchmark harness: outputs and schema, resume, errors before work, the CLI."""

import json

import pytest

from radioshear.cli import main
from radioshear.errors import ConfigError, DatasetError
from radioshear.pipeline import BenchRun, SimulationRun, bench
from radioshear.pipeline.bench import run_bench
from radioshear.pipeline.simulate import simulate_dataset

OPTS = {"supercals": {"population": "none"}}


def _bench(**kw):
    return run_bench(BenchRun(**kw))


def _simulate(out, **kw):
    return simulate_dataset(SimulationRun(out=out, **kw))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, tiny_cfg):
    root = tmp_path_factory.mktemp("bench") / "ds"
    _simulate(root, n=6, seed=31, config=tiny_cfg, shard_size=3, progress=False)
    return root


def test_bench_outputs_and_schema(dataset, tmp_path):
    out = tmp_path / "res"
    s = _bench(data=dataset, methods=["moments", "supercals"], out=out, chunk=4,
               progress=False, method_options=OPTS)
    data = json.loads((out / "bench.json").read_text())
    assert data["n_sources"] == 6 == s["n_sources"]
    for name in ("moments", "supercals"):
        r = data["methods"][name]
        for key in ("rmse", "pearson", "m", "m_err", "c", "c_err"):
            assert len(r[key]) == 2 and all(isinstance(v, float) for v in r[key])
        assert 0 <= r["resolved_fraction"] <= 1 and r["time_per_source_s"] > 0
        assert (out / f"sources_{name}.fits").is_file()
    table = (out / "table1.md").read_text()
    assert "| supercals |" in table and "RMSE₂" in table
    assert (out / "fig4_residuals.png").read_bytes()[:4] == b"\x89PNG"
    from astropy.table import Table

    t = Table.read(out / "sources_moments.fits")
    assert list(t["index"]) == list(range(6)) and "flag_name" in t.colnames


def test_bench_resumes_without_redoing_sources(dataset, tmp_path, monkeypatch):
    out = tmp_path / "res"
    _bench(data=dataset, methods=["moments"], out=out, chunk=2, progress=False,
           figure=False)
    parts = sorted((out / "parts").glob("moments-*/*.fits"))
    assert len(parts) == 3
    parts[1].unlink()  # as if killed before this chunk finished
    calls = []
    real = bench.measure_chunk

    def counting(*args):
        calls.append(args[2])  # (run, method, indices, part)
        return real(*args)

    monkeypatch.setattr(bench, "measure_chunk", counting)
    _bench(data=dataset, methods=["moments"], out=out, chunk=2, progress=False,
           figure=False)
    assert calls == [[2, 3]]
    # other options are other results: nothing is reused
    calls.clear()
    _bench(data=dataset, methods=["moments"], out=out, chunk=2, progress=False,
           figure=False, method_options={"moments": {"estimator": "KSB"}})
    assert calls == [[0, 1], [2, 3], [4, 5]]


def test_bench_errors_before_any_work(dataset, tmp_path):
    with pytest.raises(ConfigError, match="methods = 'nonesuch'"):
        _bench(data=dataset, methods=["moments", "nonesuch"], out=tmp_path / "x")
    with pytest.raises(DatasetError, match="no such directory"):
        _bench(data=tmp_path / "missing", methods=["moments"], out=tmp_path / "y")
    with pytest.raises(ConfigError, match="^n = 99"):
        _bench(data=dataset, methods=["moments"], out=tmp_path / "z", n=99)
    assert not (tmp_path / "x").exists() and not (tmp_path / "z" / "parts").exists()


def test_cli_bench_simulates_and_reports(tmp_path, capsys):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text("[telescope]\nduration_h = 1.0\nintegration_s = 600.0\n"
                   "hour_angle_start_h = -0.5\n[imaging]\nimage_size = 64\n")
    out = tmp_path / "b"
    assert main(["bench", "--methods", "moments", "--simulate", "3", "--seed", "2",
                 "--config", str(cfg), "--out", str(out), "--no-progress"]) == 0
    assert "| moments |" in capsys.readouterr().out
    assert json.loads((out / "bench.json").read_text())["n_sources"] == 3
    assert main(["bench", "--methods", "moments", "--data", str(tmp_path / "nope"),
                 "--out", str(out)]) == 2
    assert "no such directory" in capsys.readouterr().err


def test_calibrate_writes_a_versioned_file_supercals_can_load(dataset, tmp_path):
    from radioshear.methods import get_method
    from radioshear.pipeline.calibrate import calibrate_supercals

    out = tmp_path / "cal.json"
    rec = calibrate_supercals(out=out, data=dataset, work=tmp_path / "w", progress=False,
                              command="radioshear calibrate supercals (test)")
    data = json.loads(out.read_text())
    for key in ("m", "c", "m_err", "c_err", "n", "dataset_seed", "git_revision", "command",
                "dataset_config", "date"):
        assert key in data
    assert data["dataset_seed"] == 31 and data["n"] == rec["n"] >= 5
    m = get_method("supercals", population=str(out))
    assert m.calibration["m"] == data["m"]
    bad = tmp_path / "bad.json"
    bad.write_text('{"m": [0.1], "c": [0, 0]}')
    with pytest.raises(ConfigError, match="population"):
        get_method("supercals", population=str(bad))


def test_calibration_columns_masked_entries_become_nan():
    """Stacked bench parts mask the extras a failed source lacks; the calibration fit reads
    them as NaN (and drops them) instead of failing inside numpy.ma."""
    import numpy as np
    from astropy.table import MaskedColumn, Table

    from radioshear.pipeline.calibrate import _values

    t = Table({"x_e1_src": MaskedColumn([0.1, 0.2, 0.3], mask=[False, True, False])})
    np.testing.assert_array_equal(_values(t, "x_e1_src"), [0.1, np.nan, 0.3])
