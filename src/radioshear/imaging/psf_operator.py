r"""The one PSF-convolution operator: ``A`` (sky → dirty) and ``A_adjoint``, numpy or torch.

Definition
----------
A PSF ``P`` on an M×M lag grid has its peak (lag 0) at pixel ``[M/2, M/2]``.  Its
*transfer function* is ``H = rfft2(ifftshift(P))`` (lag 0 moved to index 0):
:func:`psf_transfer`, the one kernel construction of every PSF operator in radioshear.
For an N×N image ``x`` (Jy/pixel),

.. math::
    (A x)(p) = \sum_q x(q)\, P(p - q), \qquad
    (A^\top y)(q) = \sum_p y(p)\, P(p - q),

computed as ``irfft2(rfft2(x, s=(M, M)) · H)[:N, :N]`` and
``irfft2(rfft2(y, s=(M, M)) · conj(H))[:N, :N]``:

* ``M = 2N`` (the simulator's PSF, :attr:`ImagedPointing.psf`): the lags ``p - q`` of an
  N×N image span ``[-(N-1), N-1]``², so the zero-padded transform gives the *linear*
  convolution -- exactly the dirty image of visibilities predicted from ``x`` and imaged
  without the w-term (:mod:`radioshear.imaging.fastpath`);
* ``M = N``: the *circular* convolution on the N×N grid, the model DeepShape's HQS
  inverts (:mod:`radioshear.learn.hqs`, torch).

``backend="torch"`` runs the same operations with ``torch.fft`` on (batches of) tensors;
torch is imported only then.

Exact SNR
---------
With the unnormalised natural-weight lag PSF ``Q`` (weights ``1/σ²``, 2N×2N,
:attr:`PointingImager.lag_natural`), the visibility SNR of a model follows without
predicting visibilities: ``Σ_i |V_i|²/σ_i² = Σ_Δ R(Δ) Q(Δ)`` with ``R`` the model's
autocorrelation (:meth:`PSFOperator.snr`), or, by Parseval on the same zero-padded
transform that ``A`` computes, ``Σ_k |x̂_k|² Q̂_k / (2N)²`` (:meth:`PSFOperator.A_and_snr`).
The two are the same number in two floating-point orders; each is kept where it has always
been used (single sources: the lag sum; shear fields and training sets: Parseval), so that
stored datasets and shear shards keep their bits.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import DataError

__all__ = ["PSFOperator", "PSFConvolver", "psf_transfer", "BACKENDS"]

BACKENDS = ("numpy", "torch")


class _Numpy:
    """scipy.fft on one thread."""

    def __init__(self):
        import scipy.fft

        self.fft = scipy.fft

    def ifftshift(self, a):
        return self.fft.ifftshift(a, axes=(-2, -1))

    def rfft2(self, a, s=None):
        return self.fft.rfft2(a, s=s, workers=1)

    def irfft2(self, a, s):
        return self.fft.irfft2(a, s=s, workers=1)

    @staticmethod
    def conj(a):
        return np.conj(a)

    @staticmethod
    def contiguous(a):
        return np.ascontiguousarray(a)


class _Torch:
    """torch.fft (imported here, lazily)."""

    def __init__(self):
        import torch

        self.fft = torch.fft

    def ifftshift(self, a):
        return self.fft.ifftshift(a, dim=(-2, -1))

    def rfft2(self, a, s=None):
        return self.fft.rfft2(a) if s is None else self.fft.rfft2(a, s=s)

    def irfft2(self, a, s):
        return self.fft.irfft2(a, s=s)

    @staticmethod
    def conj(a):
        return a.conj()

    @staticmethod
    def contiguous(a):
        return a.contiguous()


def _backend(name: str):
    if name == "numpy":
        return _Numpy()
    if name == "torch":
        return _Torch()
    raise DataError(f"PSF operator backend must be one of {BACKENDS}, got {name!r}")


def psf_transfer(psf, *, backend: str = "numpy"):
    """Transfer function ``H = rfft2(ifftshift(psf))`` of a PSF peaked at ``[M/2, M/2]``.

    Parameters
    ----------
    psf : ndarray or tensor, shape (..., M, M), float
        PSF (or a batch of PSFs) with lag 0 at pixel ``[M/2, M/2]``.
    backend : {"numpy", "torch"}

    Returns
    -------
    complex ndarray or tensor, shape (..., M, M//2 + 1)
    """
    b = _backend(backend)
    return b.rfft2(b.ifftshift(psf))


class PSFOperator:
    """Convolution by a PSF: ``A`` (sky → dirty image) and its adjoint ``A_adjoint``.

    Parameters
    ----------
    psf : ndarray or tensor, shape (..., M, M), float64
        PSF with its peak (lag 0) at ``[M/2, M/2]``: ``M = 2N`` for the exact linear
        convolution of N×N images (a 2N×2N PSF, N even), ``M = N`` for the circular one.
    image_size : int, optional
        N; default ``M // 2`` (linear).  Must be ``M // 2`` or ``M``.
    lag_natural : ndarray, shape (2N, 2N), optional
        The unnormalised natural-weight lag PSF ``Q``, for :meth:`snr` and
        :meth:`A_and_snr` (numpy, linear operators only).
    backend : {"numpy", "torch"}

    Attributes
    ----------
    n : int
        Image side N.
    size : int
        Lag-grid side M.
    transfer : complex ndarray or tensor, shape (..., M, M//2 + 1)
        :func:`psf_transfer` of ``psf``.
    """

    def __init__(self, psf, *, image_size: int | None = None, lag_natural=None,
                 backend: str = "numpy"):
        self._b = _backend(backend)
        if backend == "numpy":
            psf = np.asarray(psf, float)
        shape = tuple(psf.shape)
        if len(shape) < 2 or shape[-1] != shape[-2]:
            raise DataError(f"psf must be (..., M, M), got {shape}")
        self.size = m = int(shape[-1])
        self.n = n = m // 2 if image_size is None else int(image_size)
        if n not in (m // 2, m) or (n == m // 2 and m % 4):
            raise DataError(f"psf of side {m} does not fit images of side {n} (expected a "
                            "(2N, 2N) PSF with N even, or an (N, N) one)")
        self.backend = backend
        self.transfer = psf_transfer(psf, backend=backend)
        self._lag = None if lag_natural is None else np.asarray(lag_natural, float)
        self._q_ft = None

    def _check(self, x):
        if tuple(x.shape[-2:]) != (self.n, self.n):
            raise DataError(f"image must be (..., {self.n}, {self.n}), got {tuple(x.shape)}")
        return np.asarray(x, float) if self.backend == "numpy" else x

    def A(self, x):
        """Dirty image (Jy/beam) of ``x`` (Jy/pixel), shape (..., N, N) -> (..., N, N)."""
        x = self._check(x)
        s = (self.size, self.size)
        out = self._b.irfft2(self._b.rfft2(x, s=s) * self.transfer, s=s)
        # output pixel p needs lag p - q; lag 0 sits at index 0 after ifftshift, and the
        # image's pixel q = 0 is at index 0, so the image occupies [0:N, 0:N]
        return self._b.contiguous(out[..., :self.n, :self.n])

    __call__ = A

    def A_adjoint(self, y):
        """``Aᵀ y``: correlation of ``y`` (..., N, N) with the PSF, shape (..., N, N)."""
        y = self._check(y)
        s = (self.size, self.size)
        out = self._b.irfft2(self._b.rfft2(y, s=s) * self._b.conj(self.transfer), s=s)
        return self._b.contiguous(out[..., :self.n, :self.n])

    def _need_lag(self):
        if self._lag is None or self.backend != "numpy" or self.size != 2 * self.n:
            raise DataError("the exact SNR needs a numpy PSFOperator on a 2N PSF built with "
                            "lag_natural (the natural-weight lag PSF)")

    def snr(self, x) -> float:
        r"""Exact visibility SNR ``sqrt(Σ_i |V_i|²/σ_i²)`` of ``x`` (N, N), by the lag sum
        ``Σ_Δ R(Δ) Q(Δ)`` (``R`` the autocorrelation of ``x``)."""
        self._need_lag()
        x = self._check(x)
        b, s = self._b, (self.size, self.size)
        ft = b.rfft2(x, s=s)
        acorr = b.fft.fftshift(b.irfft2(ft * np.conj(ft), s=s))
        return float(np.sqrt(max(np.sum(acorr * self._lag), 0.0)))

    def A_and_snr(self, x) -> tuple[np.ndarray, float]:
        r"""``(A x, snr)`` from one transform of ``x`` (N, N): the SNR by Parseval,
        ``Σ_k |x̂_k|² Q̂_k / (2N)²`` (``Q`` even, so ``Q̂`` is real)."""
        self._need_lag()
        x = self._check(x)
        n, b, s = self.n, self._b, (self.size, self.size)
        if self._q_ft is None:
            # rfft bins other than the first and the Nyquist column stand for two bins
            q_ft = b.rfft2(b.ifftshift(self._lag)).real
            q_ft[:, 1:n] *= 2.0
            self._q_ft = q_ft / (2 * n) ** 2
        ft = b.rfft2(x, s=s)
        dirty = b.irfft2(ft * self.transfer, s=s)[:n, :n]
        p = ft.real * ft.real + ft.imag * ft.imag
        snr2 = float(np.sum(p * self._q_ft))
        return np.ascontiguousarray(dirty), math.sqrt(max(snr2, 0.0))


#: The name of :class:`PSFOperator` before it had ``A_adjoint`` (its call is ``A``).
PSFConvolver = PSFOperator
