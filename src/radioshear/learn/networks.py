r"""DeepShape's networks: DRUNet denoiser, E(2)-equivariant encoders, PSF autoencoder,
shape network.

Equivariance and the ellipticity
--------------------------------
The galaxy branch is an e2cnn steerable CNN on the group C8 of rotations by multiples
of 45° (``gspaces.Rot2dOnR2(8)``): regular-representation feature fields, stride-2
convolutions on odd image sides (65 → 33 → 17 → 9 → 5, so that a 90° rotation of the
array is a rotation about the galaxy's pixel and every layer commutes with it exactly).
Equivariance is exact for multiples of 90° only: 45° rotations are not symmetries of the
pixel grid, and the 3×3 filters and strides break them (by tens of per cent with random
weights; training on all orientations of the galaxies teaches the rest),
and a last convolution to ``n_scalar`` invariant fields and ``n_spin2`` fields of the
frequency-2 irrep, averaged over the image.  The scalars do not change under a rotation
by φ; each spin-2 vector ``v = (v1, v2)`` turns by ``2φ``, as an ellipticity does
(:mod:`radioshear.conventions`).  The PSF encoder has the same structure.

The head is "concatenate and dense" made equivariant: a dense network of the rotation
invariants -- the scalars of both branches, the norms of every spin-2 vector, and the
real and imaginary parts of ``v_gal,i · conj(v_psf,j)`` (relative orientations of galaxy
and PSF) -- gives coefficients ``a_k, b_k``, and

.. math::  \hat e = \sum_k a_k v_k + b_k J v_k, \qquad J (v_1, v_2) = (-v_2, v_1),

over the spin-2 vectors of both branches.  ``\hat e`` is then exactly equivariant: a 90°
rotation of the image *and* the PSF maps ``\hat e`` to ``-\hat e`` (tested), whatever
the weights.  The PSF vectors let the head remove PSF leakage (an additive term along
the PSF's ellipticity), the invariants let it calibrate the response.

Handedness: e2cnn's frequency-2 irrep turns counter-clockwise in its own frame, which
is our ``(e1, e2)`` frame with the second component mirrored (arrays are ``[iy, ix]``
with +y up in radioshear but down in e2cnn's image frame):
:func:`radioshear.conventions.mirror_g` converts (checked by a test on rendered galaxies).
"""

from __future__ import annotations

import warnings

from ..conventions import mirror_g
from ..errors import ConfigError
from . import require_torch

torch = require_torch()
nn = torch.nn

__all__ = ["EquivariantEncoder", "Denoiser", "PSFAutoencoder", "ShapeNet", "ShapeNetEnsemble",
           "build", "load_weights", "stored_key", "DERIVED_STATE",
           "shape_inputs", "INPUT_CHANNELS", "GROUP_ORDER"]

#: Rotations of the steerable CNNs: C8 (multiples of 45°); 90° multiples are exact on
#: the pixel grid.
GROUP_ORDER = 8


#: State-dict entries that follow from the weights or from the architecture alone --
#: e2cnn's expanded filters and biases (rebuilt from the weights in eval mode) and its
#: sampled bases (rebuilt when a layer is built) -- are not stored in weight files:
#: they were 80 % of a steerable network's file.  (They tie a file to the e2cnn version
#: that rebuilds them; the version is recorded with the weights.)
DERIVED_STATE = ("filter", "expanded_bias", "sampled_basis", "bias_expansion")


def stored_key(key: str, kind: str | None = None) -> bool:
    """Whether state-dict entry ``key`` of a ``kind`` network is written to its file: not
    the :data:`DERIVED_STATE`, nor a shape network's frozen PSF encoder (``psf.``:
    ``psf-encoder.pt`` holds it)."""
    if key.rsplit(".", 1)[-1] in DERIVED_STATE:
        return False
    return not (kind == "shape-net" and (key.startswith("psf.") or ".psf." in key))


def load_weights(net, state, *, kind: str | None = None, where: str = "weights",
                 may_lack: str | None = None):
    """Load ``state`` into ``net`` whatever mode either was in, and leave ``net`` in eval
    mode with e2cnn's filters expanded from the loaded weights.

    Derived entries (and, for ``kind="shape-net"``, the PSF encoder's) are ignored in
    ``state`` and rebuilt, so files, checkpoints and in-memory state dicts of train- or
    eval-mode networks all load.  Entries of ``net`` starting with ``may_lack`` may be
    absent from ``state`` (they keep their values).

    Raises
    ------
    DatasetError
        ``state`` lacks a stored entry of ``net``, has one ``net`` does not, or a shape
        differs; the message names ``where``.
    """
    from ..errors import DatasetError

    net.train()  # e2cnn holds no expanded filters in train mode: none can go stale
    state = {k: v for k, v in state.items() if stored_key(k, kind)}
    try:
        missing, unexpected = net.load_state_dict(state, strict=False)
    except RuntimeError as exc:
        raise DatasetError(f"{where}: does not match the network's architecture "
                           f"({exc})") from exc
    missing = [k for k in missing if stored_key(k, kind)
               and not (may_lack and k.startswith(may_lack))]
    if missing or unexpected:
        raise DatasetError(f"{where}: does not match the network's architecture (missing "
                           f"{missing[:3]}, unexpected {unexpected[:3]})")
    return net.eval()


