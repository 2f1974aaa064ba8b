r"""Plug-and-play reconstruction by half-quadratic splitting (HQS), batched.

For a dirty image ``i_D = H i + n`` in σ units (unit noise variance; :mod:`radioshear.learn`),
with ``H`` the circular convolution by the source's PSF on the N×N image grid
(:class:`radioshear.imaging.PSFOperator` with ``image_size = N``, torch backend), HQS
alternates (section 3.1.3 of the reference, σ = 1):

.. math::

    i_{k+1} &= (H^\dagger H + \mu_k I)^{-1} (H^\dagger i_D + \mu_k z_k), \\
    z_{k+1} &= \mathrm{DN}(i_{k+1}; \sigma_k), \qquad \sigma_k = \sqrt{\lambda / \mu_k}.

The first update is solved exactly in Fourier space (``H`` is diagonal there).  The
denoiser sees the central 64×64 support around the source (where every galaxy lies; the
rest of ``z`` is zero, the prior of an isolated source at the phase centre).  ``z_0 = 0``,
so the first step is a Wiener-like filter of the dirty image.  ``σ_k`` decreases
geometrically from ``sigma_max`` to ``sigma_min`` over ``n_iter`` steps (DPIR's
schedule); the parameters are chosen by ``radioshear train schedule`` and stored with
the model (``hqs.json``).

Circularity: the dirty image is the *linear* convolution of the sky with the 2N PSF.
Because the sky is confined to the central support, the circular model with the N×N
PSF differs from it only by PSF sidelobes farther than N/2 from the source wrapping
around; the shape network is trained on reconstructions made this way, so what remains
of it is learned, not ignored.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import ConfigError
from . import require_torch
from .trainset import DENOISE_CROP

__all__ = ["HQSSchedule", "psf_transfer", "data_step", "reconstruct", "rotate_about_centre",
           "mirror_about_centre"]


@dataclasses.dataclass(frozen=True)
class HQSSchedule:
    """HQS parameters (σ units of the dirty-image noise).

    Attributes
    ----------
    n_iter : int
        Iterations (the reference's code uses 30).
    lam : float
        Regularisation weight λ; ``μ_k = λ / σ_k²``.
    sigma_max, sigma_min : float
        First and last denoiser noise level σ_k (geometric in between).
    """

    n_iter: int = 16
    lam: float = 0.3
    sigma_max: float = 5.0
    sigma_min: float = 0.2

    def __post_init__(self):
        if not (isinstance(self.n_iter, int) and self.n_iter >= 1):
            raise ConfigError("hqs.n_iter", self.n_iter, "a positive integer")
        for k in ("lam", "sigma_max", "sigma_min"):
            if not float(getattr(self, k)) > 0:
                raise ConfigError(f"hqs.{k}", getattr(self, k), "a positive number")
        if self.sigma_min > self.sigma_max:
            raise ConfigError("hqs.sigma_min", self.sigma_min, f"<= sigma_max "
                              f"({self.sigma_max})")

    def sigmas(self) -> np.ndarray:
        """σ_k, k = 0 … n_iter-1."""
        return np.geomspace(self.sigma_max, self.sigma_min, self.n_iter)

    def mus(self) -> np.ndarray:
        return self.lam / self.sigmas() ** 2

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def psf_transfer(psf):
    """``H`` in Fourier space: the transfer function of the (B, N, N) PSF with its peak at
    ``[N/2, N/2]``, i.e. :class:`~radioshear.imaging.PSFOperator` ``(psf, image_size=N,
    backend="torch")`` -- the circular case of radioshear's one PSF operator."""
    require_torch()
    from ..imaging.psf_operator import PSFOperator

    return PSFOperator(psf, image_size=psf.shape[-1], backend="torch").transfer


def data_step(dirty_ft, h_ft, z, mu):
    """``(H^† H + μ I)^{-1} (H^† i_D + μ z)`` for a batch.

    Parameters
    ----------
    dirty_ft : complex tensor (B, N, N//2+1)
        rfft2 of the dirty image.
    h_ft : complex tensor (B, N, N//2+1)
        :func:`psf_transfer`.
    z : tensor (B, N, N)
    mu : float or tensor (B,)
    """
    torch = require_torch()
    n = z.shape[-1]
    mu = torch.as_tensor(mu, dtype=z.dtype, device=z.device).reshape(-1, 1, 1)
    num = h_ft.conj() * dirty_ft + mu * torch.fft.rfft2(z)
    return torch.fft.irfft2(num / (h_ft.real ** 2 + h_ft.imag ** 2 + mu), s=(n, n))


def reconstruct(dirty, psf, denoiser, schedule: HQSSchedule, *, support: int = DENOISE_CROP,
                return_data_step: bool = False):
    """HQS reconstruction of a batch.

    Parameters
    ----------
    dirty : tensor (B, N, N)
        Dirty images in σ units.
    psf : tensor (B, N, N)
        PSFs, peak 1 at ``[N/2, N/2]``.
    denoiser : callable ``(x (B, 1, S, S), sigma (B,)) -> (B, 1, S, S)``
    schedule : HQSSchedule
    return_data_step : bool
        Also return the last data-consistent image ``i_K`` (the input of the last
        denoising): it keeps what the data say where the denoiser's prior overrides
        them, and is what a two-channel shape network reads beside ``z``.

    Returns
    -------
    tensor (B, N, N)
        The last ``z`` (denoised, zero outside the support), σ units per pixel; with
        ``return_data_step``, the pair ``(z, i_K)``, ``i_K`` also zero outside the
        support.
    """
    torch = require_torch()
    n = dirty.shape[-1]
    lo = n // 2 - support // 2
    h_ft = psf_transfer(psf)
    d_ft = torch.fft.rfft2(dirty)
    z = torch.zeros_like(dirty)
    sig = torch.ones(len(dirty), dtype=dirty.dtype, device=dirty.device)
    for s_k, mu_k in zip(schedule.sigmas(), schedule.mus(), strict=True):
        x = data_step(d_ft, h_ft, z, float(mu_k))
        zc = denoiser(x[:, None, lo:lo + support, lo:lo + support], sig * float(s_k))
        z = torch.zeros_like(dirty)
        z[:, lo:lo + support, lo:lo + support] = zc[:, 0]
    if return_data_step:
        xs = torch.zeros_like(dirty)
        xs[:, lo:lo + support, lo:lo + support] = x[:, lo:lo + support, lo:lo + support]
        return z, xs
    return z


def rotate_about_centre(x, k: int):
    """Rotate the last two axes of ``x`` by ``k`` × 90° about pixel ``[N/2, N/2]``, on the
    periodic N×N grid (an exact permutation of the pixels that fixes the phase centre).

    ``torch.rot90`` turns about ``(N-1)/2``; a one-pixel roll brings the centre back.
    """
    torch = require_torch()
    k = int(k) % 4
    y = torch.rot90(x, k, dims=(-2, -1))
    shift = {0: (0, 0), 1: (1, 0), 2: (1, 1), 3: (0, 1)}[k]
    return torch.roll(y, shifts=shift, dims=(-2, -1)) if any(shift) else y


def mirror_about_centre(x):
    """Mirror the last-but-one axis (y → −y) of ``x`` about pixel ``N/2`` on the periodic
    N×N grid: ``out[i] = x[(N - i) mod N]``, an exact permutation fixing the centre row.
    An ellipticity turns to ``(e1, −e2)``."""
    torch = require_torch()
    return torch.roll(torch.flip(x, dims=(-2,)), shifts=1, dims=-2)
