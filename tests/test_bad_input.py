"""Every command with bad input: one line on stderr, exit status 2, no traceback, nothing
left behind.

Most cases call :func:`radioshear.cli.main` in this process (fast); a few run
``python -m radioshear`` to check the real exit status and stderr.  Configuration files,
``--method-options`` and integer flags are fuzzed with hypothesis: every input is either
accepted or refused with one line and exit status 2.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from radioshear.cli import main

#: The tiny configuration of conftest (1 h track, 64² images) as a TOML file
TINY = (Path(__file__).parent / "tiny.toml").read_text()

FUZZ = settings(max_examples=25, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


def _refused(capfd, argv, *, contains=None):
    """Run ``main(argv)``; assert exit 2 and exactly one ``radioshear: error:`` line."""
    rc = main(argv)
    out, err = capfd.readouterr()
    assert rc == 2, (argv, out, err)
    assert err.startswith("radioshear: error: "), err
    assert err.count("\n") == 1 and err.endswith("\n"), err
    assert "Traceback" not in err
    if contains is not None:
        assert contains in err, err
    return err


def _left_behind(root):
    return [p for p in root.rglob("*") if p.name.endswith(".partial")]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """A tiny dataset, its corrupt variants and a Measurement Set with broken copies."""
    root = tmp_path_factory.mktemp("bad")
    cfg = root / "tiny.toml"
    cfg.write_text(TINY)
    ds = root / "ds"
    assert main(["simulate", "--n", "2", "--out", str(ds), "--seed", "3", "--config",
                 str(cfg), "--shard-size", "1", "--no-progress"]) == 0
    bad = {}
    for name in ("no-manifest", "bad-manifest", "truncated-manifest", "truncated-shard",
                 "missing-shard", "incomplete"):
        d = root / name
        shutil.copytree(ds, d)
        bad[name] = d
    (bad["no-manifest"] / "manifest.json").unlink()
    (bad["bad-manifest"] / "manifest.json").write_text("{not json")
    m = (bad["truncated-manifest"] / "manifest.json").read_text()
    (bad["truncated-manifest"] / "manifest.json").write_text(m[: len(m) // 2])
    shard = bad["truncated-shard"] / "shards" / "shard-00000.h5"
    os.truncate(shard, shard.stat().st_size // 3)
    (bad["missing-shard"] / "shards" / "shard-00001.h5").unlink()
    man = json.loads((bad["incomplete"] / "manifest.json").read_text())
    man["complete"] = False
    (bad["incomplete"] / "manifest.json").write_text(json.dumps(man))
    ms = root / "src0.ms"
    assert main(["export-ms", str(ds), "--source", "0", "--out", str(ms)]) == 0
    return {"root": root, "cfg": cfg, "ds": ds, "ms": ms, **bad}


@pytest.fixture(scope="module")
def broken_ms(env):
    ct = pytest.importorskip("casacore.tables")
    import numpy as np

    out = {}
    for name in ("no-data", "nan-data", "truncated"):
        d = env["root"] / f"{name}.ms"
        shutil.copytree(env["ms"], d)
        out[name] = d
    with ct.table(str(out["no-data"]), readonly=False, ack=False) as t:
        t.removecols("DATA")
    with ct.table(str(out["nan-data"]), readonly=False, ack=False) as t:
        data = t.getcol("DATA")
        t.putcol("DATA", np.full_like(data, np.nan))
    f = out["truncated"] / "table.f0"
    os.truncate(f, f.stat().st_size // 2)
    return out


# -- datasets: missing, corrupt, truncated ----------------------------------------------

DATASET_CASES = [("missing", "no such directory"), ("no-manifest", "no manifest"),
                 ("bad-manifest", "unreadable"), ("truncated-manifest", "unreadable"),
                 ("truncated-shard", "corrupt or truncated"), ("missing-shard", "missing"),
                 ("incomplete", "incomplete")]


def _dataset(env, name):
    return env["root"] / "nowhere" if name == "missing" else env[name]


@pytest.mark.parametrize("name, message", DATASET_CASES)
def test_info_on_a_bad_dataset(env, capfd, name, message):
    _refused(capfd, ["info", str(_dataset(env, name))], contains=message)


@pytest.mark.parametrize("name, message", DATASET_CASES)
def test_bench_on_a_bad_dataset(env, capfd, tmp_path, name, message):
    out = tmp_path / "res"
    _refused(capfd, ["bench", "--methods", "moments", "--data", str(_dataset(env, name)),
                     "--out", str(out), "--no-progress"], contains=message)
    assert not (out / "bench.json").exists() and not _left_behind(tmp_path)


@pytest.mark.parametrize("command", ["export-fits", "export-ms", "plot"])
@pytest.mark.parametrize("name", ["missing", "truncated-shard", "bad-manifest"])
def test_exports_and_plots_of_a_bad_dataset(env, capfd, tmp_path, command, name):
    out = tmp_path / "x"
    argv = [command, str(_dataset(env, name)), "--out", str(out)]
    if command == "plot":
        argv = ["plot", "psf", str(_dataset(env, name)), "--out", str(out)]
    _refused(capfd, argv)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("source, message", [("7", "out of range"), ("-1", "--source"),
                                             ("one", "--source")])
def test_bad_source_index(env, capfd, tmp_path, source, message):
    for command in ("export-fits", "export-ms"):
        _refused(capfd, [command, str(env["ds"]), "--source", source,
                         "--out", str(tmp_path / "x")], contains=message)
    _refused(capfd, ["plot", "uv", str(env["ds"]), "--source", source,
                     "--out", str(tmp_path / "x.png")], contains=message)
    assert not list(tmp_path.iterdir())


def test_exports_refuse_to_overwrite(env, capfd, tmp_path):
    fits = tmp_path / "src"
    assert main(["export-fits", str(env["ds"]), "--out", str(fits)]) == 0
    capfd.readouterr()
    _refused(capfd, ["export-fits", str(env["ds"]), "--out", str(fits)], contains="exists")
    _refused(capfd, ["export-ms", str(env["ds"]), "--out", str(env["ms"])],
             contains="exists")
    assert not _left_behind(tmp_path)


# -- Measurement Sets -----------------------------------------------------------------

def test_measure_reads_a_measurement_set(env, capfd):
    assert main(["measure", str(env["ms"]), "--method", "moments", "--config",
                 str(env["cfg"])]) == 0
    res = json.loads(capfd.readouterr().out)
    assert res["method"] == "moments" and res["flag"] == 0


@pytest.mark.parametrize("name, message", [("no-data", "DATA"),
                                           ("nan-data", "flagged"),
                                           ("truncated", "truncated.ms")])
def test_measure_a_broken_measurement_set(env, broken_ms, capfd, name, message):
    _refused(capfd, ["measure", str(broken_ms[name]), "--method", "moments", "--config",
                     str(env["cfg"])], contains=message)


@pytest.mark.parametrize("argv, message", [
    (["--method", "nonesuch"], "--method"),
    (["--method", "moments", "--method-options", "[1]"], "--method-options"),
    (["--method", "moments", "--method-options", '{"bogus": 1}'], "--method-options"),
    (["--method", "moments", "--method-options", '{"estimator": "NOPE"}'],
     "moments.estimator"),
    (["--method", "moments", "--field", "-2"], "--field"),
    (["--method", "moments", "--data-column", "MODEL_DATA"], "MODEL_DATA"),
])
def test_measure_bad_options(env, capfd, argv, message):
    _refused(capfd, ["measure", str(env["ms"]), "--config", str(env["cfg"]), *argv],
             contains=message)


def test_measure_a_missing_measurement_set(env, capfd):
    _refused(capfd, ["measure", str(env["root"] / "none.ms"), "--method", "moments"],
             contains="no such Measurement Set")
    _refused(capfd, ["measure", str(env["ds"]), "--method", "moments"],
             contains="not a Measurement Set")


# -- configuration files ----------------------------------------------------------------

BAD_TOML = [
    ("[imaging]\nrobust = 3.0\n", "imaging.robust"),
    ("[imaging]\nimage_size = -128\n", "imaging.image_size"),
    ("[imaging]\nimage_size = \"big\"\n", "imaging.image_size"),
    ("[imaging]\nweighting = \"briggs2\"\n", "imaging.weighting"),
    ("[population]\nflux_min_ujy = nan\n", "population.flux_min_ujy"),
    ("[population]\nbogus = 1\n", "population.bogus"),
    ("[telescope]\nlayout = [1, 2]\n", "telescope.layout"),
    ("[telescope]\nn_channels = 0\n", "telescope.n_channels"),
    ("[nonsense]\nx = 1\n", "section"),
    ("imaging = 3\n", "imaging"),
    ("not toml at all [", "--config"),
    ("\xff\xfe", "--config"),
]


@pytest.mark.parametrize("body, name", BAD_TOML)
@pytest.mark.parametrize("command", ["simulate", "shear", "bench", "train", "measure"])
def test_bad_configuration(env, capfd, tmp_path, command, body, name):
    cfg = tmp_path / "bad.toml"
    cfg.write_bytes(body.encode("latin-1"))
    out = tmp_path / "out"
    argv = {"simulate": ["simulate", "--n", "1", "--out", str(out)],
            "shear": ["shear", "--method", "moments", "--fields", "1", "--per-field", "2",
                      "--out", str(out)],
            "bench": ["bench", "--methods", "moments", "--simulate", "2", "--out", str(out)],
            "train": ["train", "data", "--out", str(out)],
            "measure": ["measure", str(env["ms"]), "--method", "moments"]}[command]
    _refused(capfd, [*argv, "--config", str(cfg)], contains=name)
    assert not out.exists()


def test_missing_configuration_file(capfd, tmp_path):
    _refused(capfd, ["simulate", "--n", "1", "--out", str(tmp_path / "o"), "--config",
                     str(tmp_path / "none.toml")], contains="--config")
    assert not (tmp_path / "o").exists()


# -- counts, names, options -------------------------------------------------------------

@pytest.mark.parametrize("argv, message", [
    (["simulate", "--n", "-1", "--out", "X"], "--n"),
    (["simulate", "--n", "0", "--out", "X"], "--n"),
    (["simulate", "--n", "2", "--seed", "-4", "--out", "X"], "--seed"),
    (["simulate", "--n", "2", "--shard-size", "0", "--out", "X"], "--shard-size"),
    (["simulate", "--n", "2", "--workers", "-2", "--out", "X"], "--workers"),
    (["simulate", "--n", "2", "--path", "slow", "--out", "X"], "--path"),
    (["simulate", "--n", "2.5", "--out", "X"], "--n"),
    (["bench", "--methods", "nonesuch", "--simulate", "2", "--out", "X"], "--methods"),
    (["bench", "--methods", "", "--simulate", "2", "--out", "X"], "--methods"),
    (["bench", "--methods", "moments,moments", "--simulate", "2", "--out", "X"],
     "--methods"),
    (["bench", "--methods", "moments", "--out", "X"], "--data"),
    (["bench", "--methods", "moments", "--simulate", "-3", "--out", "X"], "--simulate"),
    (["bench", "--methods", "moments", "--simulate", "2", "--n", "-2", "--out", "X"],
     "--n"),
    (["bench", "--methods", "moments", "--simulate", "2", "--chunk", "0", "--out", "X"],
     "--chunk"),
    (["bench", "--methods", "moments", "--simulate", "2", "--method-options", "{",
      "--out", "X"], "--method-options"),
    (["bench", "--methods", "moments", "--simulate", "2", "--method-options",
      '{"lensfit": {}}', "--out", "X"], "--method-options"),
    (["bench", "--methods", "moments", "--simulate", "2", "--method-options",
      '{"moments": 3}', "--out", "X"], "--method-options moments"),
    (["bench", "--methods", "moments", "--simulate", "2", "--method-options",
      '{"moments": {"stamp": -4}}', "--out", "X"], "moments.stamp"),
    (["bench", "--methods", "moments", "--simulate", "2", "--supercals-population",
      "none", "--out", "X"], "--supercals-population"),
    (["bench", "--methods", "supercals", "--simulate", "2", "--supercals-population",
      "/no/such/calibration.json", "--out", "X"], "population"),
    (["bench", "--methods", "supercals", "--simulate", "2", "--supercals-population",
      "none", "--method-options", '{"supercals": {"population": "default"}}',
      "--out", "X"], "--supercals-population"),
    (["calibrate", "supercals", "--out", "X/cal.json"], "--data"),
    (["calibrate", "supercals", "--simulate", "0", "--out", "X/cal.json"], "--simulate"),
    (["calibrate", "lensfit", "--simulate", "3", "--out", "X/cal.json"], "method"),
    (["shear", "--method", "nonesuch", "--fields", "1", "--per-field", "2", "--out", "X"],
     "--method"),
    (["shear", "--method", "moments", "--fields", "-1", "--per-field", "2", "--out", "X"],
     "--fields"),
    (["shear", "--method", "moments", "--fields", "1", "--per-field", "3", "--out", "X"],
     "--per-field"),
    (["shear", "--method", "moments", "--fields", "1", "--per-field", "2",
      "--shear-max", "nan", "--out", "X"], "--shear-max"),
    (["shear", "--method", "moments", "--fields", "1", "--per-field", "2",
      "--protocol", "triples", "--out", "X"], "--protocol"),
    (["train", "denoiser", "--out", "X"], "--data"),
    (["train", "denoiser", "--data", "X/none", "--out", "X"], "radioshear train data"),
    (["train", "shape-net", "--data", "X/none", "--steps", "0", "--out", "X"], "--steps"),
    (["train", "shape-net", "--data", "X/none", "--arch", "[]", "--out", "X"], "--arch"),
    (["train", "data", "--pointings", "-5", "--out", "X"], "--pointings"),
    (["train", "data", "--seed", "-5", "--out", "X"], "--seed"),
    (["train", "ensemble", "--out", "X"], "--members"),
    (["train", "ensemble", "--members", "X/a,X/b", "--out", "X/e"], "not found"),
    (["train", "fly", "--out", "X"], "fly"),
    (["demo", "--n", "0", "--out", "X"], "--n"),
    (["demo", "--seed", "x", "--out", "X"], "--seed"),
    (["nonsense"], "nonsense"),
    ([], "COMMAND"),
    (["info"], "data"),
    (["simulate", "--n", "1", "--out", "X", "--bogus"], "--bogus"),
])
def test_bad_arguments(capfd, tmp_path, argv, message):
    argv = [a.replace("X", str(tmp_path / "out")) if a.startswith("X") else a for a in argv]
    _refused(capfd, argv, contains=message)
    assert not (tmp_path / "out").exists()


def test_outputs_that_exist_are_refused(env, capfd, tmp_path):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    _refused(capfd, ["simulate", "--n", "1", "--out", str(foreign), "--config",
                     str(env["cfg"]), "--no-progress"], contains="not a radioshear dataset")
    _refused(capfd, ["shear", "--method", "moments", "--fields", "1", "--per-field", "2",
                     "--out", str(foreign), "--config", str(env["cfg"]), "--no-progress"],
             contains="not a radioshear shear run")
    _refused(capfd, ["bench", "--methods", "moments", "--data", str(env["ds"]), "--out",
                     str(foreign), "--no-progress"], contains="not a radioshear bench")
    _refused(capfd, ["simulate", "--n", "3", "--out", str(env["ds"]), "--config",
                     str(env["cfg"]), "--no-progress"], contains="different parameters")
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]


# -- fuzzed parsing -------------------------------------------------------------------

CONFIG_KEYS = {"population": ["flux_min_ujy", "flux_max_ujy", "size_preset", "sersic_n_min",
                              "ellipticity_max", "dec_min_deg", "bogus"],
               "telescope": ["layout", "n_channels", "bandwidth_hz", "efficiency",
                             "radiometer", "integration_s", "duration_h"],
               "imaging": ["image_size", "pixel_scale_arcsec", "weighting", "robust",
                           "epsilon", "wgridding"]}

TOML_VALUES = st.one_of(
    st.integers(-10**6, 10**6).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(
        lambda v: {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(v), repr(v))),
    st.booleans().map(lambda b: "true" if b else "false"),
    st.text(max_size=12).map(json.dumps),
    st.lists(st.integers(-5, 5), max_size=3).map(json.dumps),
    st.just("{ a = 1 }"),
)


@FUZZ
@given(section=st.sampled_from(sorted(CONFIG_KEYS)), data=st.data(), value=TOML_VALUES)
def test_fuzzed_configuration_is_accepted_or_refused_in_one_line(tmp_path, capfd, section,
                                                                 data, value):
    key = data.draw(st.sampled_from(CONFIG_KEYS[section]))
    cfg = tmp_path / "fuzz.toml"
    cfg.write_text(f"[{section}]\n{key} = {value}\n", "utf-8")
    # a method that does not exist: an accepted configuration is refused right after
    rc = main(["shear", "--method", "nonesuch", "--fields", "1", "--per-field", "2",
               "--config", str(cfg), "--out", str(tmp_path / "never")])
    out, err = capfd.readouterr()
    assert rc == 2 and err.startswith("radioshear: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err and not (tmp_path / "never").exists()


JSON_LEAVES = st.one_of(st.none(), st.booleans(), st.integers(-100, 100),
                        st.floats(allow_nan=False), st.text(max_size=6))
JSON_OPTIONS = st.one_of(
    st.dictionaries(st.sampled_from(["estimator", "stamp", "population", "bogus", "both"]),
                    JSON_LEAVES, max_size=3),
    st.recursive(JSON_LEAVES, lambda c: st.lists(c, max_size=3)
                 | st.dictionaries(st.text(max_size=5), c, max_size=3), max_leaves=5),
)


@FUZZ
@given(options=JSON_OPTIONS, keyed=st.booleans(),
       method=st.sampled_from(["moments", "supercals"]), garbage=st.booleans())
def test_fuzzed_method_options_are_accepted_or_refused_in_one_line(tmp_path, capfd, options,
                                                                   keyed, method, garbage):
    text = json.dumps({method: options} if keyed else options)
    if garbage:
        text = text[: len(text) // 2]
    # the dataset does not exist: options that every method accepts end on that error
    rc = main(["bench", "--methods", method, "--data", str(tmp_path / "no-data"),
               "--method-options", text, "--out", str(tmp_path / "never"), "--no-progress"])
    out, err = capfd.readouterr()
    assert rc == 2 and err.startswith("radioshear: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err and not (tmp_path / "never").exists()


@FUZZ
@given(flag=st.sampled_from(["--n", "--seed", "--shard-size", "--workers"]),
       text=st.one_of(st.integers(-10**12, 10**12).map(str), st.text(max_size=8)))
def test_fuzzed_integer_flags_are_accepted_or_refused_in_one_line(tmp_path, capfd, flag,
                                                                  text):
    argv = ["simulate", "--n", "1", "--out", str(tmp_path / "never"), "--config",
            str(tmp_path / "no-such.toml"), flag, text]
    rc = main(argv)
    out, err = capfd.readouterr()
    assert rc == 2 and err.startswith("radioshear: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err and not (tmp_path / "never").exists()


# -- the real process -------------------------------------------------------------------

@pytest.mark.parametrize("argv, message", [
    (["info", "/no/such/dataset"], "no such directory"),
    (["shear", "--method", "moments", "--fields", "-1", "--per-field", "2"], "--fields"),
    (["bench", "--methods", "moments", "--data", "/no/such", "--method-options", "{"],
     "--method-options"),
])
def test_subprocess_exit_status_and_stderr(argv, message, tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    res = subprocess.run([sys.executable, "-m", "radioshear", *argv], capture_output=True,
                         text=True, timeout=120, cwd=tmp_path, env=env)
    assert res.returncode == 2
    assert res.stderr.startswith("radioshear: error: ") and res.stderr.count("\n") == 1
    assert message in res.stderr and "Traceback" not in res.stderr
    assert not list(tmp_path.iterdir())
