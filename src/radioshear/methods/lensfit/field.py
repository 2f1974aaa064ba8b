"""Several sources of one pointing, each fitted on its own facet (RadioLensfit's faceting)."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from ...constants import ARCSEC_TO_RAD
from ...errors import ConfigError
from ..base import ShapeResult
from .method import LensFit
from .params import LensfitParams

__all__ = ["fit_field", "radec_to_lm", "predict_source"]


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


def _field_inputs(sources, phase_centre, method, n_iter, params) -> tuple[np.ndarray, LensFit]:
    """Validated ``(l, m)`` positions (nsrc, 2) and the method of :func:`fit_field`."""
    if method is None:
        method = LensFit(params=params)
    if not isinstance(method, LensFit):
        raise ConfigError("fit_field.method", method, "a LensFit instance or None")
    if params is not None and LensfitParams.from_spec(params) != method.params:
        raise ConfigError("fit_field.params", params,
                          "None or the params of the given method (LensFit(params=...))")
    if not isinstance(n_iter, int) or n_iter < 1:
        raise ConfigError("fit_field.n_iter", n_iter, "an integer >= 1")
    src = np.asarray(sources, float)
    if src.ndim != 2 or src.shape[1] != 2 or not np.all(np.isfinite(src)):
        raise ConfigError("fit_field.sources", sources, "an (nsrc, 2) array of finite numbers")
    if phase_centre is not None:
        l_, m_ = radec_to_lm(src[:, 0], src[:, 1], float(phase_centre[0]),
                             float(phase_centre[1]))
        src = np.stack([l_, m_], axis=1)
    return src, method


def fit_field(vis, sources, *, phase_centre=None, method: LensFit | None = None,
              n_iter: int = 3, params: LensfitParams | dict | None = None
              ) -> list[ShapeResult]:
    """Fit several well-separated sources of one pointing, each on its own facet.

    RadioLensfit's faceting (Rivi et al. 2019): for each source in turn the current models
    of all the *other* sources are subtracted from the visibilities, the residual is
    phase-rotated to the source (with the w-term) and reduced to the source's facet
    (:func:`~.cells.reduce_visibilities`), and the source is fitted there
    (:meth:`LensFit.fit_cells`); its model is then updated (Gauss-Seidel).  At most
    ``n_iter`` passes over all sources, fewer once no ML ellipticity moved by more than
    ``params.field_tol`` of its error in a pass.  The models have no pixel window (real
    data) unless the method's ``pixel_window`` is a number.

    Parameters
    ----------
    vis : Visibilities
        The pointing's visibilities, ``uvw_m`` (nrow, 3) m, ``vis`` (nrow, nchan) Jy.
    sources : array_like, shape (nsrc, 2)
        Source positions: direction cosines ``(l, m)`` (l East, m North) without
        ``phase_centre``; ``(ra, dec)`` in radians with it.
    phase_centre : (float, float) or None
        ``(ra0, dec0)`` of the pointing, radians (e.g. ``Observation.ra_rad, dec_rad``).
    method : LensFit or None
        Options of the fit (default ``LensFit(params=params)``).
    n_iter : int
        Most passes over the sources (≥ 1).  The first pass fits each source with only
        the earlier ones subtracted; a noiseless 3-source test field converges to 1e-5 in
        three.
    params : LensfitParams, dict or None
        Accuracy settings when ``method`` is None; with a method, None or its own.

    Returns
    -------
    list of ShapeResult
        One per source, in order; ``extra`` adds the fitted ``l_rad``, ``m_rad``.
    """
    src, method = _field_inputs(sources, phase_centre, method, n_iter, params)
    tol = method.params.field_tol
    data = np.asarray(vis.vis)
    data = (data[:, None] if data.ndim == 1 else data).astype(np.complex128)
    total = np.zeros_like(data)
    pw = method.options["pixel_window"]
    pixel = pw * ARCSEC_TO_RAD if isinstance(pw, (int, float)) else None
    theta: list = [None] * len(src)
    where = [tuple(p) for p in src]
    fits: list = [None] * len(src)
    for _ in range(n_iter):
        moved = 0.0
        for j, (l0, m0) in enumerate(src):
            t0 = time.perf_counter()
            own = predict_source(vis, theta[j], *where[j], pixel) \
                if theta[j] is not None else 0.0
            resid = dataclasses.replace(vis, vis=data - total + own)
            cells = method.reduce(resid, l0=l0, m0=m0, pixel_rad=pixel)
            fr = method.fit_cells(cells, t_grid=time.perf_counter() - t0,
                                  regrid=lambda a, b, r=resid: method.reduce(
                                      r, l0=a, m0=b, pixel_rad=pixel))
            fits[j] = dataclasses.replace(fr.result, seconds=time.perf_counter() - t0)
            p = fr.params
            if np.all(np.isfinite(p)) and p[0] > 0:
                new_where = (fr.cells.l0 - p[4], fr.cells.m0 + p[5])
                new = predict_source(vis, p, *new_where, pixel)
                total += new - own
                err = max(fr.result.e1_err, fr.result.e2_err, 1e-12)
                moved = max(moved, np.inf if theta[j] is None else
                            float(np.max(np.abs(p[2:4] - theta[j][2:4]))) / err)
                theta[j], where[j] = p, new_where
            else:
                moved = np.inf
        if moved < tol:
            break
    return fits
