"""Reliability of the I/O layer (issue 13): impossible MS content is refused, outputs that
are directories or sets of files appear whole or not at all, nothing is left behind."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess

import numpy as np
import pytest

from radioshear.config import ImagingConfig, SimulationConfig, TelescopeConfig
from radioshear.errors import MeasurementSetError, OutputError
from radioshear.io.atomic import OLD_SUFFIX, PARTIAL_SUFFIX, atomic_dir
from radioshear.io.fits import output_prefix, write_fits

N = 32
TEL = TelescopeConfig(duration_h=1.0, integration_s=600.0)
CFG = SimulationConfig(telescope=TEL, imaging=ImagingConfig(image_size=N))


@pytest.fixture(scope="module")
def sim():
    from radioshear.simulate import simulate_source

    obs, _ = simulate_source(0, 1, CFG, path="visibility", keep_visibilities=True)
    return obs


# -- atomic_dir -------------------------------------------------------------------------

def test_atomic_dir_moves_into_place_and_replaces_only_with_overwrite(tmp_path):
    target = tmp_path / "out.d"
    with atomic_dir(target) as tmp:
        assert tmp.name == "out.d" + PARTIAL_SUFFIX and not target.exists()
        tmp.mkdir()
        (tmp / "a").write_text("1")
    assert (target / "a").read_text() == "1"
    with pytest.raises(OutputError, match="already exists"), atomic_dir(target) as tmp:
        pytest.fail("not reached")
    with atomic_dir(target, overwrite=True) as tmp:
        tmp.mkdir()
        (tmp / "b").write_text("2")
    assert sorted(p.name for p in target.iterdir()) == ["b"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.d"]


def test_atomic_dir_cleans_up_on_every_exit_path(tmp_path):
    target = tmp_path / "out.d"
    with pytest.raises(KeyboardInterrupt), atomic_dir(target) as tmp:
        tmp.mkdir()
        (tmp / "half").write_text("x")
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(OutputError, match="out.d: cannot write.*No space"), \
            atomic_dir(target) as tmp:
        tmp.mkdir()
        raise OSError(28, "No space left on device")
    assert list(tmp_path.iterdir()) == []


def test_atomic_dir_removes_a_killed_runs_leftovers(tmp_path):
    target = tmp_path / "out.d"
    stale = tmp_path / ("out.d" + PARTIAL_SUFFIX)
    stale.mkdir()
    (stale / "junk").write_text("x")
    old = tmp_path / ("out.d" + OLD_SUFFIX)  # killed between the two renames of a swap
    old.mkdir()
    (old / "previous").write_text("p")
    with pytest.raises(OutputError, match="already exists"), atomic_dir(target):
        pass
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.d"]  # previous one is back
    assert (target / "previous").read_text() == "p"


# -- read_ms: impossible content ---------------------------------------------------------

@pytest.fixture(scope="module")
def ms_path(sim, tmp_path_factory):
    pytest.importorskip("casacore.tables")
    from radioshear.io.ms import write_ms

    return write_ms(tmp_path_factory.mktemp("ms") / "src0.ms", sim, telescope=TEL)


@pytest.fixture()
def ms_copy(ms_path, tmp_path):
    dst = tmp_path / "copy.ms"
    shutil.copytree(ms_path, dst)
    return dst


def _put(ms, column, fn, table=""):
    from casacore import tables as ct

    with ct.table(str(ms) + (f"::{table}" if table else ""), readonly=False, ack=False) as t:
        t.putcol(column, fn(t.getcol(column)))


@pytest.mark.parametrize("value", [0.0, np.nan, -1.4e9])
def test_read_ms_refuses_bad_channel_frequencies(ms_copy, value):
    from radioshear.io.ms import read_ms

    _put(ms_copy, "CHAN_FREQ", lambda f: np.full_like(f, value), "SPECTRAL_WINDOW")
    with pytest.raises(MeasurementSetError, match="copy.ms: SPECTRAL_WINDOW column CHAN_FREQ"
                       ".*expected positive frequencies") as err:
        read_ms(ms_copy)
    assert "\n" not in str(err.value)


def test_read_ms_refuses_a_non_finite_phase_centre(ms_copy):
    from radioshear.io.ms import read_ms

    _put(ms_copy, "PHASE_DIR", lambda d: np.full_like(d, np.nan), "FIELD")
    with pytest.raises(MeasurementSetError, match="FIELD column PHASE_DIR.*expected a finite"):
        read_ms(ms_copy)


def test_read_ms_refuses_zero_or_collinear_uvw(ms_copy):
    from radioshear.io.ms import read_ms

    _put(ms_copy, "UVW", np.zeros_like)
    with pytest.raises(MeasurementSetError, match="MAIN column UVW.*zero"):
        read_ms(ms_copy)
    _put(ms_copy, "UVW", lambda u: np.stack([np.arange(1.0, len(u) + 1)] * 3, axis=1))
    with pytest.raises(MeasurementSetError, match="MAIN column UVW.*one line"):
        read_ms(ms_copy)


def test_read_ms_drops_rows_with_non_finite_uvw(sim, ms_copy):
    from radioshear.io.ms import read_ms

    def spoil(u):
        u[[2, 5]] = np.nan
        u[9, 1] = np.inf
        return u

    _put(ms_copy, "UVW", spoil)
    back = read_ms(ms_copy).visibilities
    assert back.nrow == sim.visibilities.nrow - 3
    assert np.all(np.isfinite(back.uvw_m))


# -- write_ms: leftovers and disk errors -------------------------------------------------

def test_write_ms_removes_a_killed_runs_temporary(sim, tmp_path):
    from radioshear.io.ms import read_ms, write_ms

    target = tmp_path / "a.ms"
    for stale in (tmp_path / "a.ms.partial", tmp_path / ".a.ms.tmp-0123abcd"):
        stale.mkdir()
        (stale / "table.f0").write_bytes(b"\0" * 1000)
    write_ms(target, sim, telescope=TEL)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.ms"]
    assert read_ms(target).visibilities.nrow == sim.visibilities.nrow


def test_write_ms_refuses_when_the_disk_cannot_hold_it(sim, tmp_path, monkeypatch):
    from radioshear.io.ms import write_ms

    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage._replace(free=100_000))
    with pytest.raises(OutputError, match=r"b.ms: not enough free space .* MB free") as err:
        write_ms(tmp_path / "b.ms", sim, telescope=TEL)
    assert "\n" not in str(err.value)
    assert list(tmp_path.iterdir()) == []



def test_write_ms_on_a_full_disk_is_one_line_and_leaves_nothing(sim, tmp_path, small_tmpfs):
    from radioshear.io.ms import write_ms

    mnt = small_tmpfs("1m")
    try:
        with pytest.raises(OutputError, match="c.ms: not enough free space"):
            write_ms(mnt / "c.ms", sim, telescope=TEL)
        assert list(mnt.iterdir()) == []
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def test_write_ms_read_only_directory(sim, tmp_path):
    from radioshear.io.ms import write_ms

    if os.geteuid() == 0:
        pytest.skip("root writes to read-only directories (the tmpfs test covers disks)")
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o500)
    try:
        with pytest.raises(OutputError, match="ro/d.ms: cannot write"):
            write_ms(d / "d.ms", sim, telescope=TEL)
    finally:
        d.chmod(0o700)


# -- write_fits: the set, DIR/ prefixes --------------------------------------------------

def test_fits_set_appears_whole_or_not_at_all(sim, tmp_path, monkeypatch):
    from astropy.io import fits

    calls = []
    real = fits.PrimaryHDU.writeto

    def fail_on_third(self, name, *a, **k):
        calls.append(name)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")
        return real(self, name, *a, **k)

    monkeypatch.setattr(fits.PrimaryHDU, "writeto", fail_on_third)
    with pytest.raises(OutputError, match=r"x-psf.fits: cannot write \(No space") as err:
        write_fits(tmp_path / "x", sim)
    assert "\n" not in str(err.value)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    assert [p.name for p in write_fits(tmp_path / "x", sim)] == [
        "x-true.fits", "x-dirty.fits", "x-psf.fits"]


def test_fits_rerun_after_a_killed_run(sim, tmp_path):
    (tmp_path / "x-true.fits.partial").write_bytes(b"half")  # killed while writing
    write_fits(tmp_path / "x", sim)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "x-dirty.fits", "x-psf.fits", "x-true.fits"]
    (tmp_path / "x-psf.fits").unlink()  # an incomplete set (older radioshear): said so
    with pytest.raises(OutputError, match="already exists; x-psf.fits missing"):
        write_fits(tmp_path / "x", sim)


def test_fits_directory_prefix(sim, tmp_path):
    d = tmp_path / "out"
    with pytest.raises(OutputError, match="does not exist"):
        write_fits(f"{d}/", sim)
    d.mkdir()
    obs = dataclasses.replace(sim, source_id=7)
    for prefix in (f"{d}/", d):
        paths = write_fits(prefix, obs, overwrite=True)
        assert [p.parent for p in paths] == [d] * 3
        assert [p.name for p in paths] == [
            "source-7-true.fits", "source-7-dirty.fits", "source-7-psf.fits"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert output_prefix(tmp_path / "src0", 3) == tmp_path / "src0"


def test_atomic_dir_puts_the_previous_directory_back_when_the_move_fails(tmp_path,
                                                                          monkeypatch):
    import radioshear.io.atomic as atomic

    target = tmp_path / "out.d"
    target.mkdir()
    (target / "previous").write_text("p")
    real, calls = os.replace, []

    def second_fails(src, dst):
        calls.append((src, dst))
        if len(calls) == 2:
            raise OSError(30, "Read-only file system")
        return real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", second_fails)
    with pytest.raises(OutputError, match="out.d: cannot write .Read-only"), \
            atomic_dir(target, overwrite=True) as tmp:
        tmp.mkdir()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.d"]
    assert (target / "previous").read_text() == "p"


_DENIED_SCRIPT = """
import sys
import numpy as np
from radioshear.errors import OutputError
from radioshear.io.atomic import atomic_dir
from radioshear.io.fits import write_fits
from radioshear.observation import Observation
d = sys.argv[1]
obs = Observation(source_id=0, dirty=np.zeros((8, 8)), psf=np.zeros((16, 16)),
                  pixel_scale_arcsec=0.1, ra_rad=0.0, dec_rad=-0.5, noise_rms=1.0)
for what in ("fits", "dir"):
    try:
        if what == "fits":
            write_fits(d + "/x", obs)
        else:
            with atomic_dir(d + "/y.ms") as tmp:
                tmp.mkdir()
    except OutputError as exc:
        print(what, "OutputError", str(exc))
"""


def test_permission_denied_is_one_line_output_error(tmp_path):
    """As root, with the capabilities that bypass permissions dropped (issue 13's recipe);
    as another user, directly."""
    import sys

    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o500)
    cmd = [sys.executable, "-c", _DENIED_SCRIPT, str(d)]
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("root without setpriv cannot be denied permission")
        cmd = ["setpriv", "--bounding-set", "-dac_override,-dac_read_search,-fowner", "--",
               *cmd]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    finally:
        d.chmod(0o700)
    lines = out.stdout.splitlines()
    assert out.returncode == 0, out.stderr
    assert len(lines) == 2, out
    assert lines[0].startswith(f"fits OutputError {d}/x-dirty.fits: cannot write (Permission")
    assert lines[1].startswith(f"dir OutputError {d}/y.ms: cannot write (Permission")
    assert list(d.iterdir()) == []
