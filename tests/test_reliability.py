"""Issue 13: integrity, determinism and failure handling, one test per numbered case.

Every case runs the command line (:func:`radioshear.cli.main`, or ``python -m radioshear``
where the exit status, the environment or stderr of a real process matters) on tiny
datasets (64² px, a one-hour track of six integrations).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from radioshear.cli import main
from radioshear.errors import DatasetError
from radioshear.io.dataset import Dataset, DatasetWriter

#: The tiny configuration of conftest (1 h track, 64² images) as a TOML file
TINY = (Path(__file__).parent / "tiny.toml").read_text()

ROOT = Path(__file__).resolve().parents[1]


def _run(capfd, argv, rc=0):
    """``main(argv)``; assert exit status ``rc``; return stderr (one line when refused)."""
    got = main(argv)
    out, err = capfd.readouterr()
    assert got == rc, (argv, out, err)
    if rc == 2:
        assert err.startswith("radioshear: error: ") and err.count("\n") == 1, err
        assert "Traceback" not in err
    return err


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("rel")
    cfg = root / "tiny.toml"
    cfg.write_text(TINY)
    ds = root / "d"
    assert main(["simulate", "--n", "3", "--out", str(ds), "--config", str(cfg),
                 "--shard-size", "2", "--no-progress"]) == 0
    return types.SimpleNamespace(root=root, cfg=cfg, ds=ds)


def _copy(tiny, tmp_path, name="d"):
    d = tmp_path / name
    shutil.copytree(tiny.ds, d)
    return d


def _manifest(d) -> dict:
    return json.loads((d / "manifest.json").read_text())


def _edit_manifest(d, **changes):
    m = _manifest(d)
    m.update(changes)
    (d / "manifest.json").write_text(json.dumps(m))


def _indices(path):
    from astropy.table import Table

    return [int(i) for i in Table.read(path)["index"]]


def _catalogue_offset(shard) -> int:
    import h5py

    with h5py.File(shard, "r") as f:
        return f["catalogue"].id.get_offset()


def test_case01_bench_resume_counts_each_source_once(tiny, tmp_path, capfd):
    out = tmp_path / "bn"
    base = ["bench", "--data", str(tiny.ds), "--methods", "moments", "--out", str(out),
            "--no-progress"]
    _run(capfd, base + ["--n", "2"])
    _run(capfd, base + ["--n", "3"])
    assert _indices(out / "sources_moments.fits") == [0, 1, 2]
    assert json.loads((out / "bench.json").read_text())["n_sources"] == 3
    # a second dataset with the same seed into the same --out: its own sources only
    d2 = tmp_path / "d2"
    _run(capfd, ["simulate", "--n", "2", "--out", str(d2), "--config", str(tiny.cfg),
                 "--shard-size", "2", "--no-progress"])
    _run(capfd, ["bench", "--data", str(d2), "--methods", "moments", "--out", str(out),
                 "--no-progress"])
    assert _indices(out / "sources_moments.fits") == [0, 1]
    # the parts of the first two sources were reused (the same rows of the same
    # configuration and seed), never stacked twice
    assert len(list((out / "parts").glob("moments-*/part-*.fits"))) == 2


def _warnings(caplog) -> list[str]:
    """The log lines of WARNING and above since the last call (the CLI prints them on
    stderr; under pytest they are captured here)."""
    lines = [r.getMessage() for r in caplog.records if r.levelname != "INFO"]
    caplog.clear()
    assert all("\n" not in line for line in lines)
    return lines


def test_case16_truncated_or_corrupt_bench_part_is_redone(tiny, tmp_path, capfd, caplog):
    out = tmp_path / "bn"
    argv = ["bench", "--data", str(tiny.ds), "--methods", "moments", "--out", str(out),
            "--chunk", "2", "--no-progress"]
    _run(capfd, argv)
    from astropy.table import Table

    first = Table.read(out / "sources_moments.fits")
    part = sorted((out / "parts").glob("moments-*/part-00000-*.fits"))[0]
    os.truncate(part, part.stat().st_size // 2)
    _warnings(caplog)
    _run(capfd, argv)
    lines = _warnings(caplog)
    assert len(lines) == 1 and "measuring it again" in lines[0], lines
    part1 = sorted((out / "parts").glob("moments-*/part-00001-*.fits"))[0]
    from astropy.io import fits

    with fits.open(part1) as h:
        off = h[1]._data_offset
    data = bytearray(part1.read_bytes())
    data[off + 9] ^= 0xFF  # in the table's data: the FITS checksum fails
    part1.write_bytes(bytes(data))
    _run(capfd, argv)
    lines = _warnings(caplog)
    assert len(lines) == 1 and "checksum" in lines[0].lower(), lines
    assert _indices(out / "sources_moments.fits") == [0, 1, 2]
    a, b = Table.read(out / "sources_moments.fits"), first
    for c in ("e1", "e2", "index"):
        assert np.array_equal(a[c], b[c])


def test_case16_corrupt_shear_shard_is_redone(tiny, tmp_path, capfd, caplog):
    out = tmp_path / "s"
    argv = ["shear", "--method", "moments", "--fields", "2", "--per-field", "4", "--out",
            str(out), "--config", str(tiny.cfg), "--bootstrap", "10", "--no-progress"]
    _run(capfd, argv)
    doc = (out / "shear.json").read_text()
    shard = out / "shards" / "shard-00000.npz"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF  # a bad CRC in one member
    shard.write_bytes(bytes(data))
    _warnings(caplog)
    _run(capfd, argv)
    lines = _warnings(caplog)
    assert len(lines) == 1 and "fails verification" in lines[0], lines
    assert (out / "shear.json").read_text() == doc


@pytest.mark.parametrize("dummy", [0])
def test_case02_simulate_bytes_independent_of_workers_and_threads(tmp_path, dummy):
    """The default configuration (the tiny one uses too few rows for OpenBLAS to split)."""
    def simulate(out, workers, env):
        e = {**os.environ, "PYTHONPATH": str(ROOT / "src"), **env}
        for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            if k not in env:
                e.pop(k, None)
        r = subprocess.run([sys.executable, "-m", "radioshear", "simulate", "--n", "1",
                            "--out", str(out), "--workers", str(workers), "--no-progress"],
                           env=e, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        assert "INFO" not in r.stderr, r.stderr  # case 22: no Dask chatter without -v
        return (out / "shards" / "shard-00000.h5").read_bytes()

    one = simulate(tmp_path / "w1", 1, {"OPENBLAS_NUM_THREADS": "2", "OMP_NUM_THREADS": "2"})
    two = simulate(tmp_path / "w2", 2, {"OMP_NUM_THREADS": "1"})
    assert one == two


def test_case03_corrupted_catalogue_is_detected(tiny, tmp_path, capfd):
    d = _copy(tiny, tmp_path)
    shard = d / "shards" / "shard-00000.h5"
    off = _catalogue_offset(shard)
    data = bytearray(shard.read_bytes())
    data[off + 48:off + 56] = b"\x01" * 8  # source 0's stored g1
    shard.write_bytes(bytes(data))
    err = _run(capfd, ["bench", "--data", str(d), "--methods", "moments", "--out",
                       str(tmp_path / "bn"), "--no-progress"], rc=2)
    assert "shard-00000.h5" in err and "checksum" in err
    err = _run(capfd, ["info", str(d), "--verify"], rc=2)
    assert "shard-00000.h5" in err
    _run(capfd, ["info", str(tiny.ds), "--verify"])


def test_case03_regenerated_observation_is_checked(tiny, tmp_path):
    d = _copy(tiny, tmp_path)
    ok = Dataset(d).observation(0, visibilities=True)
    assert ok.visibilities is not None
    m = _manifest(d)
    m["config"]["telescope"]["duration_h"] = 0.5  # a shorter track: other visibilities
    (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match="regenerated from its seed differs"):
        Dataset(d).observation(0, visibilities=True)


def test_case09_rerun_repairs_a_damaged_shard(tiny, tmp_path, capfd, caplog):
    d = _copy(tiny, tmp_path)
    good = (d / "shards" / "shard-00001.h5").read_bytes()
    shard = d / "shards" / "shard-00001.h5"
    data = bytearray(good)
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    _run(capfd, ["info", str(d), "--verify"], rc=2)
    _warnings(caplog)
    _run(capfd, ["simulate", "--n", "3", "--out", str(d), "--config", str(tiny.cfg),
                 "--shard-size", "2", "--no-progress"])
    lines = _warnings(caplog)
    assert len(lines) == 1 and "shard-00001.h5 fails verification" in lines[0], lines
    assert shard.read_bytes() == good
    _run(capfd, ["info", str(d), "--verify"])
    assert _manifest(d) == _manifest(tiny.ds)


def test_case06_edited_shard_size_is_detected(tiny, tmp_path, capfd):
    d = _copy(tiny, tmp_path)
    _edit_manifest(d, shard_size=1)
    err = _run(capfd, ["export-fits", str(d), "--source", "1", "--out",
                       str(tmp_path / "x")], rc=2)
    assert "holds sources" in err and "shard_size" in err
    assert not list(tmp_path.glob("x*"))


@pytest.mark.parametrize("edit, key", [
    ({"seed": "abc"}, "seed"),
    ({"shard_size": 0}, "shard_size"),
    ({"n_sources": 99}, "n_sources"),
    ({"config": None}, "config"),
    ("list", "JSON object"),
    ("no-config", "'config'"),
])
def test_case14_malformed_manifests(tiny, tmp_path, capfd, edit, key):
    d = _copy(tiny, tmp_path)
    if edit == "list":
        (d / "manifest.json").write_text("[1, 2]")
    elif edit == "no-config":
        m = _manifest(d)
        del m["config"]
        (d / "manifest.json").write_text(json.dumps(m))
    else:
        _edit_manifest(d, **edit)
    for argv in (["info", str(d)], ["export-fits", str(d), "--source", "2", "--out",
                                    str(tmp_path / "x")],
                 ["bench", "--data", str(d), "--methods", "moments", "--out",
                  str(tmp_path / "bn"), "--no-progress"]):
        err = _run(capfd, argv, rc=2)
        assert "manifest.json" in err and key in err, err


def test_case04_commands_never_overwrite_another_kind(tiny, tmp_path, capfd):
    d = _copy(tiny, tmp_path)
    err = _run(capfd, ["shear", "--method", "moments", "--fields", "2", "--per-field", "4",
                       "--out", str(d), "--overwrite", "--no-progress"], rc=2)
    assert "holds a radioshear dataset" in err and "shear run" in err
    assert len(list((d / "shards").glob("*.h5"))) == 2
    _run(capfd, ["info", str(d), "--verify"])
    s = tmp_path / "s"
    _run(capfd, ["shear", "--method", "moments", "--fields", "1", "--per-field", "2",
                 "--out", str(s), "--config", str(tiny.cfg), "--bootstrap", "10",
                 "--no-progress"])
    err = _run(capfd, ["simulate", "--n", "2", "--out", str(s), "--overwrite",
                       "--no-progress"], rc=2)
    assert "holds a radioshear shear run" in err and (s / "shear.json").is_file()
    err = _run(capfd, ["bench", "--data", str(tiny.ds), "--methods", "moments", "--out",
                       str(d), "--overwrite", "--no-progress"], rc=2)
    assert "holds a radioshear dataset" in err


def test_case05_plot_refuses_an_existing_file(tiny, tmp_path, capfd):
    out = tmp_path / "p.png"
    out.write_bytes(b"keep")
    err = _run(capfd, ["plot", "psf", str(tiny.ds), "--out", str(out)], rc=2)
    assert "--overwrite" in err and out.read_bytes() == b"keep"
    _run(capfd, ["plot", "psf", str(tiny.ds), "--out", str(out), "--overwrite"])
    assert out.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("body, key", [
    ("[telescope]\nefficiency = 1e-300\n", "telescope.efficiency"),
    ("[telescope]\nfrequency_hz = 1e300\n", "telescope.frequency_hz"),
    ("[population]\nflux_index = 1e308\n", "population.flux_index"),
    ("[imaging]\npixel_scale_arcsec = 3600.0\n", "imaging.pixel_scale_arcsec"),
    ("[imaging]\nimage_size = 100000\n", "imaging.image_size"),
    ("[population]\nhlr_min_arcsec = 1e-9\n", "population.hlr_min_arcsec"),
    ("[population]\nhlr_median_arcsec = 1e9\n", "population.hlr_median_arcsec"),
])
def test_case07_15_absurd_configuration_is_refused_up_front(tmp_path, capfd, body, key):
    cfg = tmp_path / "c.toml"
    cfg.write_text(body)
    err = _run(capfd, ["simulate", "--n", "1", "--out", str(tmp_path / "o"), "--config",
                       str(cfg), "--no-progress"], rc=2)
    assert key in err and str(cfg) in err, err
    assert not (tmp_path / "o").exists()


def test_case07_non_finite_images_are_never_written(tmp_path):
    n = 4
    obs = types.SimpleNamespace(dirty=np.full((n, n), np.nan), psf=np.ones((2 * n, 2 * n)),
                                true_image=np.zeros((n, n)), noise_rms=1e-6,
                                visibilities=None)
    with pytest.raises(DatasetError, match="not finite"):
        DatasetWriter(tmp_path).write_shard(0, 0, [obs], [{}], store_visibilities=False)
    assert not list(tmp_path.rglob("*.h5"))


def test_case17_sizes_that_cannot_finish_are_refused(tmp_path, capfd):
    err = _run(capfd, ["simulate", "--n", "100000000000000000000", "--out",
                       str(tmp_path / "big"), "--no-progress"], rc=2)
    assert "--n" in err and "TB" in err
    assert not (tmp_path / "big").exists()
    err = _run(capfd, ["shear", "--method", "moments", "--fields", "1", "--per-field",
                       "1000000000000", "--out", str(tmp_path / "sh"), "--no-progress"], rc=2)
    assert "--per-field" in err and "years" in err
    assert not (tmp_path / "sh").exists()


def test_case13_unwritable_outputs_are_one_line(tiny, tmp_path, capfd):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    under = str(blocker / "sub")
    for argv in (["simulate", "--n", "1", "--out", under, "--config", str(tiny.cfg),
                  "--no-progress"],
                 ["bench", "--data", str(tiny.ds), "--methods", "moments", "--out", under,
                  "--no-progress"],
                 ["shear", "--method", "moments", "--fields", "1", "--per-field", "2",
                  "--out", under, "--config", str(tiny.cfg), "--no-progress"],
                 ["simulate", "--n", "1", "--out", str(blocker), "--overwrite",
                  "--config", str(tiny.cfg), "--no-progress"],
                 ["bench", "--data", str(tiny.ds), "--methods", "moments", "--out",
                  str(blocker), "--overwrite", "--no-progress"],
                 ["plot", "psf", str(tiny.ds), "--out", str(blocker / "p.png")],
                 ["plot", "psf", str(tiny.ds), "--out", str(tmp_path / "none" / "p.png")]):
        err = _run(capfd, argv, rc=2)
        assert str(blocker) in err or "none" in err, err
    assert blocker.read_text() == "x"
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            err = _run(capfd, ["simulate", "--n", "1", "--out", str(ro / "d"), "--config",
                               str(tiny.cfg), "--no-progress"], rc=2)
            assert str(ro) in err
        finally:
            ro.chmod(0o700)


def test_case19_20_errors_name_where_a_value_came_from(tiny, tmp_path, capfd):
    d = _copy(tiny, tmp_path)
    m = _manifest(d)
    m["config"]["imaging"]["robust"] = "x"
    (d / "manifest.json").write_text(json.dumps(m))
    err = _run(capfd, ["info", str(d)], rc=2)
    assert "imaging.robust" in err and "manifest.json" in err
    cfg = tmp_path / "c.toml"
    cfg.write_text("[imaging]\nnonesuch = 1\n")
    err = _run(capfd, ["simulate", "--n", "1", "--out", str(tmp_path / "o"), "--config",
                       str(cfg)], rc=2)
    assert str(cfg) in err and "nonesuch" in err
    err = _run(capfd, ["simulate", "--n", "2", "--out", str(tiny.ds), "--config",
                       str(tiny.cfg), "--no-progress"], rc=2)
    assert "--overwrite" in err and "overwrite=True" not in err
    x = tmp_path / "x"
    _run(capfd, ["export-fits", str(tiny.ds), "--out", str(x)])
    err = _run(capfd, ["export-fits", str(tiny.ds), "--out", str(x)], rc=2)
    assert "--overwrite" in err and "overwrite=True" not in err


_ORDER = """
import sys
import numpy as np
from radioshear.methods.lensfit import kernels
if sys.argv[1] == "predict-first":  # the order of tests/test_lensfit.py
    out = np.zeros((3, 1), np.complex128)
    kernels.predict_rows(np.ones((3, 3)), np.array([1.4e9]), 1.0, 1e-10, 0.1, 0.0, 0.0, 0.0,
                         0.0, out, 0.0)
