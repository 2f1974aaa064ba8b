r"""``supercals``: SuperCALS (Harrison et al.), MS-CLEAN + HSM + two-level calibration.

Source level (section 3.1.1 of the reference, following the SuperCALS code)
    1. MS-CLEAN the dirty image with the source's PSF (scales [0, 2, 4] px); fit the clean
       beam; restored image = model ⊛ beam + residual.
    2. ``ε_est``: HSM (REGAUSS) shape of the restored image with the clean beam as PSF,
       and the source's flux (sum of the CLEAN model) and intrinsic size (HSM's adaptive
       σ with the beam's removed in quadrature).
    3. Inject model galaxies of that flux and size with ellipticities on the grid
       ``ε_α ∈ {0, ±0.1375, ±0.275, ±0.4125, ±0.55}`` (81 pairs) into the source's
       residual image, imaged as the restored image is (model ⊛ clean beam + residual,
       SuperCALS' injection), and measure them the same way (HSM with the beam).
    4. Fit the bias ``b_α(ε_inp) = ε_obs,α − ε_inp,α`` per component as a second-order
       2-D polynomial in (ε1, ε2) and correct ``ε̂ = ε_est − b(ε_est)``.
    A source where fewer than ``min_good_fraction`` of the injections were measured is
    flagged ``CALIBRATION_UNTRUSTED``.

Population level
    The source-calibrated shapes still carry a linear bias; ``ε = (ε̂ − c_α)/(1 + m_α)`` with
    ``m, c`` fitted on a separate simulated calibration set
    (:func:`fit_population_calibration`), stored as a small versioned JSON file with the
    command that made it.  The shipped file is ``methods/data/supercals_population.json``.

Domain
    The population calibration holds for data like its calibration set: its
    ``dataset_config`` gives the :attr:`SuperCALS.domain` (:func:`calibration_domain`):
    image size and pixel scale, the population's declination range, the flux range
    (the source's measured CLEAN flux must lie within a factor 2 of
    ``[flux_min_ujy, flux_max_ujy]``: measured/true flux is 0.80-1.01 on the reference
    Table 1 set), and the PSF statistics of its telescope and imaging (a ``psf_reference``
    key in the file, or the reference shipped with DeepShape when the configurations
    agree, :func:`radioshear.methods.domain.shipped_psf_reference`).  A result outside it
    is flagged ``OUTSIDE_DOMAIN``, its values kept.  Without a population calibration
    (``population="none"``) nothing is trained and nothing is checked.

Model galaxies are elliptical Gaussians (as in SuperCALS), sheared with reduced shear g
(radioshear's ε, :mod:`radioshear.conventions`), convolved analytically with the beam.
"""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path

import numpy as np

from ..conventions import shear_matrix
from ..deconvolution import MSClean, MSCleanConfig
from ..errors import ConfigError, Flag
from .base import ShapeMethod, ShapeResult
from .domain import Domain, PSFReference, shipped_psf_reference
from .moments import SHAPE_NOISE, _stamp, hsm_shape
from .registry import register

__all__ = ["SuperCALS", "INJECTION_GRID", "fit_population_calibration",
           "DEFAULT_CALIBRATION", "calibration_domain"]

#: The reference's injection grid per component.
INJECTION_GRID = (0.0, 0.1375, -0.1375, 0.275, -0.275, 0.4125, -0.4125, 0.55, -0.55)
#: The population calibration shipped with radioshear ("default").
DEFAULT_CALIBRATION = "supercals_population.json"


def _design(e1, e2):
    e1, e2 = np.asarray(e1, float), np.asarray(e2, float)
    return np.stack([np.ones_like(e1), e1, e2, e1 * e1, e2 * e2, e1 * e2], axis=-1)


def gaussian_restored(flux, cov_gal, beam, n, g1, g2):
    """Elliptical Gaussian galaxy (flux Jy, covariance ``cov_gal`` px², then sheared by g:
    ``S C Sᵀ`` with :func:`radioshear.conventions.shear_matrix`) convolved with the clean
    beam, in Jy/beam on an n×n stamp centred at [n//2, n//2]."""
    s = shear_matrix(g1, g2)
    cg = s @ cov_gal @ s.T
    c, sn = math.cos(beam.theta), math.sin(beam.theta)
    r = np.array([[c, -sn], [sn, c]])
    cb = r @ np.diag([beam.sigma_major**2, beam.sigma_minor**2]) @ r.T
    ct = cg + cb
    inv = np.linalg.inv(ct)
    y, x = np.mgrid[0:n, 0:n] - n // 2
    q = inv[0, 0] * x * x + 2 * inv[0, 1] * x * y + inv[1, 1] * y * y
    return flux * math.sqrt(np.linalg.det(cb) / np.linalg.det(ct)) * np.exp(-0.5 * q)