class EquivariantEncoder(nn.Module):
    """C8-steerable CNN: (B, 1, S, S) image → invariant scalars and spin-2 vectors.

    Parameters
    ----------
    width : int
        Regular fields of the first layer (each is ``GROUP_ORDER`` channels); doubled at
        the first and third stride-2 layers.
    n_scalar, n_spin2 : int
        Outputs: rotation-invariant scalars and spin-2 vectors.
    n_down : int
        Stride-2 layers (input side ``S = 2^n_down · m + 1``).
    n_in : int
        Input images (scalar fields), ``(B, n_in, S, S)``.  The first layer is one
        convolution of channel 0 (``body[0]``) plus one per further channel
        (``extra_in``, no bias), summed: the same function as one convolution of the
        stacked fields, kept apart so that a trained one-channel encoder extends to more
        channels by adding zero-initialised branches (:meth:`ShapeNet.load_fewer_channels`).
    """

    def __init__(self, width: int = 4, n_scalar: int = 16, n_spin2: int = 8,
                 n_down: int = 4, n_in: int = 1):
        super().__init__()
        with warnings.catch_warnings():
            # e2cnn 0.2.3 indexes with uint8 masks when it builds its bases (harmless)
            warnings.filterwarnings("ignore", message="indexing with dtype torch.uint8")
            self._build(width, n_scalar, n_spin2, n_down, int(n_in))

    def _build(self, width, n_scalar, n_spin2, n_down, n_in):
        from e2cnn import gspaces
        from e2cnn import nn as enn

        g = gspaces.Rot2dOnR2(N=GROUP_ORDER)
        self.in_type = enn.FieldType(g, [g.trivial_repr])
        layers, cur = [], self.in_type
        widths = [width] + [width * (2 ** ((i + 1) // 2)) for i in range(n_down)]
        for i, w in enumerate(widths):
            out = enn.FieldType(g, w * [g.regular_repr])
            k, pad, stride = (5, 2, 1) if i == 0 else (3, 1, 2)
            layers += [enn.R2Conv(cur, out, k, padding=pad, stride=stride),
                       enn.InnerBatchNorm(out), enn.ReLU(out)]
            cur = out
        self.out_type = enn.FieldType(g, n_scalar * [g.trivial_repr] +
                                      n_spin2 * [g.irrep(2)])
        layers.append(enn.R2Conv(cur, self.out_type, 3, padding=1))
        self.body = enn.SequentialModule(*layers)
        if n_in < 1:
            raise ConfigError("n_in", n_in, "a positive number of input channels")
        first = layers[0]
        self.extra_in = nn.ModuleList(
            enn.R2Conv(self.in_type, first.out_type, 5, padding=2, bias=False)
            for _ in range(n_in - 1))
        self.n_in = n_in
        self.n_scalar, self.n_spin2 = n_scalar, n_spin2
        self._enn = enn

    def forward(self, x):
        """``x`` (B, n_in, S, S) → ``scalars (B, n_scalar)`` and ``spin2 (B, n_spin2, 2)``
        in (e1, e2)."""
        if x.shape[1] != self.n_in:
            raise ConfigError("encoder input", tuple(x.shape), f"{self.n_in} channel(s)")
        gt = self._enn.GeometricTensor
        mods = list(self.body.children())
        y = mods[0](gt(x[:, :1], self.in_type)).tensor
        for j, conv in enumerate(self.extra_in):
            y = y + conv(gt(x[:, j + 1:j + 2], self.in_type)).tensor
        y = gt(y, mods[0].out_type)
        for mod in mods[1:]:
            y = mod(y)
        y = y.tensor.mean(dim=(2, 3))
        s = y[:, :self.n_scalar]
        v = y[:, self.n_scalar:].reshape(len(y), self.n_spin2, 2)
        v = torch.stack(mirror_g(v[..., 0], v[..., 1]), dim=-1)  # e2cnn's frame: y down
        return s, v


class Denoiser(nn.Module):
    """deepinv's DRUNet conditioned on the noise level, on images in σ units.

    The network sees ``x / scale`` and ``σ / scale`` (``scale`` brings the galaxies'
    σ-unit pixel values, up to ~50, to order one) and its output is scaled back.
    """

    def __init__(self, nc=(16, 32, 64, 128), nb: int = 1, scale: float = 10.0):
        super().__init__()
        from deepinv.models import DRUNet

        self.net = DRUNet(in_channels=1, out_channels=1, nc=tuple(nc), nb=int(nb),
                          pretrained=None, device="cpu")
        self.scale = float(scale)

    def forward(self, x, sigma):
        """``x`` (B, 1, H, W) σ units, ``sigma`` (B,) noise level in σ units."""
        s = self.scale
        return self.net(x / s, sigma / s) * s


class PSFAutoencoder(nn.Module):
    """PSF autoencoder: equivariant encoder to a small latent, dense decoder.

    The latent ``ζ`` is ``n_scalar`` invariants and ``n_spin2`` spin-2 vectors of the
    65×65 PSF crop; the decoder (dense, not equivariant) maps it back to the central
    ``side``×``side`` pixels (33: the main lobe and first sidelobes, where the PSF acts on
    the galaxies; a full 65² output layer alone would weigh 4 MB).
    """

    def __init__(self, width: int = 4, n_scalar: int = 8, n_spin2: int = 4,
                 hidden: int = 256, side: int = 33):
        super().__init__()
        self.encoder = EquivariantEncoder(width, n_scalar, n_spin2)
        self.side = int(side)
        self.decoder = nn.Sequential(nn.Linear(n_scalar + 2 * n_spin2, hidden), nn.ReLU(),
                                     nn.Linear(hidden, hidden), nn.ReLU(),
                                     nn.Linear(hidden, self.side * self.side))

    def encode(self, psf):
        return self.encoder(psf)

    def forward(self, psf):
        s, v = self.encoder(psf)
        z = torch.cat((s, v.flatten(1)), dim=1)
        return self.decoder(z).view(-1, 1, self.side, self.side)


class ShapeNet(nn.Module):
    """Reconstruction + PSF → ellipticity (reduced shear g, radioshear's convention).

    Parameters
    ----------
    psf_encoder : EquivariantEncoder
        The encoder of a trained :class:`PSFAutoencoder` (frozen: not a parameter of the
        shape network's optimiser, kept in eval mode).
    width, n_scalar, n_spin2 : int
        Galaxy branch.
    hidden : int
        Width of the head's dense layers.
    n_extra : int
        Extra invariants (the reconstruction's log peak and asinh flux, σ units).
    in_channels : int
        Images the galaxy branch reads, the first ``in_channels`` of
        :data:`INPUT_CHANNELS` (:func:`shape_inputs`): 1, the reconstruction; 2, also
        HQS's last data-consistent image, which keeps the information of the data that
        the denoiser's prior overrides at low SNR; 3, also the dirty image itself.
    """

    def __init__(self, psf_encoder: EquivariantEncoder, width: int = 4, n_scalar: int = 16,
                 n_spin2: int = 8, hidden: int = 128, n_extra: int = 2,
                 in_channels: int = 1):
        super().__init__()
        if int(in_channels) not in range(1, len(INPUT_CHANNELS) + 1):
            raise ConfigError("shape-net in_channels", in_channels,
                              f"1 to {len(INPUT_CHANNELS)} ({', '.join(INPUT_CHANNELS)})")
        self.in_channels = int(in_channels)
        self.galaxy = EquivariantEncoder(width, n_scalar, n_spin2, n_in=self.in_channels)
        self.psf = psf_encoder
        for p in self.psf.parameters():
            p.requires_grad_(False)
        ps, pv = psf_encoder.n_scalar, psf_encoder.n_spin2
        self.n_vec = n_spin2 + pv
        n_inv = n_scalar + ps + self.n_vec + 2 * n_spin2 * pv + n_extra
        self.head = nn.Sequential(nn.LayerNorm(n_inv), nn.Linear(n_inv, hidden), nn.ReLU(),
                                  nn.Linear(hidden, hidden), nn.ReLU(),
                                  nn.Linear(hidden, 2 * self.n_vec))

    def train(self, mode: bool = True):
        super().train(mode)
        self.psf.eval()  # frozen statistics as well as weights
        return self

    def load_fewer_channels(self, state_dict) -> None:
        """Load a trained network's weights that read fewer input channels into this
        network, with the branches of the further channels set to zero: the result
        computes exactly what the narrower network did, and a finetune teaches it to use
        the new channels.  The PSF encoder is not taken from ``state_dict`` (this
        network's own, frozen, is kept).  Leaves the network in eval mode."""
        with torch.no_grad():
            for conv in self.galaxy.extra_in:
                conv.weights.zero_()
        load_weights(self, state_dict, kind="shape-net", where="shape-net weights",
                     may_lack="galaxy.extra_in.")

    def forward(self, image, psf, extra):
        """``image`` (B, in_channels, 65, 65) from :func:`shape_inputs`, ``psf``
        (B, 1, 65, 65), ``extra`` (B, n_extra) → ``e`` (B, 2)."""
        sg, vg = self.galaxy(image)
        with torch.no_grad():
            sp, vp = self.psf(psf)
        # relative orientation of every galaxy vector to every PSF vector (invariant)
        re = torch.einsum("bic,bjc->bij", vg, vp)
        im = vg[:, :, None, 1] * vp[:, None, :, 0] - vg[:, :, None, 0] * vp[:, None, :, 1]
        v = torch.cat((vg, vp), dim=1)
        inv = torch.cat((sg, sp, v.norm(dim=-1), re.flatten(1), im.flatten(1), extra), 1)
        ab = self.head(inv).view(-1, 2, self.n_vec)
        jv = torch.stack((-v[..., 1], v[..., 0]), dim=-1)
        return (ab[:, 0, :, None] * v + ab[:, 1, :, None] * jv).sum(dim=1)


class ShapeNetEnsemble(nn.Module):
    """The mean ellipticity of several shape networks on the same inputs.

    Members trained from different seeds (or data) make partly independent errors, and
    the mean of exactly equivariant estimates is exactly equivariant.  The shape network
    costs ≈ 10 % of DeepShape's time (HQS is the rest), so members are cheap at
    inference.  ``members`` are the architecture arguments of each :class:`ShapeNet`
    (all with the same ``in_channels``); they share the frozen PSF encoder.
    """

    def __init__(self, psf_encoder: EquivariantEncoder, members: list):
        super().__init__()
        if not members:
            raise ConfigError("shape-net members", members, "at least one architecture")
        self.members = nn.ModuleList(ShapeNet(psf_encoder, **a) for a in members)
        chans = {m.in_channels for m in self.members}
        if len(chans) != 1:
            raise ConfigError("shape-net members", members, "one in_channels for all")
        self.in_channels = chans.pop()

    def forward(self, image, psf, extra):
        """As :meth:`ShapeNet.forward`: the mean of the members' ``e`` (B, 2)."""
        return torch.stack([m(image, psf, extra) for m in self.members]).mean(dim=0)


def build(kind: str, arch: dict, psf_encoder=None):
    """A network of ``kind`` (``denoiser``, ``psf-encoder``, ``shape-net``) from ``arch``
    (a shape-net ``arch`` ``{"members": [arch, ...]}`` is a :class:`ShapeNetEnsemble`)."""
    if kind == "denoiser":
        return Denoiser(**arch)
    if kind == "psf-encoder":
        return PSFAutoencoder(**arch)
    if kind == "shape-net":
        if psf_encoder is None:
            raise ConfigError("psf_encoder", None, "the trained PSF encoder")
        if "members" in arch:
            return ShapeNetEnsemble(psf_encoder, arch["members"])
        return ShapeNet(psf_encoder, **arch)
    raise ConfigError("kind", kind, "denoiser, psf-encoder or shape-net")


#: What the shape network's input channels are, in order (a network with
#: ``in_channels = c`` reads the first ``c``; all are 65×65 crops in σ units, then divided
#: by the reconstruction's peak, :func:`shape_inputs`).
INPUT_CHANNELS = ("reconstruction z_K (HQS output)",
                  "data-consistent image i_K (input of HQS's last denoising)",
                  "dirty image i_D")


def shape_inputs(image, *more):
    """Shape-network inputs from reconstructions ``image`` (B, 65, 65), σ units.

    Returns the image divided by its peak, (B, 1, 65, 65) -- or, with further images
    ``more`` (each (B, 65, 65), σ units: the next channels of :data:`INPUT_CHANNELS`),
    all divided by the reconstruction's peak, (B, 1 + len(more), 65, 65) -- and the
    extra invariants ``(log peak, asinh(flux / 10))`` of the reconstruction, (B, 2).  A
    non-positive peak is clipped to 1e-6 (the caller flags such sources).  The further
    images share the reconstruction's scale, so a faint reconstruction makes their noise
    large: the first layer's batch normalisation absorbs the scale, and sources below
    the detection threshold (5σ dirty peak, where this would matter) are flagged, not
    measured.
    """
    if len(more) > len(INPUT_CHANNELS) - 1:
        raise ConfigError("shape-net inputs", 1 + len(more),
                          f"at most {len(INPUT_CHANNELS)} images ({', '.join(INPUT_CHANNELS)})")
    peak = image.amax(dim=(-2, -1)).clamp_min(1e-6)
    flux = image.sum(dim=(-2, -1))
    x = torch.stack((image, *more), dim=1)
    x = x / peak[:, None, None, None]
    return x, torch.stack((torch.log(peak), torch.asinh(flux / 10.0)), dim=1)
