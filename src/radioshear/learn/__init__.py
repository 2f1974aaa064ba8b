"""Learning components of DeepShape: training sets, networks, HQS, training loops.

Everything here imports PyTorch (and deepinv, e2cnn) lazily, inside functions or in
modules that only :mod:`radioshear.methods.deepshape` and ``radioshear train`` import, so
the rest of radioshear runs without them.

Layout
------
:mod:`~radioshear.learn.trainset`
    Training sets simulated with the fast image path (many galaxies per pointing, one PSF
    per pointing), stored as one HDF5 file.
:mod:`~radioshear.learn.networks`
    The DRUNet denoiser (deepinv), the E(2)-equivariant encoders (e2cnn), the PSF
    autoencoder and the shape network.
:mod:`~radioshear.learn.hqs`
    Half-quadratic-splitting plug-and-play reconstruction, batched, in Fourier space.
:mod:`~radioshear.learn.loop`
    The resumable training loop (checkpoints, curves) and its ``TrainingParams``.
:mod:`~radioshear.learn.training`
    The trainings of the denoiser, the PSF encoder and the shape network.
:mod:`~radioshear.learn.schedule`, :mod:`~radioshear.learn.ensemble`
    The HQS schedule search (and the cached reconstructions); ensembles of shape nets.
:mod:`~radioshear.learn.modeldir`
    Model directories: weights, architecture, HQS schedule and their manifest.

Units
-----
Inside the networks every image is in units of the source's dirty-image noise RMS σ:
the dirty image ``i_D / σ`` (dimensionless), the sky ``i / σ`` (σ-units per pixel), so
that the data term of the HQS has unit noise variance.
"""

from __future__ import annotations

__all__ = ["torch_device", "require_torch"]


def require_torch():
    """Import torch, deepinv and e2cnn, or raise a clear error naming the extra."""
    try:
        import deepinv  # noqa: F401
        import e2cnn  # noqa: F401
        import torch
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            f"DeepShape needs PyTorch, deepinv and e2cnn ({exc}); install them with "
            "`pip install 'radioshear[deepshape]'` (make test/make demo do it)") from exc
    return torch


def torch_device(device: str | None = None):
    """``device`` if given, else CUDA when PyTorch sees a GPU, else the CPU."""
    torch = require_torch()
    if device:
        return torch.device(device)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")
