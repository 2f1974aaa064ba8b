"""Ensembles of shape networks that share a denoiser, PSF encoder and schedule."""

from __future__ import annotations

import datetime
from pathlib import Path

from ..errors import ConfigError, DatasetError
from ..io.atomic import atomic_path
from ..provenance import git_revision
from .modeldir import file_sha

__all__ = ["SHARED_PARTS", "make_ensemble"]

#: Files every member of an ensemble must share byte for byte (and that the ensemble's
#: directory gets from the first member).
SHARED_PARTS = ("denoiser.pt", "psf-encoder.pt", "hqs.json")


def make_ensemble(members, out, *, command="") -> dict:
    """Combine the shape networks of model directories ``members`` into ``out``.

    The members must share the denoiser, the PSF encoder and the HQS schedule (the same
    files, byte for byte: the same reconstructions and PSF features); their shape
    networks typically differ in seed or training data.  ``out`` gets the shared parts,
    ``shape-net.pt`` (a :class:`~radioshear.learn.networks.ShapeNetEnsemble`, the mean of
    the members' estimates) and the first member's manifest with the ensemble's entry.
    """
    import shutil

    from .modeldir import check_trained_with, load_component, save_component

    dirs = [Path(m) for m in members]
    if len(dirs) < 2:
        raise ConfigError("members", ",".join(map(str, members)),
                          "two or more model directories")
    o = Path(out)
    if any(o.resolve() == d.resolve() for d in dirs):
        raise ConfigError("out", str(out), "a directory that is not one of the members "
                          "(their shape-net.pt would be overwritten)")
    for d in dirs:
        for part in SHARED_PARTS:
            if not (d / part).is_file():
                raise DatasetError(f"ensemble member {d}: {part} not found")
    ref = {part: file_sha(dirs[0] / part) for part in SHARED_PARTS}
    for d in dirs[1:]:
        for part in SHARED_PARTS:
            if file_sha(d / part) != ref[part]:
                raise DatasetError(f"ensemble member {d}: {part} differs from {dirs[0]}'s "
                                   "(members must share the denoiser, PSF encoder and "
                                   "schedule)")
    ae, _, _ = load_component(dirs[0], "psf-encoder")
    nets, infos, archs = [], [], []
    for d in dirs:
        net, info, arch = load_component(d, "shape-net", psf_encoder=ae.encoder)
        if "members" in arch:
            raise DatasetError(f"ensemble member {d}: shape-net.pt is itself an ensemble")
        check_trained_with(d, info, f"ensemble member {d}")
        if archs and arch.get("in_channels", 1) != archs[0].get("in_channels", 1):
            raise DatasetError(f"ensemble member {d}: in_channels "
                               f"{arch.get('in_channels', 1)}, {dirs[0]} has "
                               f"{archs[0].get('in_channels', 1)}")
        nets.append(net)
        infos.append({**info, "model_dir": str(d), "sha256": file_sha(d / "shape-net.pt")})
        archs.append(arch)
    from .networks import build, load_weights

    ens = build("shape-net", {"members": archs}, psf_encoder=ae.encoder)
    for dst, src in zip(ens.members, nets, strict=True):
        load_weights(dst, src.state_dict(), kind="shape-net", where="ensemble member")
    ens.eval()
    o.mkdir(parents=True, exist_ok=True)
    for part in (*SHARED_PARTS, "manifest.json"):
        if (dirs[0] / part).is_file():  # (a member without a manifest gets a new one)
            with atomic_path(o / part) as tmp:
                shutil.copyfile(dirs[0] / part, tmp)
    first = infos[0]
    info = {"command": command, "stage": "ensemble", "members": infos,
            "git_revision": git_revision(),
            "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
            **{k: first.get(k) for k in ("schedule", "image_size", "pixel_scale_arcsec",
                                         "in_channels")},
            "denoiser_sha256": ref["denoiser.pt"],
            "psf_encoder_sha256": ref["psf-encoder.pt"]}
    for k in ("schedule", "image_size", "pixel_scale_arcsec"):
        if any(i.get(k) != first.get(k) for i in infos):
            raise DatasetError(f"ensemble members disagree on {k}: "
                               f"{[i.get(k) for i in infos]}")
    caps = [i["max_peak_snr"] for i in infos if i.get("max_peak_snr")]
    info["max_peak_snr"] = min(caps) if caps else None  # never beyond any member's set
    save_component(o, "shape-net", ens, {"members": archs}, info)  # updates the manifest
    return info
