"""Shared fixtures: a tiny telescope (1 h track, 6 integrations) and a 64-pixel image grid.

The full reference configuration (1,853,376 visibilities, 128² pixels) is used only where a
test is about it (counts, the 0.71 µJy noise level); everything else runs on the tiny one.
"""

import os
import shutil
import subprocess

import numpy as np
import pytest

from radioshear.config import ImagingConfig, SimulationConfig, TelescopeConfig


@pytest.fixture(scope="session")
def tiny_cfg() -> SimulationConfig:
    return SimulationConfig(telescope=TelescopeConfig(duration_h=1.0, integration_s=600.0,
                                                      hour_angle_start_h=-0.5),
                            imaging=ImagingConfig(image_size=64))


@pytest.fixture(scope="session")
def tiny_coverage(tiny_cfg):
    from radioshear.telescope import instrument

    inst = instrument(tiny_cfg.telescope)
    return inst, inst.coverage(np.deg2rad(-30.0))


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def small_tmpfs(tmp_path):
    """``mount(size="2m")`` mounts a small tmpfs under ``tmp_path`` and returns its path:
    a disk that fills on demand.  Skips unless the tests run as root with ``mount``; the
    test unmounts it (``umount``) when done."""

    def mount(size: str = "2m"):
        if os.geteuid() != 0 or shutil.which("mount") is None:
            pytest.skip("a full disk is tested on a small tmpfs, and mounting one needs root")
        mnt = tmp_path / "tiny"
        mnt.mkdir()
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)],
                           capture_output=True, check=False)
        if r.returncode:
            pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
        return mnt

    return mount
