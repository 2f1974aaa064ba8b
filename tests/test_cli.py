"""The command line: subcommands work end to end; bad input is one clear line, exit 2."""

import subprocess
import sys
from pathlib import Path

import pytest

from radioshear.cli import main

#: The tiny configuration of conftest (1 h track, 64² images) as a TOML file
TINY = (Path(__file__).parent / "tiny.toml").read_text()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    cfg = root / "tiny.toml"
    cfg.write_text(TINY)
    out = root / "ds"
    assert main(["simulate", "--n", "3", "--out", str(out), "--seed", "5", "--config",
                 str(cfg), "--shard-size", "2", "--no-progress"]) == 0
    return out


def test_simulate_info_plot(dataset, capsys, tmp_path):
    assert main(["info", str(dataset)]) == 0
    text = capsys.readouterr().out
    assert "3 sources" in text and "snr" in text
    for what in ("psf", "uv"):
        png = tmp_path / f"{what}.png"
        assert main(["plot", what, str(dataset), "--source", "1", "--out", str(png)]) == 0
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("argv, message", [
    (["info", "/no/such/dataset"], "no such directory"),
    (["plot", "psf", "/no/such/dataset"], "no such directory"),
])
def test_missing_dataset_is_one_line(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("\n") == 1


@pytest.mark.parametrize("body, name", [
    ("[imaging]\nrobust = 3.0\n", "imaging.robust"),
    ("[imaging]\nimage_size = -128\n", "imaging.image_size"),
    ("[population]\nflux_min_ujy = -5.0\n", "population.flux_min_ujy"),
    ("[population]\nflux_min_ujy = 300.0\n", "population.flux_min_ujy"),
    ("[telescope]\nlayout = \"ska_low\"\n", "telescope.layout"),
    ("[telescope]\nfoo = 1\n", "telescope.foo"),
    ("not toml at all [", "--config"),
])
def test_bad_configuration_names_the_parameter(tmp_path, capsys, body, name):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(body)
    out = tmp_path / "never"
    assert main(["simulate", "--n", "1", "--out", str(out), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert name in err and "expected" in err and "Traceback" not in err
    assert not out.exists()  # nothing half-written


def test_source_out_of_range(dataset, capsys, tmp_path):
    assert main(["plot", "psf", str(dataset), "--source", "7",
                 "--out", str(tmp_path / "x.png")]) == 2
    assert "out of range" in capsys.readouterr().err


def test_python_dash_m_works():
    res = subprocess.run([sys.executable, "-m", "radioshear", "--help"], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0
    for cmd in ("simulate", "export-ms", "export-fits", "plot", "demo"):
        assert cmd in res.stdout
