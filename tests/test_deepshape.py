"""DeepShape: HQS against a direct solve, equivariance, training/resume, the shipped model."""

import dataclasses
import json
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("e2cnn")
pytest.importorskip("deepinv")

from radioshear.errors import ConfigError, DatasetError, Flag  # noqa: E402
from radioshear.learn import hqs, training  # noqa: E402
from radioshear.learn.modeldir import SHIPPED_MODEL, DeepShapeModel  # noqa: E402
from radioshear.learn.networks import EquivariantEncoder, PSFAutoencoder, ShapeNet  # noqa: E402
from radioshear.learn.trainset import TrainSet, crop_center, make_trainset  # noqa: E402

TINY = {"denoiser": {"nc": [4, 8, 8, 8], "nb": 1, "scale": 10.0},
        "psf-encoder": {"width": 1, "n_scalar": 2, "n_spin2": 1, "hidden": 8},
        "shape-net": {"width": 1, "n_scalar": 2, "n_spin2": 2, "hidden": 8}}


# --- HQS ---------------------------------------------------------------------------------
def _circulant(psf):
    """Dense matrix of circular convolution by ``psf`` (peak at [n/2, n/2]) on n×n."""
    n = psf.shape[0]
    k = np.fft.ifftshift(psf)
    mat = np.empty((n * n, n * n))
    for j in range(n * n):
        e = np.zeros(n * n)
        e[j] = 1.0
        mat[:, j] = np.real(np.fft.ifft2(np.fft.fft2(e.reshape(n, n)) * np.fft.fft2(k))).ravel()
    return mat


