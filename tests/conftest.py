"""Shared fixtures: a tiny telescope (1 h track, 6 integrations) and a 64-pixel image grid.

The full reference configuration (1,853,376 visibilities, 128² pixels) is used only where a
test is about it (counts, the 0.71 µJy noise level); everything else runs on the tiny one.
"""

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
