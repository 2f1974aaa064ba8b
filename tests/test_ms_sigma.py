"""read_ms(sigma=...): σ from the radiometer equation or the data's scatter, for a
Measurement Set whose noise column is zero (RadioLensfit2's simulator writes SIGMA = 0)."""

import numpy as np
import pytest

from radioshear.errors import ConfigError, MeasurementSetError
from radioshear.observation import Observation


@pytest.fixture(scope="module")
def zero_sigma_ms(tiny_cfg, tmp_path_factory):
    """A pure-noise MS of the tiny pointing, its σ columns then zeroed; and the true σ."""
    from casacore import tables as ct

    from radioshear.io import ms
    from radioshear.simulate import Pointing

    p = Pointing(tiny_cfg.telescope, tiny_cfg.imaging, dec_rad=np.deg2rad(-30.0))
    noise = p.draw_noise(np.random.default_rng(77))
    vis = p.visibilities(np.zeros_like(noise), noise)
    obs = Observation(source_id=0, dirty=np.zeros((1, 1)), psf=np.zeros((2, 2)),
                      pixel_scale_arcsec=tiny_cfg.imaging.pixel_scale_arcsec, ra_rad=0.0,
                      dec_rad=p.dec_rad, noise_rms=0.0, visibilities=vis)
    path = ms.write_ms(tmp_path_factory.mktemp("sigma") / "zero.ms", obs,
                       telescope=tiny_cfg.telescope)
    with ct.table(str(path), readonly=False, ack=False) as t:
        for name in ("SIGMA_SPECTRUM", "SIGMA", "WEIGHT_SPECTRUM", "WEIGHT"):
            if name in t.colnames():
                t.putcol(name, np.zeros_like(t.getcol(name)))
    return path, p.sigma


def test_zero_sigma_is_refused_with_the_way_on(zero_sigma_ms):
    from radioshear.io.ms import read_ms

    path, _ = zero_sigma_ms
    with pytest.raises(MeasurementSetError, match="sigma='radiometer'"):
        read_ms(path)


def test_radiometer_sigma_is_the_simulators(zero_sigma_ms):
    from radioshear.io.ms import read_ms

    path, sigma = zero_sigma_ms
    got = read_ms(path, sigma="radiometer").visibilities.sigma
    np.testing.assert_allclose(np.broadcast_to(np.asarray(got).reshape(len(sigma), -1)[:, 0],
                                               sigma.shape), sigma, rtol=1e-6)


def test_scatter_sigma_estimates_the_noise(zero_sigma_ms):
    """Pure noise: 1.4826 MAD of 2 N values is σ within a few 1/sqrt(2N) (fixed seed)."""
    from radioshear.io.ms import read_ms

    path, sigma = zero_sigma_ms
    got = np.asarray(read_ms(path, sigma="scatter").visibilities.sigma)
    n = 2 * sigma.size
    assert np.all(got == got.flat[0])  # one σ for every row (one channel here)
    assert got.flat[0] == pytest.approx(float(sigma[0]), rel=4 * 1.17 / np.sqrt(n))


def test_sigma_source_is_checked(zero_sigma_ms):
    from radioshear.io.ms import read_ms

    with pytest.raises(ConfigError, match="sigma"):
        read_ms(zero_sigma_ms[0], sigma="weights")


def test_measure_command_takes_sigma(zero_sigma_ms, capsys):
    from radioshear.cli import main

    path, _ = zero_sigma_ms
    assert main(["measure", str(path), "--method", "moments"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sigma='radiometer'" in err[0]
    assert main(["measure", str(path), "--method", "moments", "--sigma", "radiometer"]) == 0