def load_calibration(spec) -> dict | None:
    """``None``/``"none"``: no population calibration; ``"default"``: the shipped file;
    otherwise a path to a JSON file with ``m`` and ``c`` (two components each)."""
    if spec is None or spec == "none":
        return None
    if spec == "default":
        text = resources.files("radioshear.methods").joinpath("data", DEFAULT_CALIBRATION)
        if not text.is_file():
            return None
        data = json.loads(text.read_text("utf-8"))
    else:
        path = Path(spec)
        if not path.is_file():
            raise ConfigError("supercals.population", str(spec),
                              "'default', 'none' or an existing calibration JSON file")
        try:
            data = json.loads(path.read_text("utf-8"))
        except ValueError as exc:
            raise ConfigError("supercals.population", str(spec), f"valid JSON ({exc})") \
                from None
    for key in ("m", "c"):
        v = data.get(key)
        if not (isinstance(v, list) and len(v) == 2 and all(math.isfinite(x) for x in v)):
            raise ConfigError(f"supercals.population[{key}]", v, "two finite numbers")
    return data


#: Measured fluxes within this factor of the calibration population's range are inside
#: the domain.
FLUX_MARGIN = 2.0


def calibration_domain(calibration: dict | None, spec=None) -> Domain:
    """The :class:`~radioshear.methods.domain.Domain` of a population calibration (module
    docstring, *Domain*); ``spec`` names it in the description."""
    if calibration is None:
        return Domain(trained=False, description="no population calibration: the "
                      "source-level calibration alone, nothing trained")
    cfg = calibration.get("dataset_config")
    if not isinstance(cfg, dict):
        return Domain(trained=True, description=f"unknown: population calibration {spec} "
                      "records no dataset_config")
    img, pop = cfg.get("imaging") or {}, cfg.get("population") or {}
    psf = calibration.get("psf_reference")
    psf = PSFReference.from_dict(psf) if isinstance(psf, dict) else shipped_psf_reference(cfg)
    dec = (pop.get("dec_min_deg"), pop.get("dec_max_deg"))
    flux = (pop.get("flux_min_ujy"), pop.get("flux_max_ujy"))
    return Domain(
        trained=True, description=f"population calibration {spec}: its calibration set "
        f"(seed {calibration.get('dataset_seed')}, {calibration.get('n')} sources)",
        image_size=img.get("image_size"), pixel_scale_arcsec=img.get("pixel_scale_arcsec"),
        declination_deg=None if None in dec else tuple(float(d) for d in dec),
        psf=psf,
        flux_jy=None if None in flux else (float(flux[0]) * 1e-6 / FLUX_MARGIN,
                                           float(flux[1]) * 1e-6 * FLUX_MARGIN))