from radioshear.io.dataset import Dataset
from radioshear.methods import get_method
ds = Dataset(sys.argv[2])
m = get_method("lensfit", population=ds.config.population)
r = m.measure(ds.observation(0))
print(r.e1.hex(), r.e2.hex())
"""


def test_extra_lensfit_bits_independent_of_kernel_compile_order(tiny, tmp_path):
    """Fresh numba caches, kernels compiled in the bench's order and in the tests' order:
    the same bits (``x ** 2`` in a fast-math kernel once depended on it)."""
    def run(order):
        env = {**os.environ, "PYTHONPATH": str(ROOT / "src"),
               "NUMBA_CACHE_DIR": str(tmp_path / order)}
        r = subprocess.run([sys.executable, "-c", _ORDER, order, str(tiny.ds)], env=env,
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        return r.stdout

    assert run("bench") == run("predict-first")


def _partials(root) -> list:
    return sorted(str(p) for p in Path(root).rglob("*.partial"))


def test_case11_bench_output_appears_as_a_set(tiny, tmp_path, capfd, monkeypatch):
    """``sources_*.fits`` and ``table1.md`` go through the atomic writer; ``bench.json`` is
    removed before the outputs are rewritten and written last."""
    import errno

    from astropy.table import Table

    from radioshear.io import tables

    out = tmp_path / "bn"
    argv = ["bench", "--data", str(tiny.ds), "--methods", "moments", "--out", str(out),
            "--no-progress"]
    _run(capfd, argv)

    def half_then_full(self, path, *args, **kwargs):  # the disk fills half-way through
        Path(path).write_bytes(b"\0" * 100)
        raise OSError(errno.ENOSPC, "No space left on device")

    (out / "sources_moments.fits").unlink()
    monkeypatch.setattr(Table, "write", half_then_full)
    err = _run(capfd, argv + ["--n", "2"], rc=2)
    assert "sources_moments.fits: cannot write (No space left on device)" in err
    assert not (out / "sources_moments.fits").exists()  # never a 0-byte or half table
    assert not (out / "bench.json").exists()  # the old set is no longer complete
    assert _partials(out) == []
    monkeypatch.undo()

    from radioshear.io import atomic

    def full(path, text):  # write_text, whose disk fills half-way through
        with atomic.atomic_path(path) as tmp:
            tmp.write_text(text[:20])
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(tables, "write_text", full)  # table1.md
    err = _run(capfd, argv, rc=2)
    assert "table1.md: cannot write" in err
    assert not (out / "bench.json").exists() and _partials(out) == []
    monkeypatch.undo()
    _run(capfd, argv)
    assert json.loads((out / "bench.json").read_text())["n_sources"] == 3
    assert (out / "table1.md").read_text().startswith("Shape measurement on 3 ")


def _leave_free(mnt, n_bytes):
    """Fill the tmpfs ``mnt`` but for about ``n_bytes``."""
    free = shutil.disk_usage(mnt).free
    (mnt / "filler").write_bytes(b"\1" * max(0, free - n_bytes))


def test_case12_full_disk_is_one_line_and_leaves_nothing_partial(tiny, tmp_path, capfd,
                                                                   small_tmpfs):
    mnt = small_tmpfs("2m")
    try:
        # simulate, as a process: HDF5 used to crash (exit 139) when the disk filled
        d = mnt / "d"
        env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "OMP_NUM_THREADS": "1"}
        r = subprocess.run([sys.executable, "-m", "radioshear", "simulate", "--n", "20",
                            "--shard-size", "4", "--out", str(d), "--config", str(tiny.cfg),
                            "--no-progress"], env=env, capture_output=True, text=True,
                           timeout=600)
        assert r.returncode == 2, r.stderr
        assert r.stderr.startswith("radioshear: error: ") and r.stderr.count("\n") == 1
        assert str(d / "shards") in r.stderr and "free space" in r.stderr, r.stderr
        assert _partials(mnt) == [] and _manifest(d)["complete"] is False
        shutil.rmtree(d)
        for argv, done in (
                (["bench", "--data", str(tiny.ds), "--methods", "moments", "--out",
                  str(mnt / "bn"), "--no-progress"], mnt / "bn" / "bench.json"),
                (["shear", "--method", "moments", "--fields", "2", "--per-field", "4",
                  "--out", str(mnt / "s"), "--config", str(tiny.cfg), "--bootstrap", "10",
                  "--no-progress"], mnt / "s" / "shear.json")):
            _leave_free(mnt, 14_000)
            err = _run(capfd, argv, rc=2)
            assert str(mnt) in err and "No space left on device" in err, err
            assert _partials(mnt) == [] and not done.exists()
            (mnt / "filler").unlink()
            _run(capfd, argv)  # room again: the same command resumes and completes
            assert done.is_file()
            shutil.rmtree(done.parent)
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def test_case12_shard_larger_than_the_free_space_is_refused(tmp_path, monkeypatch):
    """Off root too: the shard writer checks the free space first (mocked here)."""
    from radioshear.errors import OutputError

    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage._replace(free=100_000))
    n = 8
    obs = types.SimpleNamespace(dirty=np.zeros((n, n)), psf=np.ones((2 * n, 2 * n)),
                                true_image=np.zeros((n, n)), noise_rms=1e-6,
                                visibilities=None)
    row = {name: 0 for name in __import__("radioshear.io.dataset", fromlist=["x"])
           .CATALOGUE_DTYPE.names}
    with pytest.raises(OutputError, match=r"shard-00000.h5: not enough free space"):
        DatasetWriter(tmp_path).write_shard(0, 0, [obs], [row], store_visibilities=False)
    assert not list(tmp_path.rglob("*.h5*"))


BAD_LAYOUT = TINY.replace("[telescope]\n", "[telescope]\nlayout = \"LAYOUT\"\n")


@pytest.mark.parametrize("command", ["simulate", "shear", "bench"])
def test_case21_layout_error_leaves_nothing(tmp_path, capfd, command):
    layout = tmp_path / "bad.csv"
    layout.write_text("garbage line\n1 2\n")
    cfg = tmp_path / "c.toml"
    cfg.write_text(BAD_LAYOUT.replace("LAYOUT", str(layout)))
    out = tmp_path / "o"
    argv = {"simulate": ["simulate", "--n", "2"],
            "shear": ["shear", "--method", "moments", "--fields", "1", "--per-field", "2"],
            "bench": ["bench", "--simulate", "2", "--methods", "moments"]}[command]
    err = _run(capfd, argv + ["--config", str(cfg), "--out", str(out), "--no-progress"],
               rc=2)
    assert "layout file" in err and str(layout) in err
    assert not out.exists()


def test_case21_failed_run_removes_the_directory_it_created(tiny, tmp_path, capfd,
                                                            monkeypatch):
    from radioshear.errors import DataError
    from radioshear.pipeline import simulate

    def fail(*args):
        raise DataError("found after the manifest was written")

    monkeypatch.setattr(simulate, "simulate_shard", fail)
    out = tmp_path / "o"
    _run(capfd, ["simulate", "--n", "2", "--out", str(out), "--config", str(tiny.cfg),
                 "--no-progress"], rc=2)
    assert not out.exists()
    d = _copy(tiny, tmp_path)  # an existing directory is never removed
    (d / "shards" / "shard-00001.h5").unlink()
    _run(capfd, ["simulate", "--n", "3", "--shard-size", "2", "--out", str(d), "--config",
                 str(tiny.cfg), "--no-progress"], rc=2)
    assert (d / "manifest.json").is_file() and (d / "shards" / "shard-00000.h5").is_file()


def test_case21_resume_removes_stale_partials(tiny, tmp_path, capfd):
    d = _copy(tiny, tmp_path)
    (d / "shards" / "shard-00007.h5.partial").write_bytes(b"killed")
    (d / "catalogue.fits.partial").write_bytes(b"killed")
    _run(capfd, ["simulate", "--n", "3", "--shard-size", "2", "--out", str(d), "--config",
                 str(tiny.cfg), "--no-progress"])
    assert _partials(d) == []
    bn = tmp_path / "bn"
    bench = ["bench", "--data", str(tiny.ds), "--methods", "moments", "--out", str(bn),
             "--no-progress"]
    _run(capfd, bench)
    (part_dir,) = (bn / "parts").iterdir()
    (part_dir / "part-00009-9-9.fits.partial").write_bytes(b"killed")
    (bn / "sources_moments.fits.partial").write_bytes(b"killed")
    _run(capfd, bench)
    assert _partials(bn) == []
    s = tmp_path / "s"
    shear = ["shear", "--method", "moments", "--fields", "1", "--per-field", "2", "--out",
             str(s), "--config", str(tiny.cfg), "--bootstrap", "10", "--no-progress"]
    _run(capfd, shear)
    (s / "shards" / "shard-00003.npz.partial").write_bytes(b"killed")
    _run(capfd, shear)
    assert _partials(s) == []
