"""Visibility noise: the complex Gaussian noise of a pointing, and per-visibility broadcasting."""

from __future__ import annotations

import numpy as np

__all__ = ["draw_noise", "per_visibility"]


def per_visibility(values, shape) -> np.ndarray:
    """Broadcast a per-row ``(nrow,)`` or per-visibility ``(nrow, nchan)`` array to ``shape``."""
    values = np.asarray(values, float)
    if values.ndim == 1:
        values = values[:, None]
    return np.broadcast_to(values, shape)


def draw_noise(rng: np.random.Generator, sigma_rows: np.ndarray, nchan: int) -> np.ndarray:
    """Complex visibility noise, shape (nrow, nchan), complex128: σ (N(0,1) + i N(0,1)).

    Parameters
    ----------
    rng : numpy.random.Generator
        The noise stream (one per source or per galaxy, never a global generator).
    sigma_rows : ndarray, shape (nrow,), float64, Jy
        Noise standard deviation on each of Re and Im of every row.
    nchan : int

    Notes
    -----
    The standard normals are drawn in single precision (twice as fast; a float32 normal
    deviate is exact to 6e-8 of itself), real block first, then the imaginary block.
    """
    shape = (sigma_rows.shape[0], nchan)
    noise = np.empty(shape, np.complex128)
    noise.real = rng.standard_normal(shape, dtype=np.float32)
    noise.imag = rng.standard_normal(shape, dtype=np.float32)
    noise *= sigma_rows[:, None]
    return noise
