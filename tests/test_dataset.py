"""Datasets: determinism across workers, resume, regeneration, integrity errors."""

import json
import os

import numpy as np
import pytest

from radioshear.errors import DatasetError, OutputError
from radioshear.io.dataset import Dataset
from radioshear.pipeline import SimulationRun, simulate, simulate_dataset
from radioshear.simulate import simulate_source


def _simulate(out, **kw):
    return simulate_dataset(SimulationRun(out=out, **kw))


def _arrays(ds):
    out = []
    for i in range(len(ds)):
        o = ds.observation(i)
        out.append((o.true_image, o.dirty, o.psf))
    return out, ds.catalogue()


def test_dataset_matches_direct_simulation(tmp_path, tiny_cfg):
    ds = _simulate(tmp_path / "d", n=5, seed=11, config=tiny_cfg, shard_size=2,
                   progress=False)
    assert len(ds) == 5 and ds.manifest["complete"]
    assert (tmp_path / "d" / "catalogue.fits").is_file()
    for i in (0, 4):
        obs, row = simulate_source(i, 11, tiny_cfg)
        got = ds.observation(i)
        np.testing.assert_array_equal(got.dirty, obs.dirty)
        np.testing.assert_array_equal(got.true_image, obs.true_image)
        np.testing.assert_array_equal(got.psf, obs.psf.astype(np.float32).astype(float))
        assert got.catalogue["snr"] == row["snr"] and got.catalogue["seed"] == row["seed"]
    from astropy.table import Table

    t = Table.read(tmp_path / "d" / "catalogue.fits")
    assert len(t) == 5 and str(t["flux_jy"].unit) == "Jy"


def test_same_seed_same_dataset_whatever_the_worker_count(tmp_path, tiny_cfg):
    a = _simulate(tmp_path / "a", n=4, seed=3, config=tiny_cfg, shard_size=1,
                  workers=1, progress=False)
    b = _simulate(tmp_path / "b", n=4, seed=3, config=tiny_cfg, shard_size=1,
                  workers=2, progress=False)
    (xa, ca), (xb, cb) = _arrays(a), _arrays(b)
    np.testing.assert_array_equal(ca, cb)
    for ta, tb in zip(xa, xb, strict=True):
        for u, v in zip(ta, tb, strict=True):
            np.testing.assert_array_equal(u, v)
    c = _simulate(tmp_path / "c", n=4, seed=4, config=tiny_cfg, shard_size=1,
                  progress=False)
    assert not np.array_equal(c.catalogue()["flux_jy"], ca["flux_jy"])


def test_interrupted_run_resumes_without_redoing_shards(tmp_path, tiny_cfg, monkeypatch):
    root = tmp_path / "r"
    real = simulate.simulate_shard

    def dies_on_shard_2(*args):
        if args[1] == 2:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(simulate, "simulate_shard", dies_on_shard_2)
    with pytest.raises(KeyboardInterrupt):
        _simulate(root, n=6, seed=8, config=tiny_cfg, shard_size=2, progress=False)
    with pytest.raises(DatasetError, match="incomplete"):
        Dataset(root)
    first = (root / "shards" / "shard-00000.h5").stat()
    assert not (root / "shards" / "shard-00002.h5").exists()
    calls = []

    def counting(*args):
        calls.append(args[1])
        return real(*args)

    monkeypatch.setattr(simulate, "simulate_shard", counting)
    ds = _simulate(root, n=6, seed=8, config=tiny_cfg, shard_size=2, progress=False)
    assert calls == [2]
    assert (root / "shards" / "shard-00000.h5").stat().st_mtime_ns == first.st_mtime_ns
    ref = _simulate(tmp_path / "ref", n=6, seed=8, config=tiny_cfg, shard_size=2,
                    progress=False)
    np.testing.assert_array_equal(ds.observation(5).dirty, ref.observation(5).dirty)


def test_visibilities_regenerate_bit_identically(tmp_path, tiny_cfg):
    stored = _simulate(tmp_path / "s", n=2, seed=21, config=tiny_cfg, shard_size=2,
                       store_visibilities=True, progress=False)
    plain = _simulate(tmp_path / "p", n=2, seed=21, config=tiny_cfg, shard_size=2,
                      progress=False)
    a = stored.observation(1, visibilities=True).visibilities
    b = plain.observation(1, visibilities=True).visibilities
    for name in ("uvw_m", "vis", "sigma", "weight", "model", "time_s", "ant1", "ant2"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.n_visibilities == 115_836
    np.testing.assert_array_equal(stored.observation(1).dirty, plain.observation(1).dirty)


def test_parameters_mismatch_and_foreign_directory(tmp_path, tiny_cfg):
    _simulate(tmp_path / "d", n=2, seed=1, config=tiny_cfg, shard_size=2,
              progress=False)
    with pytest.raises(OutputError, match="different parameters"):
        _simulate(tmp_path / "d", n=3, seed=1, config=tiny_cfg, progress=False)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="not a radioshear dataset"):
        _simulate(tmp_path / "other", n=1, seed=1, config=tiny_cfg, progress=False)


def test_corrupt_and_missing_pieces_give_clear_errors(tmp_path, tiny_cfg):
    root = tmp_path / "d"
    _simulate(root, n=4, seed=2, config=tiny_cfg, shard_size=2, progress=False)
    with pytest.raises(DatasetError, match="no such directory"):
        Dataset(tmp_path / "nope")
    with pytest.raises(DatasetError, match="no manifest"):
        Dataset(tmp_path)
    shard = root / "shards" / "shard-00001.h5"
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) // 3])  # truncated
    ds = Dataset(root)
    ds.observation(0)  # an intact shard still reads
    with pytest.raises(DatasetError, match="corrupt or truncated"):
        ds.observation(3)
    os.remove(shard)
    with pytest.raises(DatasetError, match="missing"):
        Dataset(root).observation(2)
    with pytest.raises(DatasetError, match="out of range"):
        Dataset(root).observation(4)
    m = json.loads((root / "manifest.json").read_text())
    m["format"] = "something-else"
    (root / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(DatasetError, match="format"):
        Dataset(root)
    (root / "manifest.json").write_text("{not json")
    with pytest.raises(DatasetError, match="unreadable"):
        Dataset(root)
