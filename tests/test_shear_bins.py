"""M and C in bins of a unit property (radioshear.shear.bins): analytic rows."""

import numpy as np
import pytest

from radioshear.errors import ConfigError
from radioshear.shear.bins import bias_in_bins, quantile_edges


def _rows(m_of_snr, response=None, n_fields=30, n_units=8, seed=4):
    """Noise-free paired-noise rows: ring-of-2 (90° pairs) galaxies whose measured e is
    ``e_int + (1 + m) γ`` (so the ring and sign sums leave ``(1 + m) γ`` exactly); half the
    units at SNR 50 and half at 200; ``response`` (a function of SNR) adds r11 = r22."""
    rng = np.random.default_rng(seed)
    cols = {k: [] for k in ("field", "unit", "member", "sign", "gamma1", "gamma2", "e1", "e2",
                            "weight", "flag", "e_int", "flux_jy", "snr", "hlr_arcsec")}
    if response is not None:
        cols.update({k: [] for k in ("r11", "r12", "r21", "r22")})
    for f in range(n_fields):
        g = rng.uniform(-0.02, 0.02, 2)
        for u in range(n_units):
            snr = 50.0 if u % 2 else 200.0
            e0 = rng.uniform(-0.3, 0.3, 2)
            for member, e_int in ((0, e0), (1, -e0)):  # 90° rotation: g -> -g
                for s in (1, -1):
                    e = e_int + (1 + m_of_snr(snr)) * s * g
                    vals = dict(field=f, unit=u, member=member, sign=s, gamma1=s * g[0],
                                gamma2=s * g[1], e1=e[0], e2=e[1], weight=1.0, flag=0,
                                e_int=float(np.hypot(*e0)), flux_jy=1e-4, snr=snr,
                                hlr_arcsec=0.5)
                    if response is not None:
                        vals.update(r11=response(snr), r12=0.0, r21=0.0, r22=response(snr))
                    for k, v in vals.items():
                        cols[k].append(v)
    return {k: np.asarray(v) for k, v in cols.items()}


def _m(snr):
    return 0.05 if snr < 100 else -0.02


def test_each_bin_has_its_own_multiplicative_bias():
    got = bias_in_bins(_rows(_m), "snr", [0, 100, 300], n_boot=50)
    assert [b["n_galaxies"] for b in got] == [30 * 4 * 2, 30 * 4 * 2]
    np.testing.assert_allclose([b["M"] for b in got], [[0.05, 0.05], [-0.02, -0.02]],
                               atol=1e-12)
    np.testing.assert_allclose([b["C"] for b in got], 0.0, atol=1e-12)
    assert [b["median"] for b in got] == [50.0, 200.0]


def test_a_bins_own_response_calibrates_it():
    rows = _rows(_m, response=lambda snr: 1 + _m(snr))
    got = bias_in_bins(rows, "snr", [0, 100, 300], n_boot=50)
    np.testing.assert_allclose([b["M"] for b in got], 0.0, atol=1e-12)


def test_the_last_bin_is_closed_and_an_empty_bin_has_no_estimate():
    got = bias_in_bins(_rows(_m), "snr", [0, 50, 150, 200], n_boot=50)
    assert [b["n_galaxies"] for b in got] == [0, 240, 240]
    assert got[0]["M"] == [None, None]


def test_quantile_edges_cover_every_value():
    e = quantile_edges([3.0, 1.0, 2.0, 4.0, np.nan], 2)
    np.testing.assert_allclose(e, [1.0, 2.5, 4.0])


@pytest.mark.parametrize("kw, name", [({"column": "size"}, "column"),
                                      ({"edges": [1.0]}, "edges"),
                                      ({"edges": [2.0, 1.0]}, "edges"),
                                      ({"edges": [0.0, np.inf]}, "edges")])
def test_bad_bins(kw, name):
    args = {"column": "snr", "edges": [0, 300], **kw}
    with pytest.raises(ConfigError, match=name):
        bias_in_bins(_rows(_m, n_fields=3), args["column"], args["edges"])


@pytest.mark.parametrize("n", [0, 1.5, True])
def test_bad_bin_count(n):
    with pytest.raises(ConfigError, match="n_bins"):
        quantile_edges([1.0, 2.0], n)