@register("supercals")
class SuperCALS(ShapeMethod):
    """SuperCALS shape measurement (see module docstring).

    Parameters
    ----------
    clean : MSCleanConfig, optional
    estimator : {"REGAUSS", "KSB"}
    stamp : int
        Side of the measured stamp, pixels.
    min_good_fraction : float
        Fewer measured injections than this fraction flags the source.
    population : str or None
        Population calibration: ``"default"`` (shipped), ``"none"`` or a JSON path.
    """

    def __init__(self, *, clean: MSCleanConfig | None = None, estimator: str = "REGAUSS",
                 stamp: int = 48, min_good_fraction: float = 0.8,
                 population: str | None = "default", grid=INJECTION_GRID):
        if estimator not in ("REGAUSS", "KSB"):
            raise ConfigError("supercals.estimator", estimator, "REGAUSS or KSB")
        if not 0 < min_good_fraction <= 1:
            raise ConfigError("supercals.min_good_fraction", min_good_fraction, "in (0, 1]")
        self.clean_config = MSCleanConfig() if clean is None else clean
        self.calibration = load_calibration(population)
        g1, g2 = np.meshgrid(np.asarray(grid, float), np.asarray(grid, float), indexing="ij")
        self.grid = np.stack([g1.ravel(), g2.ravel()], axis=1)
        if not np.all(np.hypot(self.grid[:, 0], self.grid[:, 1]) < 1):
            raise ConfigError("supercals.grid", grid, "values whose pairs all have |g| < 1")
        self.options = {"estimator": estimator, "stamp": stamp,
                        "min_good_fraction": min_good_fraction, "population": population,
                        "n_injections": len(self.grid), "clean": repr(self.clean_config)}
        if self.calibration is not None:
            self.options["population_m"] = list(self.calibration["m"])
            self.options["population_c"] = list(self.calibration["c"])
        self.domain = calibration_domain(self.calibration, population)

    def source_level(self, obs) -> dict:
        """Steps 1-4 of the source-level calibration; returns a dict of diagnostics.

        Raises galsim.GalSimError if HSM fails on the source itself.
        """
        est, size = self.options["estimator"], self.options["stamp"]
        pix = obs.pixel_scale_arcsec
        n = min(size, obs.image_size)
        clean = MSClean(obs.psf, self.clean_config)(obs.dirty, obs.noise_rms)
        beam = clean.beam
        beam_img = beam.image(n)
        restored = _stamp(clean.restored, n)
        e1, e2, err, sigma_obs = hsm_shape(restored, beam_img, pixel_scale=pix,
                                           estimator=est, sky_var=obs.noise_rms**2)
        flux = float(clean.model.sum())
        s_obs = sigma_obs / pix
        s_beam2 = beam.sigma_major * beam.sigma_minor
        s_gal2 = max(s_obs * s_obs - s_beam2, 0.25)
        residual = _stamp(clean.residual, n)
        obs_e = np.full(self.grid.shape, np.nan)
        for k, (g1, g2) in enumerate(self.grid):
            img = gaussian_restored(flux, np.eye(2) * s_gal2, beam, n, g1, g2) + residual
            try:
                o1, o2, _, _ = hsm_shape(img, beam_img, pixel_scale=pix, estimator=est,
                                         sky_var=obs.noise_rms**2)
            except Exception:  # noqa: BLE001 - an unmeasured injection is just dropped
                continue
            obs_e[k] = (o1, o2)
        good = np.all(np.isfinite(obs_e), axis=1)
        out = {"e_est": (e1, e2), "err": err, "flux_jy": flux, "size_px": math.sqrt(s_gal2),
               "n_good": int(good.sum()), "n_iter": clean.n_iter}
        if good.sum() >= 6:
            a = _design(self.grid[good, 0], self.grid[good, 1])
            bias = obs_e[good] - self.grid[good]
            coef, *_ = np.linalg.lstsq(a, bias, rcond=None)
            b = _design(e1, e2) @ coef
            out["e_src"] = (e1 - b[0], e2 - b[1])
            out["coef"] = coef
        return out

    def _domain_problem(self, obs, res: ShapeResult) -> str | None:
        """The calibration's domain, with the source's measured CLEAN flux."""
        flux = res.extra.get("flux_jy")
        return self.domain.problem(obs, flux_jy=None if flux is None else float(flux))

    def _measure(self, obs) -> ShapeResult:
        import galsim

        try:
            sl = self.source_level(obs)
        except galsim.GalSimError:
            return ShapeResult.failed(Flag.MEASUREMENT_FAILED)
        extra = {"e1_est": sl["e_est"][0], "e2_est": sl["e_est"][1], "flux_jy": sl["flux_jy"],
                 "size_px": sl["size_px"], "n_good": float(sl["n_good"]),
                 "clean_iter": float(sl["n_iter"])}
        flag = Flag.OK
        if "e_src" not in sl:
            return ShapeResult.failed(Flag.CALIBRATION_UNTRUSTED, **extra)
        if sl["n_good"] < self.options["min_good_fraction"] * len(self.grid):
            flag |= Flag.CALIBRATION_UNTRUSTED
        e1, e2 = sl["e_src"]
        extra["e1_src"], extra["e2_src"] = e1, e2
        if self.calibration is not None:
            m, c = self.calibration["m"], self.calibration["c"]
            e1, e2 = (e1 - c[0]) / (1 + m[0]), (e2 - c[1]) / (1 + m[1])
        err = sl["err"]
        w = 0.0 if flag else 1.0 / (SHAPE_NOISE**2 + (err if math.isfinite(err) else 0) ** 2)
        return ShapeResult(e1=float(e1), e2=float(e2), e1_err=err, e2_err=err, weight=w,
                           flag=int(flag), extra=extra)


def fit_population_calibration(g_true: np.ndarray, e_src: np.ndarray) -> dict:
    """Linear residual bias ``e_src − g_true = m g_true + c`` per component.

    Parameters
    ----------
    g_true, e_src : ndarray, shape (n, 2)
        True and source-calibrated ellipticities of resolved calibration sources.
    """
    from ..metrics import linear_bias

    m, m_err, c, c_err = [], [], [], []
    for a in range(2):
        fit = linear_bias(g_true[:, a], e_src[:, a])
        m.append(fit["m"])
        m_err.append(fit["m_err"])
        c.append(fit["c"])
        c_err.append(fit["c_err"])
    return {"m": m, "m_err": m_err, "c": c, "c_err": c_err, "n": int(len(g_true))}
