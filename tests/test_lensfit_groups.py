"""Source separation in fit_field: joint fits of overlapping groups, facet, subtract.

The 1 h track of conftest (``tiny_coverage``), exponential discs with radiometer noise.
"""

import math

import numpy as np
import pytest

from radioshear.constants import ARCSEC_TO_RAD
from radioshear.errors import ConfigError
from radioshear.methods.lensfit import LensFit, fit_field, predict_source
from radioshear.methods.lensfit.groups import (
    GROUP_LINK_ALPHA,
    nearest_neighbour,
    overlap_groups,
    profile_overlap,
)
from radioshear.observation import Visibilities


def _vis(tiny_coverage, gals, seed):
    """Noisy visibilities of ``gals``: (flux Jy, α ″, g1, g2, x ″ West, y ″ North)."""
    inst, cov = tiny_coverage
    n = cov.uvw_m.shape[0]
    sigma = inst.sigma_rows()
    vis = Visibilities(uvw_m=cov.uvw_m, freq_hz=inst.freq_hz,
                       vis=np.zeros((n, len(inst.freq_hz)), complex), sigma=sigma,
                       ant1=cov.ant1, ant2=cov.ant2, time_s=cov.time_s)
    rng = np.random.default_rng(seed)
    data = sigma[:, None] * (rng.normal(size=vis.vis.shape) + 1j * rng.normal(size=vis.vis.shape))
    lm = []
    for f, a, g1, g2, x, y in gals:
        l0, m0 = -x * ARCSEC_TO_RAD, y * ARCSEC_TO_RAD
        data = data + predict_source(vis, np.array([f, math.log(a * ARCSEC_TO_RAD), g1, g2,
                                                    0.0, 0.0]), l0, m0)
        lm.append((l0, m0))
    return Visibilities(**{**vis.__dict__, "vis": data}), np.array(lm)


@pytest.fixture(scope="module")
def lf():
    return LensFit(pixel_window=None)


def test_link_constant_is_the_one_percent_overlap():
    """GROUP_LINK_ALPHA is where two equal exponentials' normalised overlap is 1 %."""
    assert profile_overlap(0.0) == pytest.approx(1.0, abs=1e-6)
    assert profile_overlap(GROUP_LINK_ALPHA) == pytest.approx(0.01, abs=2e-4)
    assert profile_overlap(4.0) == pytest.approx(0.139, abs=2e-3)


def test_overlap_groups_link_friends_of_friends():
    a = 1.0 * ARCSEC_TO_RAD
    lm = np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0], [40.0, 0.0]]) * ARCSEC_TO_RAD
    groups = overlap_groups(lm, np.array([a, a, a, np.nan]))
    assert [g.tolist() for g in groups] == [[0, 1, 2]]
    assert overlap_groups(lm, np.full(4, 0.5 * a)) == []  # 5″ > 7.37 × 0.5″
    assert np.allclose(nearest_neighbour(lm) / ARCSEC_TO_RAD, [5, 5, 5, 30])
    assert nearest_neighbour(lm[:1])[0] == np.inf
    beyond = nearest_neighbour(lm, 6.0 * ARCSEC_TO_RAD) / ARCSEC_TO_RAD
    assert np.allclose(beyond, [10, 35, 10, 30])  # the overlapping ones passed over


def test_joint_fit_of_an_overlapping_pair_beats_subtraction(tiny_coverage, lf):
    """Two exponentials 1.5″ apart (α 0.5″ and 0.4″: ρ ≈ 0.3), no catalogue: the joint
    fit's shapes are closer to the truth than subtraction's (summed |Δg| 0.04 against
    0.50 at this seed: less than half) and its errors, marginal over the neighbour, are larger than
    the conditional ones."""
    gals = [(4e-4, 0.5, 0.3, -0.1, 0.0, 0.0), (3e-4, 0.4, -0.2, 0.25, 1.2, 0.9)]
    vis, lm = _vis(tiny_coverage, gals, seed=5)
    sub = fit_field(vis, lm, method=lf, separation="subtract")
    joint = fit_field(vis, lm, method=lf, separation="joint")
    truth = np.array([g[2:4] for g in gals])

    def miss(res):
        return float(np.sum(np.abs(np.array([[r.e1, r.e2] for r in res]) - truth)))

    assert all(r.flag == 0 for r in joint)
    assert all(r.extra["group_size"] == 2 for r in joint)
    assert miss(joint) < 0.5 * miss(sub)
    assert miss(joint) < 0.1
    for r in joint:
        assert r.e1_err >= r.extra["e1_cond_err"] and r.e2_err >= r.extra["e2_cond_err"]


def test_separations_agree_for_an_isolated_source(tiny_coverage, lf):
    """One source: facet, subtract and joint give its shape to within 0.05 σ."""
    vis, lm = _vis(tiny_coverage, [(3e-4, 0.5, 0.2, -0.15, 2.0, -1.0)], seed=8)
    res = {s: fit_field(vis, lm, method=lf, separation=s)[0]
           for s in ("facet", "subtract", "joint")}
    ref = res["subtract"]
    assert ref.flag == 0 and "group_size" not in res["joint"].extra
    for r in res.values():
        assert r.flag == 0
        assert abs(r.e1 - ref.e1) < 0.05 * ref.e1_err and abs(r.e2 - ref.e2) < 0.05 * ref.e2_err


def test_separation_is_checked(tiny_coverage, lf):
    vis, lm = _vis(tiny_coverage, [(3e-4, 0.5, 0.0, 0.0, 0.0, 0.0)], seed=1)
    with pytest.raises(ConfigError, match="fit_field.separation"):
        fit_field(vis, lm, method=lf, separation="deblend")
