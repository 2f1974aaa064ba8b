"""The reference field path (RadioLensfit's faceting on all visibilities per source)."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ...constants import ARCSEC_TO_RAD
from ..base import ShapeResult
from .field import field_inputs, predict_source
from .method import LensFit
from .params import LensfitParams

__all__ = ["fit_field_reference"]


def fit_field_reference(vis, sources, *, phase_centre=None, method: LensFit | None = None,
                        n_iter: int = 3, params: LensfitParams | dict | None = None
                        ) -> list[ShapeResult]:
    """The reference field path: :func:`~.field.fit_field` as it was before issue 14.

    Unseeded, the residual recomputed from all visibilities for each source
    (:func:`~.field.predict_source`, :func:`~.cells.reduce_visibilities`); kept as the
    reference the fast path is tested against.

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
    src, method = field_inputs(sources, phase_centre, method, n_iter, params)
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
