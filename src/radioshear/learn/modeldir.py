"""Model directories: the trained networks, the HQS schedule and their provenance.

A model directory holds

``denoiser.pt``, ``psf-encoder.pt``, ``shape-net.pt``
    ``torch.save`` of ``{"kind", "arch", "state_dict", "info"}``: the architecture
    arguments of :func:`radioshear.learn.networks.build`, the weights, and ``info``
    (command, training set and its seed, git revision, steps, losses, seconds).  What
    follows from the weights or the architecture (e2cnn's expanded filters and sampled
    bases, :data:`DERIVED_STATE`) and a shape network's copy of the PSF encoder are not
    stored; loading rebuilds them.  A shape network may be an ensemble
    (``arch = {"members": [...]}``, :func:`radioshear.learn.training.make_ensemble`).
``hqs.json``
    The HQS schedule (:class:`~radioshear.learn.hqs.HQSSchedule`) and the table of the
    search that chose it.
``manifest.json``
    Every component's ``info`` in one place (rewritten after each training).
``checkpoints/``, ``*-curve.png``, ``*-history.json``
    Resume state and training curves (not needed for inference; not shipped).

The model shipped with radioshear lives in ``radioshear/methods/data/deepshape``
(:data:`SHIPPED_MODEL`); inference loads it unless given another directory.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import DatasetError
from ..io.atomic import atomic_path, write_json
from . import require_torch

__all__ = ["SHIPPED_MODEL", "COMPONENTS", "TRAINED_WITH", "model_id", "file_sha",
           "check_trained_with", "save_component", "load_component",
           "load_schedule", "save_schedule", "update_manifest", "DeepShapeModel"]

SHIPPED_MODEL = Path(__file__).resolve().parent.parent / "methods" / "data" / "deepshape"
COMPONENTS = ("denoiser", "psf-encoder", "shape-net")


def model_id(model_dir=None) -> str:
    """Short SHA-256 of a model directory's weights and schedule (no torch import).

    Raises
    ------
    DatasetError
        The directory, or one of its three weight files, does not exist.
    """
    import hashlib

    d = Path(model_dir) if model_dir else SHIPPED_MODEL
    if not d.is_dir():
        raise DatasetError(f"DeepShape model directory {d}: not found (make one with "
                           "`radioshear train ... --out DIR`)")
    h = hashlib.sha256()
    for name in (*(f"{c}.pt" for c in COMPONENTS), "hqs.json"):
        f = d / name
        if not f.is_file():
            if name == "hqs.json":
                continue
            raise DatasetError(f"DeepShape model: {f} not found (train it with "
                               f"`radioshear train {f.stem} --out {d}`)")
        h.update(name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:12]


def file_sha(path) -> str:
    """The first 16 hex digits of a file's SHA-256: how a part of a model is identified
    in another part's ``info`` (and in cache keys)."""
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


#: The parts a shape network is trained against, and the ``info`` key recording each
#: one's :func:`file_sha`.
TRAINED_WITH = (("denoiser.pt", "denoiser_sha256"), ("psf-encoder.pt", "psf_encoder_sha256"))


def check_trained_with(model_dir, info: dict, where: str) -> None:
    """Raise :class:`DatasetError` (naming ``where``) unless ``model_dir``'s denoiser and
    PSF encoder are the ones the shape network with ``info`` was trained with (parts
    that ``info`` does not record are not checked)."""
    for part, key in TRAINED_WITH:
        want = info.get(key)
        if want is None:
            continue
        if not (isinstance(want, str) and len(want) >= 12):
            raise DatasetError(f"{where}: shape-net.pt records {key} = {want!r}, expected "
                               "a sha256 hex digest")
        have = file_sha(Path(model_dir) / part)
        if not have.startswith(want[:len(have)]):
            raise DatasetError(
                f"{where}: {part} is not the one the shape network was trained with "
                f"(sha256 {have[:12]}…, expected {want[:12]}…); restore it or train the "
                "shape network again")


def save_component(model_dir, kind: str, net, arch: dict, info: dict, *,
                   name: str | None = None) -> Path:
    """Write ``MODEL_DIR/{name or kind}.pt``; the manifest records ``kind``'s info (with
    the versions of the libraries that rebuild the weights' derived entries)."""
    from importlib.metadata import version

    from .networks import stored_key

    torch = require_torch()
    d = Path(model_dir)
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"{name or kind}.pt"
    state = {k: v.detach().cpu() for k, v in net.state_dict().items() if stored_key(k, kind)}
    info = {**info, "libraries": {lib: version(lib) for lib in ("torch", "e2cnn", "deepinv")}}
    with atomic_path(path) as tmp:
        torch.save({"kind": kind, "arch": arch, "state_dict": state, "info": info}, tmp)
    if name is None:
        update_manifest(d, kind, info)
    return path


