"""The ``lensfit`` shape method: one source per observation, fitted on its facet."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from ...constants import ARCSEC_TO_RAD, EXPONENTIAL_HLR_PER_SCALE
from ...errors import ConfigError, Flag
from ..base import ShapeMethod, ShapeResult
from ..registry import register
from .cells import Cells, reduce_visibilities
from .fit import MLFit, fit_ml, initial_guess
from .params import DEFAULT_PARAMS, LensfitParams
from .posterior import posterior
from .priors import EllipticityPrior, Priors, SizePrior, lensfit_weight, population_config

__all__ = ["LensFit", "FitResult", "ESTIMATORS", "FLUX_PRIORS", "SIZE_PRIORS",
           "ELLIPTICITY_PRIORS", "POSITIONS"]

ESTIMATORS = ("ml", "mean")
FLUX_PRIORS = ("flat", "population")
SIZE_PRIORS = ("population", "flat")
ELLIPTICITY_PRIORS = ("population", "flat")
POSITIONS = ("marginalise", "fixed")
#: A fitted scale length below ``ALPHA_EDGE_LOW x`` the fitting range's lower end or above
#: ``ALPHA_EDGE_HIGH x`` its upper end is "at the edge" (flagged): 0.1 % of the range.
ALPHA_EDGE_LOW = 1.001
ALPHA_EDGE_HIGH = 0.999


@dataclasses.dataclass
class FitResult:
    """Everything one source's fit produced (see :meth:`LensFit.fit_cells`).

    Attributes
    ----------
    result : ShapeResult
    params : ndarray, shape (6,)
        The ML parameters: I0 (Jy), ln(α / rad), g1, g2, x and y (rad, West and North,
        relative to the facet's centre ``(cells.l0, cells.m0)``); NaN without a fit.
    cells : Cells
        The facet the fit ended on (re-gridded when the source was off centre).
    """

    result: ShapeResult
    params: np.ndarray
    cells: Cells


def _check_options(estimator, flux_prior, size_prior, ellipticity_prior, position, both,
                   facet_arcsec, pixel_window, min_snr) -> None:
    for name, val, allowed in (("estimator", estimator, ESTIMATORS),
                               ("flux_prior", flux_prior, FLUX_PRIORS),
                               ("size_prior", size_prior, SIZE_PRIORS),
                               ("ellipticity_prior", ellipticity_prior, ELLIPTICITY_PRIORS),
                               ("position", position, POSITIONS)):
        if val not in allowed:
            raise ConfigError(f"lensfit.{name}", val, f"one of {allowed}")
    if not isinstance(both, bool):
        raise ConfigError("lensfit.both", both, "true or false")
    if facet_arcsec is not None and not (isinstance(facet_arcsec, (int, float))
                                         and math.isfinite(facet_arcsec)
                                         and facet_arcsec > 0):
        raise ConfigError("lensfit.facet_arcsec", facet_arcsec,
                          "a positive number of arcsec or None")
    if not (pixel_window in ("auto", None) or (
            isinstance(pixel_window, (int, float)) and not isinstance(pixel_window, bool)
            and math.isfinite(pixel_window) and pixel_window > 0)):
        raise ConfigError("lensfit.pixel_window", pixel_window,
                          "'auto', None or a positive pixel scale in arcsec")
    if not (isinstance(min_snr, (int, float)) and math.isfinite(min_snr) and min_snr >= 0):
        raise ConfigError("lensfit.min_snr", min_snr, "a non-negative number")


@register("lensfit")
class LensFit(ShapeMethod):
    """RadioLensfit-style visibility-domain shape fitting (``docs/methods.md``, lensfit).

    Parameters
    ----------
    estimator : {"ml", "mean"}
        The reported e1, e2: maximum likelihood (default) or posterior mean.
    both : bool
        Also compute the other estimator (into ``extra``).
    population : PopulationConfig, dict, "reference", "radiolensfit" or None
        The population whose priors are used (default: ``PopulationConfig()``).
    flux_prior : {"flat", "population"}
    size_prior : {"population", "flat"}
    ellipticity_prior : {"population", "flat"}
    position : {"marginalise", "fixed"}
        Marginalise the position (Laplace; the ML position is fitted) or keep the source at
        the phase centre (at the given position in :func:`fit_field`).
    facet_arcsec : float or None
        Facet side; the uv cell is ``1/facet``.  None: ``params.facet_scales`` x the
        largest scale length the size prior allows (16 x 0.894″ = 14.3″ for the reference
        population).
    pixel_window : "auto", None or float
        Pixel scale (arcsec) of the pixel window in the model; "auto": the observation's
        pixel scale when it is a simulation (``true_image`` set), else none.
    min_snr : float
        Flux SNR below which a source is flagged ``NO_SIGNAL``.
    params : LensfitParams, dict of its fields, or None
        Accuracy settings (default :data:`~.params.DEFAULT_PARAMS`).  Recorded in
        :attr:`options` only when not the default.
    """

    needs_visibilities = True

    #: the harness passes the dataset's population (its priors) when none is given
    accepts_population_config = True

    def __init__(self, *, estimator: str = "ml", both: bool = True, population=None,
                 flux_prior: str = "flat", size_prior: str = "population",
                 ellipticity_prior: str = "population", position: str = "marginalise",
                 facet_arcsec: float | None = None, pixel_window="auto",
                 min_snr: float = 5.0, params: LensfitParams | dict | None = None):
        _check_options(estimator, flux_prior, size_prior, ellipticity_prior, position, both,
                       facet_arcsec, pixel_window, min_snr)
        pop = population_config(population)
        prm = LensfitParams.from_spec(params)
        self.params = prm
        self.population = pop
        self.size = SizePrior(size_prior, pop, params=prm)
        self.eprior = EllipticityPrior(ellipticity_prior, pop)
        self.priors = Priors(size=self.size, ellipticity=self.eprior, flux=flux_prior,
                             population=pop, position=position)
        if facet_arcsec is None:
            facet_rad = prm.facet_scales * self.size.alpha_max_rad
        else:
            facet_rad = float(facet_arcsec) * ARCSEC_TO_RAD
        self.du = 1.0 / facet_rad
        self.k_min = prm.k_min_fraction / (2.0 * math.pi * self.size.alpha_max_rad)
        self.options = {"estimator": estimator, "both": both,
                        "population": dataclasses.asdict(pop), "flux_prior": flux_prior,
                        "size_prior": size_prior, "ellipticity_prior": ellipticity_prior,
                        "position": position,
                        "facet_arcsec": facet_rad / ARCSEC_TO_RAD,
                        "pixel_window": pixel_window, "min_snr": float(min_snr)}
        if prm != DEFAULT_PARAMS:
            self.options["params"] = dataclasses.asdict(prm)

    # -- ShapeMethod -----------------------------------------------------------------------
    def _pixel_rad(self, obs) -> float | None:
        """Pixel scale (radians) of the pixel window for ``obs``, or None (no window)."""
        pw = self.options["pixel_window"]
        if pw == "auto":
            if getattr(obs, "true_image", None) is None:
                return None
            return obs.pixel_scale_arcsec * ARCSEC_TO_RAD
        return None if pw is None else pw * ARCSEC_TO_RAD

    def _measure(self, obs) -> ShapeResult:
        t0 = time.perf_counter()
        pixel = self._pixel_rad(obs)
        cells = self.reduce(obs.visibilities, pixel_rad=pixel)
        return self.fit_cells(cells, t_grid=time.perf_counter() - t0,
                              regrid=lambda l0, m0: self.reduce(
                                  obs.visibilities, l0=l0, m0=m0, pixel_rad=pixel)).result

    def reduce(self, vis, *, l0: float = 0.0, m0: float = 0.0,
               pixel_rad: float | None = None) -> Cells:
        """:func:`~.cells.reduce_visibilities` with this method's facet and refinement."""
        return reduce_visibilities(vis, du=self.du, l0=l0, m0=m0, pixel_rad=pixel_rad,
                                   k_min=self.k_min, params=self.params)

    # -- the fast visibility path of a pointing -------------------------------------------
    has_fast_path = True

    def fast_pointing(self, *, uvw_m, freq_hz, sigma, pixel_scale_arcsec: float,
                      image_size: int, extras: bool = False):
        """This method on a pointing's fast visibility path (:mod:`.fieldcells`).

        Parameters
        ----------
        uvw_m : ndarray, shape (nrow, 3), metres
        freq_hz : ndarray, shape (nchan,)
        sigma : ndarray, shape (nrow,) or (nrow, nchan), Jy
        pixel_scale_arcsec : float
            Pixel scale of the sky models (their pixel window is modelled).
        image_size : int
            Side of the sky models, pixels.
        extras : bool
            Fill ``ShapeResult.extra`` completely (:meth:`fit_cells`).

        Returns
        -------
        CellPath
        """
        from .fieldcells import CellPath, FieldCells

        cells = FieldCells(uvw_m, freq_hz, sigma, du=self.du, k_min=self.k_min,
                           pixel_scale_rad=pixel_scale_arcsec * ARCSEC_TO_RAD,
                           image_size=image_size, params=self.params)
        return CellPath(self, cells, extras=extras)

    # -- the fit of one facet --------------------------------------------------------------
    def fit_cells(self, cells: Cells, *, t_grid: float = 0.0, regrid=None,
                  extras: bool = True, start: np.ndarray | None = None) -> FitResult:
        """Fit one source on its reduced cells.

        Parameters
        ----------
        cells : Cells
            The source's facet (phase-rotated to its nominal position).
        t_grid : float
            Seconds spent gridding (reported in ``extra``).
        regrid : callable ``(l0, m0) -> Cells`` or None
            Re-grids rotated to new direction cosines when the fitted offset is large.
        extras : bool
            False: skip what only fills ``extra`` (the posterior when the estimator is
            ``"ml"``, whatever ``both`` says); e1, e2, errors, weight and flag are the same.
        start : ndarray, shape (6,), or None
            Start of the ML fit, as :attr:`FitResult.params` (e.g. a catalogue's flux and
            size); None: :func:`~.fit.initial_guess`.

        Returns
        -------
        FitResult
        """
        extra = {"n_cells": float(cells.n_cells), "t_grid_s": t_grid}
        flag = Flag.OK
        if cells.n_nonfinite:
            flag |= Flag.NON_FINITE
            extra["n_nonfinite"] = float(cells.n_nonfinite)
        t1 = time.perf_counter()
        if start is None or not cells.n_cells:
            start = initial_guess(cells, params=self.params) if cells.n_cells else None
        if start is None:
            res = ShapeResult.failed(flag | Flag.NO_SIGNAL, **extra)
            return FitResult(res, np.full(6, np.nan), cells)
        fit, cells = self._fit_ml(cells, start, regrid, extra)
        extra["t_ml_s"] = time.perf_counter() - t1
        flag |= self._ml_extra(fit, cells, extra)
        post = None
        if (self.options["estimator"] == "mean" or (self.options["both"] and extras)) \
                and not (flag & Flag.NO_SIGNAL):
            post = self._posterior(fit, cells, extra)
        p = fit.params
        err = np.sqrt(np.abs(np.diag(fit.cov)))
        if self.options["estimator"] == "ml":
            e, var = p[2:4], 0.5 * (fit.cov[2, 2] + fit.cov[3, 3])
            e_err = err[2:4]
        elif post is None or not post.ok:
            flag |= Flag.MEASUREMENT_FAILED
            e, var, e_err = p[2:4], np.nan, err[2:4]
        else:
            e, var = post.mean, 0.5 * np.trace(post.cov)
            e_err = np.sqrt(np.diag(post.cov))
        weight = lensfit_weight(var, self.eprior) if flag == Flag.OK else 0.0
        res = ShapeResult(e1=float(e[0]), e2=float(e[1]), e1_err=float(e_err[0]),
                          e2_err=float(e_err[1]), weight=weight, flag=int(flag),
                          extra={k: float(v) for k, v in extra.items()})
        return FitResult(res, p, cells)

    def _fit_ml(self, cells: Cells, start, regrid, extra: dict) -> tuple[MLFit, Cells]:
        """The ML fit; re-gridded at the fitted position when it is far off centre."""
        free = self.options["position"] == "marginalise"
        fit = fit_ml(cells, start, fit_position=free, params=self.params)
        if free and regrid is not None and math.hypot(fit.params[4], fit.params[5]) > \
                self.params.regrid_offset_arcsec * ARCSEC_TO_RAD:
            # move the facet to the fitted position and fit again there
            l0 = cells.l0 - fit.params[4]
            m0 = cells.m0 + fit.params[5]
            t2 = time.perf_counter()
            cells = regrid(l0, m0)
            extra["t_grid_s"] += time.perf_counter() - t2
            st = fit.params.copy()
            st[4:] = 0.0
            fit = fit_ml(cells, st, params=self.params)
            extra["regridded"] = 1.0
        return fit, cells

    def _ml_extra(self, fit: MLFit, cells: Cells, extra: dict) -> Flag:
        """Record the ML fit's diagnostics in ``extra``; the flags it earns."""
        p, prm = fit.params, self.params
        err = np.sqrt(np.abs(np.diag(fit.cov)))
        snr = p[0] / err[0] if err[0] > 0 else np.nan
        alpha_as = math.exp(p[1]) / ARCSEC_TO_RAD
        extra.update({
            "flux_jy": p[0], "flux_err_jy": err[0], "flux_snr": snr,
            "alpha_arcsec": alpha_as, "hlr_arcsec": alpha_as * EXPONENTIAL_HLR_PER_SCALE,
            "x_arcsec": (p[4] - cells.l0) / ARCSEC_TO_RAD,
            "y_arcsec": (p[5] + cells.m0) / ARCSEC_TO_RAD,
            "l_rad": cells.l0 - p[4], "m_rad": cells.m0 + p[5],
            "e1_ml": p[2], "e2_ml": p[3], "e1_ml_err": err[2], "e2_ml_err": err[3],
            "ml_iterations": float(fit.n_iter),
            "chi2_per_dof": (fit.chi2 + cells.scatter) / max(2 * cells.n_used - 6, 1),
        })
        flag = Flag.OK
        if not (np.isfinite(snr) and snr >= self.options["min_snr"]) or p[0] <= 0:
            flag |= Flag.NO_SIGNAL
        at_edge = not (prm.alpha_fit_min_arcsec * ALPHA_EDGE_LOW < alpha_as
                       < prm.alpha_fit_max_arcsec * ALPHA_EDGE_HIGH)
        if not fit.converged or math.hypot(p[2], p[3]) > prm.rail_g or at_edge:
            flag |= Flag.MEASUREMENT_FAILED
        return flag

    def _posterior(self, fit: MLFit, cells: Cells, extra: dict):
        """The posterior on the cells that carry signal; its numbers into ``extra``."""
        t3 = time.perf_counter()
        p, prm = fit.params, self.params
        sd = math.sqrt(max(fit.cov[1, 1], 0.0))
        pcells = cells.pruned(p, p[1] - prm.alpha_span_sigma * sd, prm.prune_chi2_budget)
        extra["n_cells_posterior"] = float(pcells.n_cells)
        extra["n_alias_posterior"] = float(pcells.au.size)
        post = posterior(pcells, fit, self.priors, params=prm)
        extra["t_post_s"] = time.perf_counter() - t3
        extra.update({"e1_mean": post.mean[0], "e2_mean": post.mean[1],
                      "e1_mean_err": math.sqrt(post.cov[0, 0]) if post.ok else np.nan,
                      "e2_mean_err": math.sqrt(post.cov[1, 1]) if post.ok else np.nan,
                      "e12_mean_cov": post.cov[0, 1]})
        return post
