"""Geometry and prediction of a field's sources: direction cosines of a catalogue position
and the exponential model's visibilities at an offset source (w-term included), used by
:func:`~.field.fit_field` and ``measure``'s neighbour subtraction.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["radec_to_lm", "predict_source"]


def radec_to_lm(ra_rad, dec_rad, ra0_rad: float, dec0_rad: float):
    """Direction cosines (l East, m North) of ``(ra, dec)`` about the phase centre (SIN).

    Parameters
    ----------
    ra_rad, dec_rad : float or ndarray
        Positions, radians.
    ra0_rad, dec0_rad : float
        The phase centre, radians.

    Returns
    -------
    l, m : ndarray
    """
    ra, dec = np.asarray(ra_rad, float), np.asarray(dec_rad, float)
    da = ra - ra0_rad
    l_ = np.cos(dec) * np.sin(da)
    m_ = np.sin(dec) * np.cos(dec0_rad) - np.cos(dec) * np.sin(dec0_rad) * np.cos(da)
    return l_, m_


def predict_source(vis, params, l_rad: float, m_rad: float,
                   pixel_rad: float | None = None) -> np.ndarray:
    """Visibilities of the exponential ``params`` at ``(l, m)`` on the samples of ``vis``.

    The model of :func:`~radioshear.observation.predict.predict_exponential` with the
    w-term (:func:`~.kernels.predict_rows`).

    Parameters
    ----------
    vis : Visibilities
        ``uvw_m`` (nrow, 3) m, ``freq_hz`` (nchan,), ``vis`` (for its shape).
    params : ndarray, shape (6,)
        ``I0`` (Jy), ``ln(α / rad)``, ``g1``, ``g2`` (the position entries are unused).
    l_rad, m_rad : float
        Direction cosines of the source (l East, m North).
    pixel_rad : float or None
        Pixel scale of a pixel window to apply (None: none).

    Returns
    -------
    ndarray, shape (nrow, nchan), complex128, Jy
    """
    from .kernels import predict_rows

    out = np.zeros(np.shape(vis.vis) if np.ndim(vis.vis) == 2 else (len(vis.vis), 1),
                   np.complex128)
    t = (2.0 * math.pi * math.exp(params[1])) ** 2
    nm1 = math.sqrt(max(1.0 - l_rad * l_rad - m_rad * m_rad, 0.0)) - 1.0
    predict_rows(np.ascontiguousarray(vis.uvw_m, np.float64),
                 np.ascontiguousarray(vis.freq_hz, np.float64), float(params[0]), t,
                 float(params[2]), float(params[3]), float(l_rad), float(m_rad), nm1, out,
                 0.0 if pixel_rad is None else float(pixel_rad))
    return out