def _read_pt(path: Path):
    torch = require_torch()
    if not path.is_file():
        raise DatasetError(f"DeepShape model: {path} not found (train it with "
                           f"`radioshear train {path.stem} --out {path.parent}`)")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file gets the same message
        raise DatasetError(f"DeepShape model: {path} is not a radioshear model file "
                           f"({exc})") from exc


def load_component(model_dir, kind: str, *, psf_encoder=None, device=None, name=None):
    """The trained network ``kind`` (file ``{name or kind}.pt``) of ``model_dir``, in eval
    mode; its ``info`` and architecture."""
    from .networks import build, load_weights

    rec = _read_pt(Path(model_dir) / f"{name or kind}.pt")
    if rec.get("kind") != kind:
        raise DatasetError(f"DeepShape model: {model_dir}/{kind}.pt holds a "
                           f"{rec.get('kind')!r}, expected {kind!r}")
    net = build(kind, rec["arch"], psf_encoder=psf_encoder)
    # files written before the derived entries were dropped still load: they are ignored
    load_weights(net, rec["state_dict"], kind=kind,
                 where=f"DeepShape model: {model_dir}/{name or kind}.pt")
    if device is not None:
        net.to(device)
    return net.eval(), rec.get("info", {}), rec["arch"]


def save_schedule(model_dir, schedule, search: list | None = None, info: dict | None = None):
    """Write ``hqs.json`` (the schedule, the search table, provenance) and the manifest."""
    d = Path(model_dir)
    d.mkdir(parents=True, exist_ok=True)
    rec = {"schedule": schedule.to_dict(), "search": search or [], "info": info or {}}
    path = d / "hqs.json"
    write_json(path, rec, indent=1, sort_keys=False)
    update_manifest(d, "hqs", {**(info or {}), "schedule": schedule.to_dict()})


def load_schedule(model_dir):
    """The HQS schedule of ``hqs.json`` (the default schedule when there is none)."""
    from .hqs import HQSSchedule

    path = Path(model_dir) / "hqs.json"
    if not path.is_file():
        return HQSSchedule()
    try:
        return HQSSchedule(**json.loads(path.read_text())["schedule"])
    except (ValueError, KeyError, TypeError) as exc:
        raise DatasetError(f"DeepShape model: {path}: not an HQS schedule ({exc})") from exc


def update_manifest(model_dir, kind: str, info: dict) -> None:
    """Record ``kind``'s ``info`` in ``manifest.json`` (an unreadable one starts afresh)."""
    path = Path(model_dir) / "manifest.json"
    man = {}
    if path.is_file():
        try:
            man = json.loads(path.read_text())
        except ValueError:
            man = {}
    man[kind] = info
    write_json(path, man, indent=1, sort_keys=False)


class DeepShapeModel:
    """The three trained parts and the schedule, ready for inference.

    Parameters
    ----------
    model_dir : path, optional
        Default :data:`SHIPPED_MODEL`.
    device : str, optional
        ``cuda`` when available, else ``cpu`` (:func:`radioshear.learn.torch_device`).
    """

    def __init__(self, model_dir=None, device=None):
        from . import torch_device

        self.model_dir = Path(model_dir) if model_dir else SHIPPED_MODEL
        if not self.model_dir.is_dir():
            raise DatasetError(f"DeepShape model directory {self.model_dir}: not found")
        self.device = torch_device(device)
        self.denoiser, self.denoiser_info, _ = load_component(self.model_dir, "denoiser",
                                                              device=self.device)
        ae, _, _ = load_component(self.model_dir, "psf-encoder")
        self.shape_net, self.shape_info, _ = load_component(
            self.model_dir, "shape-net", psf_encoder=ae.encoder, device=self.device)
        self.schedule = load_schedule(self.model_dir)
        tuned = self.shape_info.get("schedule")
        if tuned is not None and tuned != self.schedule.to_dict():
            raise DatasetError(
                f"DeepShape model {self.model_dir}: the shape network was fine-tuned on "
                f"reconstructions with the HQS schedule {tuned}, but hqs.json holds "
                f"{self.schedule.to_dict()}; fine-tune again (`radioshear train shape-net "
                f"--stage finetune`) or restore hqs.json")
        check_trained_with(self.model_dir, self.shape_info,
                           f"DeepShape model {self.model_dir}")
        for p in (*self.denoiser.parameters(), *self.shape_net.parameters()):
            p.requires_grad_(False)