def test_hqs_data_step_equals_the_direct_solve():
    rng = np.random.default_rng(1)
    n = 12
    yy, xx = np.mgrid[0:n, 0:n] - n // 2
    psf = np.exp(-(xx**2 + 2 * yy**2 + xx * yy) / 3.0)  # asymmetric: H is not symmetric
    psf += 0.05 * rng.standard_normal((n, n))
    psf[n // 2, n // 2] = 1.0
    d = rng.standard_normal((n, n))
    z = rng.standard_normal((n, n))
    mu = 0.37
    h = _circulant(psf)
    direct = np.linalg.solve(h.T @ h + mu * np.eye(n * n), h.T @ d.ravel() + mu * z.ravel())
    t = lambda a: torch.tensor(a[None], dtype=torch.float64)  # noqa: E731
    got = hqs.data_step(torch.fft.rfft2(t(d)), hqs.psf_transfer(t(psf)), t(z), mu)
    np.testing.assert_allclose(got[0].numpy().ravel(), direct, rtol=1e-9, atol=1e-10)


def test_hqs_schedule_and_support():
    s = hqs.HQSSchedule(n_iter=5, lam=0.2, sigma_max=4.0, sigma_min=0.5)
    np.testing.assert_allclose(s.sigmas()[[0, -1]], [4.0, 0.5])
    np.testing.assert_allclose(s.mus(), 0.2 / s.sigmas() ** 2)
    with pytest.raises(ConfigError, match="hqs.sigma_min"):
        hqs.HQSSchedule(sigma_min=5.0, sigma_max=1.0)
    with pytest.raises(ConfigError, match="hqs.n_iter"):
        hqs.HQSSchedule(n_iter=0)
    seen = []

    def identity(x, sigma):
        seen.append(float(sigma[0]))
        return x

    d = torch.randn(3, 96, 96)
    psf = torch.zeros(3, 96, 96)
    psf[:, 48, 48] = 1.0
    z = hqs.reconstruct(d, psf, identity, s)
    assert z.shape == d.shape
    np.testing.assert_allclose(seen, s.sigmas(), rtol=1e-6)
    inside = torch.zeros(96, 96, dtype=bool)
    inside[16:80, 16:80] = True
    assert torch.all(z[:, ~inside] == 0)
    # delta PSF + identity denoiser: z_{k+1} = (d + mu_k z_k) / (1 + mu_k) in the support
    want = np.zeros(d[:, inside].shape)
    for mu in s.mus():
        want = (d[:, inside].numpy() + mu * want) / (1 + mu)
    np.testing.assert_allclose(z[:, inside].numpy(), want, rtol=1e-5, atol=1e-5)


def test_hqs_returns_the_last_data_consistent_image():
    """With an identity denoiser z_K = DN(i_K) = i_K; the flag changes nothing else."""
    s = hqs.HQSSchedule(n_iter=3, lam=0.2, sigma_max=4.0, sigma_min=0.5)
    torch.manual_seed(4)
    d = torch.randn(2, 96, 96)
    psf = torch.rand(2, 96, 96) * 0.1
    psf[:, 48, 48] = 1.0
    ident = lambda x, sigma: x  # noqa: E731
    z, xk = hqs.reconstruct(d, psf, ident, s, return_data_step=True)
    torch.testing.assert_close(z, hqs.reconstruct(d, psf, ident, s), rtol=0, atol=0)
    torch.testing.assert_close(xk, z, rtol=0, atol=0)
    # a denoiser that shrinks: the data step is what it was given, not its output
    half = lambda x, sigma: 0.5 * x  # noqa: E731
    z, xk = hqs.reconstruct(d, psf, half, s, return_data_step=True)
    torch.testing.assert_close(z, 0.5 * xk, rtol=1e-6, atol=1e-7)
    assert torch.all(xk[:, :16] == 0) and xk[:, 16:80, 16:80].abs().max() > 0


# --- equivariance ------------------------------------------------------------------------
def _rot(x, k=1):
    return torch.rot90(x, k, dims=(-2, -1))


def test_encoder_scalars_are_invariant_and_spin2_flips_under_90_degrees():
    torch.manual_seed(0)
    enc = EquivariantEncoder(width=1, n_scalar=3, n_spin2=2).eval()
    x = torch.randn(2, 1, 65, 65)
    with torch.no_grad():
        s0, v0 = enc(x)
        s1, v1 = enc(_rot(x))
        s2, v2 = enc(_rot(x, 2))
    torch.testing.assert_close(s1, s0, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(v1, -v0, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(v2, v0, atol=1e-5, rtol=1e-4)
    assert v0.abs().max() > 1e-4


def test_shape_net_rotating_image_and_psf_by_90_degrees_negates_e():
    torch.manual_seed(1)
    ae = PSFAutoencoder(width=1, n_scalar=2, n_spin2=1, hidden=8)
    net = ShapeNet(ae.encoder, width=1, n_scalar=2, n_spin2=2, hidden=8).eval()
    img, psf, extra = torch.randn(3, 1, 65, 65), torch.randn(3, 1, 65, 65), torch.randn(3, 2)
    with torch.no_grad():
        e0 = net(img, psf, extra)
        e1 = net(_rot(img), _rot(psf), extra)
    torch.testing.assert_close(e1, -e0, atol=1e-5, rtol=1e-4)
    assert not any(p.requires_grad for p in net.psf.parameters())


def test_two_channel_shape_net_is_equivariant_and_extends_a_one_channel_net_exactly():
    torch.manual_seed(5)
    ae = PSFAutoencoder(width=1, n_scalar=2, n_spin2=1, hidden=8)
    one = ShapeNet(ae.encoder, width=1, n_scalar=2, n_spin2=2, hidden=8).eval()
    two = ShapeNet(ae.encoder, width=1, n_scalar=2, n_spin2=2, hidden=8, in_channels=2)
    img, psf, extra = torch.randn(3, 2, 65, 65), torch.randn(3, 1, 65, 65), torch.randn(3, 2)
    two.eval()
    with torch.no_grad():  # random second-channel weights: still exactly equivariant
        torch.testing.assert_close(two(_rot(img), _rot(psf), extra), -two(img, psf, extra),
                                   atol=1e-5, rtol=1e-4)
    two.load_fewer_channels(one.state_dict())
    with torch.no_grad():
        torch.testing.assert_close(two(img, psf, extra), one(img[:, :1], psf, extra),
                                   rtol=0, atol=1e-6)
    two.train()
    two(img, psf, extra).sum().backward()
    assert two.galaxy.extra_in[0].weights.grad.abs().sum() > 0  # the new branch learns
    with pytest.raises(DatasetError, match="shape-net weights"):
        two.load_fewer_channels({"galaxy.bogus": torch.zeros(1)})
    with pytest.raises(ConfigError, match="encoder input"):
        one(img, psf, extra)  # two channels into a one-channel network


def test_head_rotates_e_with_the_spin2_features_at_any_angle():
    """The head alone: rotate every galaxy and PSF spin-2 vector by 2α (a rotation of the
    sky by α) and the output turns by 2α; a sign error in the handedness, in the relative
    orientation terms or between branches would show here (not under 90°)."""

    class Fixed(torch.nn.Module):
        def __init__(self, s, v):
            super().__init__()
            self.s, self.v, self.n_scalar, self.n_spin2 = s, v, s.shape[1], v.shape[1]

        def forward(self, x):
            return self.s, self.v

    torch.manual_seed(2)
    sg, vg = torch.randn(4, 3), torch.randn(4, 2, 2)
    sp, vp = torch.randn(4, 2), torch.randn(4, 1, 2)
    net = ShapeNet(Fixed(sp, vp), width=1, n_scalar=3, n_spin2=2, hidden=8).eval()
    dummy = torch.zeros(4, 1, 65, 65)
    extra = torch.randn(4, 2)

    def rot(v, a):
        c, s = math.cos(a), math.sin(a)
        return torch.stack((c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]), -1)

    with torch.no_grad():
        net.galaxy = Fixed(sg, vg)
        net.psf = Fixed(sp, vp)
        e0 = net(dummy, dummy, extra)
        for a in (0.3, 1.1, 2.5):
            net.galaxy = Fixed(sg, rot(vg, a))
            net.psf = Fixed(sp, rot(vp, a))
            torch.testing.assert_close(net(dummy, dummy, extra), rot(e0, a), atol=1e-5,
                                       rtol=1e-4)
        # rotating only the galaxy is not a symmetry: the PSF terms must matter
        net.psf = Fixed(sp, vp)
        assert (net(dummy, dummy, extra) - rot(e0, 1.1)).abs().max() > 1e-3


def test_rotate_about_centre_is_a_c4_action_fixing_the_centre():
    x = torch.randn(2, 16, 16)
    for k in range(4):
        y = hqs.rotate_about_centre(x, k)
        assert torch.equal(y[:, 8, 8], x[:, 8, 8])
        torch.testing.assert_close(hqs.rotate_about_centre(y, 4 - k), x, rtol=0, atol=0)
    torch.testing.assert_close(hqs.rotate_about_centre(hqs.rotate_about_centre(x, 1), 1),
                               hqs.rotate_about_centre(x, 2), rtol=0, atol=0)


def test_crop_center_keeps_the_phase_centre_pixel():
    img = np.zeros((128, 128))
    img[64, 64] = 1.0
    assert crop_center(img, 65)[32, 32] == 1.0 and crop_center(img, 64)[32, 32] == 1.0
    np.testing.assert_array_equal(crop_center(img, 65), np.rot90(crop_center(img, 65)))


# --- training: tiny networks, tiny data --------------------------------------------------
@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("trainset")
    make_trainset(out, n_pointings=2, per_pointing=4, seed=3, progress=False)
    return TrainSet(out)


def test_trainset_contents(tiny_set):
    t = tiny_set
    assert len(t) == 8 and len(t.val) == 4 and len(t.train) == 4
    assert t.data["true"].shape == (8, 65, 65) and t.data["dirty"].shape == (8, 128, 128)
    np.testing.assert_allclose(t.data["psf"][:, 64, 64], 1.0, rtol=1e-6)
    # the crop holds the galaxy: nearly all its flux (Sérsic n = 2 wings reach past it)
    frac = t.data["true"].sum(axis=(1, 2)) / t.data["flux_jy"]
    assert np.all(frac > 0.93) and np.all(frac <= 1 + 1e-4) and np.median(frac) > 0.99
    assert np.all(np.abs(t.data["g"]) < 1)


def test_trainset_is_reproducible(tiny_set, tmp_path):
    make_trainset(tmp_path, n_pointings=2, per_pointing=4, seed=3, progress=False)
    again = TrainSet(tmp_path)
    for k in ("true", "dirty", "psf", "g"):
        np.testing.assert_array_equal(again.data[k], tiny_set.data[k])


@pytest.fixture(scope="module")
def tiny_model(tiny_set, tmp_path_factory):
    out = tmp_path_factory.mktemp("model")
    kw = {"batch": 4, "progress": False, "checkpoint_every": 2}
    _train(training.train_denoiser, tiny_set, out, steps=2, arch=TINY["denoiser"], **kw)
    _train(training.train_psf_encoder, tiny_set, out, steps=2, arch=TINY["psf-encoder"], **kw)
    training.tune_schedule(tiny_set, out, n_val=2, lams=(0.1, 1.0), sigma_mins=(0.5,),
                           n_iters=(2, 3), base_iter=2, progress=False)
    _train(training.train_shape_net, tiny_set, out, stage="noiseless", steps=2,
                             arch=TINY["shape-net"], **kw)
    _train(training.train_shape_net, tiny_set, out, stage="finetune", steps=2, **kw)
    return out


def test_training_writes_every_part_with_provenance(tiny_model):
    man = json.loads((tiny_model / "manifest.json").read_text())
    assert set(man) == {"denoiser", "psf-encoder", "hqs", "shape-net"}
    assert man["shape-net"]["stage"] == "finetune"
    assert man["shape-net"]["previous_stage"]["stage"] == "noiseless"
    assert man["denoiser"]["trainset_seed"] == 3 and man["denoiser"]["steps"] == 2
    assert "git_revision" in man["denoiser"]
    for f in ("denoiser-curve.png", "shape-net-noiseless-curve.png", "shape-net-noiseless.pt",
              "shape-net-finetune-curve.png", "hqs.json"):
        assert (tiny_model / f).stat().st_size > 0
    search = json.loads((tiny_model / "hqs.json").read_text())["search"]
    assert len(search) == 3 and all(math.isfinite(r["score"]) for r in search)


def _train(fn, data, out, **kw):
    """Call the training ``fn`` with a TrainingParams of the loop keywords in ``kw``."""
    shape = {k: kw.pop(k) for k in ("stage", "init", "in_channels") if k in kw}
    return fn(data, out, training.TrainingParams(**kw), **shape)


def _killed_after_first_checkpoint(monkeypatch, train, *args, **kw):
    """Run ``train`` until its first checkpoint is written, then interrupt it."""
    save = training.TrainingLoop._save

    def killed(self, step):
        save(self, step)
        raise KeyboardInterrupt

    monkeypatch.setattr(training.TrainingLoop, "_save", killed)
    with pytest.raises(KeyboardInterrupt):
        _train(train, *args, **kw)
    monkeypatch.setattr(training.TrainingLoop, "_save", save)


def _assert_same_weights(path_a, path_b):
    a = torch.load(path_a, weights_only=True)["state_dict"]
    b = torch.load(path_b, weights_only=True)["state_dict"]
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)


def test_interrupted_training_resumes_bit_identically(tiny_set, tmp_path, monkeypatch):
    kw = {"steps": 4, "batch": 4, "progress": False, "checkpoint_every": 2,
          "arch": TINY["denoiser"]}
    _train(training.train_denoiser, tiny_set, tmp_path / "a", **kw)
    _killed_after_first_checkpoint(monkeypatch, training.train_denoiser, tiny_set,
                                   tmp_path / "b", **kw)
    assert not (tmp_path / "b" / "denoiser.pt").exists()
    _train(training.train_denoiser, tiny_set, tmp_path / "b", **kw)
    _assert_same_weights(tmp_path / "a" / "denoiser.pt", tmp_path / "b" / "denoiser.pt")
    # an unfinished checkpoint of a different training is not silently continued ...
    _killed_after_first_checkpoint(monkeypatch, training.train_denoiser, tiny_set,
                                   tmp_path / "c", **kw)
    with pytest.raises(ConfigError, match="unfinished training"):
        _train(training.train_denoiser, tiny_set, tmp_path / "c", **{**kw, "steps": 6})
    # ... while a finished one (its results saved) gives way to a new training
    _train(training.train_denoiser, tiny_set, tmp_path / "b", **{**kw, "steps": 6})
    man = json.loads((tmp_path / "b" / "manifest.json").read_text())["denoiser"]
    assert man["steps"] == 6


def test_tiny_model_measures_through_the_method_interface(tiny_model, tiny_set):
    from radioshear.methods import get_method

    obs = _observations(tiny_set, [4, 5])
    res = get_method("deepshape", model=tiny_model, batch_size=2).measure_many(obs)
    assert [r.flag for r in res] == [0, 0]
    assert all(math.isfinite(r.e1) and r.seconds > 0 for r in res)


def test_two_channel_finetune_from_a_one_channel_model(tiny_model, tiny_set, tmp_path):
    import shutil

    from radioshear.methods import get_method

    out = tmp_path / "m2"
    shutil.copytree(tiny_model, out, ignore=shutil.ignore_patterns("checkpoints"))
    kw = {"batch": 4, "progress": False, "checkpoint_every": 2}
    _train(training.train_shape_net, tiny_set, out, stage="finetune", init="shape-net", steps=2,
                             in_channels=2, **kw)
    man = json.loads((out / "manifest.json").read_text())["shape-net"]
    assert man["in_channels"] == 2 and man["init"]["file"] == "shape-net.pt"
    assert (out / "checkpoints" / "reconstructions-2ch.npy").is_file()
    res = get_method("deepshape", model=out, batch_size=2).measure_many(
        _observations(tiny_set, [4, 5]))
    assert [r.flag for r in res] == [0, 0] and all(math.isfinite(r.e1) for r in res)
    with pytest.raises(ConfigError, match="^in_channels = "):  # 2 → 1 is not an extension
        _train(training.train_shape_net, tiny_set, out, stage="finetune", init="shape-net", steps=2,
                                 in_channels=1, **kw)
    # and on to three channels (the dirty image too): no new cache, the same interface
    ref = get_method("deepshape", model=out, batch_size=2).measure_many(
        _observations(tiny_set, [4, 5]))
    _train(training.train_shape_net, tiny_set, out, stage="finetune", init="shape-net", steps=2,
                             in_channels=3, **kw)
    man = json.loads((out / "manifest.json").read_text())["shape-net"]
    assert man["in_channels"] == 3 and man["previous_stage"]["in_channels"] == 2
    assert not list((out / "checkpoints").glob("reconstructions-3ch*"))
    m3 = get_method("deepshape", model=out, batch_size=2)
    assert m3.model.shape_net.in_channels == 3
    res = m3.measure_many(_observations(tiny_set, [4, 5]))
    assert [r.flag for r in res] == [0, 0] and all(math.isfinite(r.e1) for r in res)
    assert [r.e1 for r in res] != [r.e1 for r in ref]  # the third channel is read
    with pytest.raises(ConfigError, match="^in_channels = "):
        _train(training.train_shape_net, tiny_set, out, stage="finetune", init="shape-net", steps=2,
                                 in_channels=4, **kw)


def test_three_channel_net_extends_a_two_channel_net_exactly_and_is_equivariant():
    from radioshear.learn.networks import shape_inputs

    torch.manual_seed(6)
    ae = PSFAutoencoder(width=1, n_scalar=2, n_spin2=1, hidden=8)
    two = ShapeNet(ae.encoder, width=1, n_scalar=2, n_spin2=2, hidden=8, in_channels=2)
    with torch.no_grad():
        two.galaxy.extra_in[0].weights.normal_()
    two.eval()
    three = ShapeNet(ae.encoder, width=1, n_scalar=2, n_spin2=2, hidden=8, in_channels=3)
    ims = [torch.rand(3, 65, 65) for _ in range(3)]
    x, extra = shape_inputs(*ims)
    assert x.shape == (3, 3, 65, 65)
    torch.testing.assert_close(x[:, 2], ims[2] / ims[0].amax(dim=(-2, -1))[:, None, None])
    psf = torch.rand(3, 1, 65, 65)
    three.load_fewer_channels(two.state_dict())
    with torch.no_grad():
        torch.testing.assert_close(three(x, psf, extra), two(x[:, :2], psf, extra),
                                   rtol=0, atol=1e-6)
        three.galaxy.extra_in[1].weights.normal_()
        torch.testing.assert_close(three(_rot(x), _rot(psf), extra), -three(x, psf, extra),
                                   atol=1e-5, rtol=1e-4)
    with pytest.raises(DatasetError, match="shape-net weights"):  # 3 → 2 is not a subset
        two.load_fewer_channels(three.state_dict())
    with pytest.raises(ConfigError, match="at most 3 images"):
        shape_inputs(*ims, ims[0])
    with pytest.raises(ConfigError, match="in_channels"):
        ShapeNet(ae.encoder, width=1, n_scalar=2, n_spin2=2, hidden=8, in_channels=4)


def test_ensemble_is_the_mean_of_its_members(tiny_model, tiny_set, tmp_path):
    import shutil

    from radioshear.learn.modeldir import load_component
    from radioshear.methods import get_method

    b = tmp_path / "b"
    shutil.copytree(tiny_model, b, ignore=shutil.ignore_patterns("checkpoints"))
    _train(training.train_shape_net, tiny_set, b, stage="finetune", steps=2, batch=4, seed=5,
                             progress=False, checkpoint_every=2)
    info = training.make_ensemble([tiny_model, b], tmp_path / "ens", command="test")
    assert [m["model_dir"] for m in info["members"]] == [str(tiny_model), str(b)]
    assert info["schedule"] is not None and info["stage"] == "ensemble"
    obs = _observations(tiny_set, [4, 5, 6])
    e = {}
    for name, d in (("a", tiny_model), ("b", b), ("ens", tmp_path / "ens")):
        res = get_method("deepshape", model=d, batch_size=3, rotations=1).measure_many(obs)
        e[name] = np.array([[r.e1, r.e2] for r in res])
    assert np.abs(e["a"] - e["b"]).max() > 1e-6  # different members ...
    np.testing.assert_allclose(e["ens"], (e["a"] + e["b"]) / 2, atol=1e-6)  # ... averaged
    ae, _, _ = load_component(tmp_path / "ens", "psf-encoder")
    ens, _, arch = load_component(tmp_path / "ens", "shape-net", psf_encoder=ae.encoder)
    img, psf, extra = torch.randn(2, 1, 65, 65), torch.randn(2, 1, 65, 65), torch.randn(2, 2)
    with torch.no_grad():
        torch.testing.assert_close(ens(_rot(img), _rot(psf), extra), -ens(img, psf, extra),
                                   atol=1e-5, rtol=1e-4)
    # members must share the reconstructions; an ensemble is not fine-tuned as a whole
    (b / "hqs.json").write_text((b / "hqs.json").read_text().replace('"lam"', ' "lam"'))
    with pytest.raises(DatasetError, match="hqs.json differs"):
        training.make_ensemble([tiny_model, b], tmp_path / "bad")
    with pytest.raises(ConfigError, match="is an ensemble"):
        _train(training.train_shape_net, tiny_set, tmp_path / "ens", stage="finetune",
                                 init="shape-net", steps=2, batch=4, progress=False)
    with pytest.raises(ConfigError, match="^members = "):
        training.make_ensemble([tiny_model], tmp_path / "one")
    with pytest.raises(ConfigError, match="^out = "):  # never overwrite a member
        training.make_ensemble([tiny_model, b], b)
    # a shape network refuses a PSF encoder or denoiser it was not trained with
    ens_dir = tmp_path / "ens"
    (ens_dir / "psf-encoder.pt").write_bytes((ens_dir / "psf-encoder.pt").read_bytes() + b"0")
    with pytest.raises(DatasetError, match="psf-encoder.pt is not the one"):
        DeepShapeModel(ens_dir)
    (b / "denoiser.pt").write_bytes((b / "denoiser.pt").read_bytes() + b"0")
    with pytest.raises(DatasetError, match="denoiser.pt is not the one"):
        DeepShapeModel(b)


# --- the shipped model -------------------------------------------------------------------
def _observations(tset, idx):
    from radioshear.observation import Observation

    out = []
    for i in idx:
        p = int(tset.data["pointing"][i])
        psf2 = np.zeros((256, 256))
        psf2[64:192, 64:192] = tset.data["psf"][p]
        out.append(Observation(source_id=i, dirty=tset.data["dirty"][i].astype(float),
                               psf=psf2, pixel_scale_arcsec=0.143, ra_rad=0.0,
                               dec_rad=float(tset.data["dec_rad"][p]),
                               noise_rms=float(tset.data["noise_rms"][p])))
    return out


def test_shipped_model_loads_with_its_manifest():
    man = json.loads((SHIPPED_MODEL / "manifest.json").read_text())
    for part in ("denoiser", "psf-encoder", "shape-net", "hqs"):
        assert man[part]["command"].startswith("radioshear train"), part
    m = DeepShapeModel(device="cpu")
    assert m.schedule.n_iter == man["hqs"]["schedule"]["n_iter"]
    assert sum(f.stat().st_size for f in SHIPPED_MODEL.glob("*.pt")) < 12e6


def test_weights_files_keep_only_what_cannot_be_rebuilt(tmp_path):
    """Saving drops e2cnn's expanded filters and bases and the shape net's copy of the PSF
    encoder; loading rebuilds them: the same outputs, bit for bit, as the network that
    was saved (which never went through the loader)."""
    from radioshear.learn.modeldir import load_component, save_component

    torch.manual_seed(8)
    ae = PSFAutoencoder(width=1, n_scalar=2, n_spin2=1, hidden=8).eval()
    arch = {"width": 1, "n_scalar": 2, "n_spin2": 2, "hidden": 8, "in_channels": 2}
    net = ShapeNet(ae.encoder, **arch)
    with torch.no_grad():  # non-trivial batch-norm statistics and second-channel filters
        for name, buf in net.named_buffers():
            if name.endswith("running_mean") or name.endswith("running_var"):
                buf.uniform_(0.5, 1.5)
        for conv in net.galaxy.extra_in:
            conv.weights.normal_()
    net.eval()
    path = save_component(tmp_path, "shape-net", net, arch, {})
    keys = torch.load(path, weights_only=True)["state_dict"].keys()
    assert not any(k.endswith(".filter") or ".psf." in k or k.startswith("psf.") for k in keys)
    assert any(k.endswith("running_var") for k in keys)
    again, _, _ = load_component(tmp_path, "shape-net", psf_encoder=ae.encoder)
    img, psf, extra = torch.rand(3, 2, 65, 65), torch.rand(3, 1, 65, 65), torch.randn(3, 2)
    with torch.no_grad():
        torch.testing.assert_close(again(img, psf, extra), net(img, psf, extra), rtol=0,
                                   atol=0)
    rec = torch.load(path, weights_only=True)
    del rec["state_dict"][next(k for k in keys if k.endswith("weights"))]
    torch.save(rec, path)
    with pytest.raises(DatasetError, match="missing"):
        load_component(tmp_path, "shape-net", psf_encoder=ae.encoder)
    # files in the former format (every entry, filters included) still load, the same
    full = tmp_path / "old"
    full.mkdir()
    torch.save({"kind": "shape-net", "arch": arch, "state_dict": net.state_dict(),
                "info": {}}, full / "shape-net.pt")
    old, _, _ = load_component(full, "shape-net", psf_encoder=ae.encoder)
    with torch.no_grad():
        torch.testing.assert_close(old(img, psf, extra), net(img, psf, extra), rtol=0, atol=0)


def test_interrupted_two_channel_finetune_resumes_bit_identically(tiny_model, tiny_set,
                                                                   tmp_path, monkeypatch):
    import shutil

    kw = {"stage": "finetune", "init": "shape-net", "in_channels": 2, "steps": 4,
          "batch": 4, "progress": False, "checkpoint_every": 2}
    for d in ("a", "b"):
        shutil.copytree(tiny_model, tmp_path / d, ignore=shutil.ignore_patterns("checkpoints"))
    _train(training.train_shape_net, tiny_set, tmp_path / "a", **kw)
    _killed_after_first_checkpoint(monkeypatch, training.train_shape_net, tiny_set,
                                   tmp_path / "b", **kw)
    _train(training.train_shape_net, tiny_set, tmp_path / "b", **kw)
    _assert_same_weights(tmp_path / "a" / "shape-net.pt", tmp_path / "b" / "shape-net.pt")


def test_shipped_model_measures_simulated_sources(tiny_set):
    from radioshear.methods import get_method

    m = get_method("deepshape", device="cpu")
    res = m.measure_many(_observations(tiny_set, range(8)))
    assert all(r.flag == 0 for r in res), [r.flag_name for r in res]
    e = np.array([[r.e1, r.e2] for r in res])
    g = tiny_set.data["g"]
    # eight sources at SNR ~100-400: the estimates follow the truth
    assert np.sqrt(np.mean((e - g) ** 2)) < 0.1, np.c_[e, g]


def test_shipped_model_direction_on_rendered_galaxies():
    """(e1, e2) in radioshear's convention: a galaxy stretched along x gives e1 > 0, along
    the diagonal x = y e2 > 0 (checks the e2cnn frame's mirror, conventions.mirror_g, and
    the trained head)."""
    from radioshear.config import SimulationConfig
    from radioshear.population import render_galaxy
    from radioshear.population.catalogue import Galaxy
    from radioshear.simulate import FieldPointing

    imager = FieldPointing(SimulationConfig(), np.deg2rad(-30.0), n_tiles=1)
    m = __import__("radioshear.methods", fromlist=["get_method"]).get_method("deepshape")
    obs = []
    for g in [(0.3, 0.0), (0.0, 0.3), (-0.3, 0.0), (0.0, -0.3)]:
        gal = Galaxy(flux_jy=1.2e-4, hlr_arcsec=0.7, sersic_n=1.0, g1=g[0], g2=g[1],
                     ra_rad=0.0, dec_rad=-0.5)
        model = render_galaxy(gal, image_size=128, pixel_scale_arcsec=0.143)
        o, _ = imager.observe_galaxy(model, np.zeros((128, 128)))
        obs.append(o)
    e = np.array([[r.e1, r.e2] for r in m.measure_many(obs)])
    np.testing.assert_allclose(e, [[0.3, 0], [0, 0.3], [-0.3, 0], [0, -0.3]], atol=0.06)


def test_bad_inputs_are_flagged_or_named(tiny_set, tmp_path):
    from radioshear.methods import get_method

    m = get_method("deepshape")
    good = _observations(tiny_set, [0])[0]
    wrong_scale = dataclasses.replace(good, pixel_scale_arcsec=0.2)
    no_noise = dataclasses.replace(good, noise_rms=0.0)
    res = m.measure_many([wrong_scale, good, no_noise])
    assert [r.flag for r in res] == [Flag.BAD_INPUT, 0, Flag.BAD_INPUT]
    with pytest.raises(DatasetError, match="not found"):
        DeepShapeModel(tmp_path / "nothing")
    (tmp_path / "denoiser.pt").write_text("not a model")
    with pytest.raises(DatasetError, match="denoiser.pt is not a radioshear model"):
        DeepShapeModel(tmp_path)
    with pytest.raises(ConfigError, match="deepshape.batch_size"):
        get_method("deepshape", batch_size=0)
    with pytest.raises(DatasetError, match="radioshear train data"):
        TrainSet(tmp_path / "empty")
    make_trainset(tmp_path / "one", n_pointings=1, per_pointing=2, seed=1, progress=False)
    with pytest.raises(DatasetError, match="at least 2"):
        TrainSet(tmp_path / "one")


def test_train_cli_errors_are_one_line(capsys, tmp_path):
    from radioshear.cli import main

    assert main(["train", "denoiser", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--data" in err and err.count("\n") == 1
    assert main(["train", "denoiser", "--data", str(tmp_path), "--out", str(tmp_path)]) == 2
    assert "radioshear train data" in capsys.readouterr().err
    assert main(["train", "ensemble", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--members" in err and err.count("\n") == 1
    assert main(["train", "ensemble", "--members", f"{tmp_path}/a,{tmp_path}/b",
                 "--out", str(tmp_path / "e")]) == 2
    err = capsys.readouterr().err
    assert "not found" in err and err.count("\n") == 1


def test_mirror_average_makes_the_method_mirror_equivariant(tiny_set):
    """With ``mirror=True`` (the group D4) a mirror image y → −y of the sky (dirty image
    and PSF) gives (e1, −e2) exactly; the plain C4 average does not promise it."""
    from radioshear.methods import get_method

    def mirrored(o):
        flip = lambda a: hqs.mirror_about_centre(torch.from_numpy(a)).numpy()  # noqa: E731
        return dataclasses.replace(o, dirty=flip(o.dirty), psf=flip(o.psf))

    x = torch.arange(16.0).reshape(4, 4)
    assert torch.equal(hqs.mirror_about_centre(x)[2], x[2])  # the centre row stays
    assert torch.equal(hqs.mirror_about_centre(hqs.mirror_about_centre(x)), x)
    obs = _observations(tiny_set, [4, 5])
    m = get_method("deepshape", mirror=True, batch_size=2)
    e = np.array([[r.e1, r.e2] for r in m.measure_many(obs)])
    em = np.array([[r.e1, r.e2] for r in m.measure_many([mirrored(o) for o in obs])])
    np.testing.assert_allclose(em, e * [1, -1], atol=2e-5)
    assert np.abs(e).max() > 1e-3
    with pytest.raises(ConfigError, match="deepshape.mirror"):
        get_method("deepshape", mirror="yes")


@pytest.mark.parametrize("kw, name", [({"steps": 0}, "steps"), ({"batch": -1}, "batch"),
                                      ({"lr": float("nan")}, "lr"), ({"lr": 0}, "lr"),
                                      ({"seed": -1}, "seed"), ({"arch": [1]}, "arch"),
                                      ({"checkpoint_every": 0}, "checkpoint_every"),
                                      ({"threads": 0}, "threads")])
def test_training_params_name_the_bad_field(kw, name):
    with pytest.raises(ConfigError, match=f"^{name} = "):
        training.TrainingParams(**kw)
    p = training.TrainingParams().resolved("psf-encoder")
    assert (p.steps, p.batch) == (1500, 32) and p.arch == training.DEFAULT_ARCH["psf-encoder"]


# --- validated domain (issue 13, case 10) -------------------------------------------------
def _track_config(duration_h):
    from radioshear.config import SimulationConfig, TelescopeConfig

    return SimulationConfig(telescope=TelescopeConfig(hour_angle_start_h=-duration_h / 2,
                                                      duration_h=duration_h))


def test_a_4h_track_is_outside_the_shipped_models_domain(tmp_path):
    """The shipped model was trained on 8 h tracks: a 4 h track's source is flagged
    OUTSIDE_DOMAIN with its values unchanged; an 8 h source of the training kind is not."""
    import shutil

    from radioshear.methods import get_method
    from radioshear.simulate import simulate_source

    obs8, _ = simulate_source(3, 4242, _track_config(8.0))
    obs4, _ = simulate_source(3, 4242, _track_config(4.0))
    m = get_method("deepshape", device="cpu", rotations=1)
    r8, r4 = m.measure_many([obs8, obs4])
    assert r8.flag == 0 and r8.reason == "", r8
    assert r4.flag == Flag.OUTSIDE_DOMAIN and r4.flag_name == "OUTSIDE_DOMAIN"
    assert "sidelobe" in r4.reason and "\n" not in r4.reason
    assert not r4.resolved
    # the same weights without a recorded domain: nothing is checked, the same values
    plain = tmp_path / "model"
    shutil.copytree(SHIPPED_MODEL, plain)
    man = json.loads((plain / "manifest.json").read_text())
    del man["domain"]
    (plain / "manifest.json").write_text(json.dumps(man))
    u8, u4 = get_method("deepshape", model=str(plain), device="cpu",
                        rotations=1).measure_many([obs8, obs4])  # the same batch: same bits
    assert u4.flag == 0 and (u4.e1, u4.e2, u4.weight) == (r4.e1, r4.e2, r4.weight)
    assert (u8.e1, u8.e2) == (r8.e1, r8.e2)


def test_shipped_domain_matches_the_training_configuration():
    """The manifest's domain is the training configuration's (recomputed at two
    declinations), recorded for the shipped weights."""
    from radioshear.methods import get_method
    from radioshear.methods.domain import psf_reference

    dom = get_method("deepshape").domain
    assert dom.trained and dom.declination_deg == (-60.0, 0.0) and dom.image_size == 128
    again = psf_reference(_track_config(8.0), [-60.0, -30.0])
    for k in ("sidelobe_rms", "size_arcsec", "ellipticity"):
        assert getattr(again, k)[0] == pytest.approx(getattr(dom.psf, k)[0], rel=1e-9)
        assert getattr(again, k)[1] == pytest.approx(getattr(dom.psf, k)[6], rel=1e-9)
