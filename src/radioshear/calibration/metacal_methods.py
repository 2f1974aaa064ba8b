r"""lensfit, SuperCALS' HSM and DeepShape calibrated on the metacalibration product.

Issue 15, item 2.  Each estimator measures the five metacal images of one galaxy
(:meth:`radioshear.imaging.metacal.UniformCells.metacal_images`: the cells sheared by
``0, ±γ e₁, ±γ e₂`` and observed through the round ``T′`` with the fixnoise term) with one
**fixed** functional, ``e`` from ``noshear`` and ``R_ij = (e_i(+γ_j) − e_i(−γ_j)) / 2γ``;
the shear of a field is ``⟨R⟩⁻¹⟨e⟩`` (:mod:`radioshear.shear.estimators`, *Responses*).

:class:`LensfitOnProduct`
    lensfit's exponential model and Levenberg-Marquardt fit
    (:meth:`radioshear.methods.lensfit.LensFit.fit_cells`, its ML ellipticity) on the uv
    cells of each metacal image: the DFT of its central :data:`LENSFIT_STAMP`² pixels, on
    the stamp's cell lattice (``Δu = 1/(s θ)``), the half plane of the disk where ``T′ > 0``.
    The model is the exponential times ``T′(k)`` (lensfit's per-cell factor ``pw``, no
    pixel window: the product's cells are the sky's transform) and the weight of a cell is
    ``(n/s)² / v(k)``, with ``v = 1/W(k) + 1/W(R⁻¹k)`` the exact per-cell noise law of the
    ``noshear`` image's data and fixnoise cells before the taper -- the same weights for
    all five images.  The taper is *not* divided out of the weights: the noise of a
    metacal image's cells is ``T′² v`` only inside the disk's core, the stamp's DFT leaks
    the noise of the inner cells into the outer ones, and ``1/(T′² v)`` would weight cells
    where ``T′`` is 1e-12 by the leaked noise.  With ``T′`` in the model and not in the
    weight, the fit is an ML fit whose weight function is the round ``T′²``: a fixed
    functional, whose response metacalibration measures.
    Why not the sheared *cells* (data at ``S⁻¹k``, weights ``W``)?  ``T′`` then cancels
    from χ², and a forward-model fit of sheared coverage just composes the shear (issue
    15, "What is already known"): ``e(γ) = e ⊕ γ``, R the Jacobian of the shear addition,
    no calibration.
:class:`SuperCALSOnProduct`
    SuperCALS' HSM settings (those of :func:`radioshear.methods.moments.hsm_shape`:
    ``EstimateShear`` REGAUSS, 48² stamp, the PSF given, ``sky_var``) on each metacal image,
    with the metacal PSF ``FT⁻¹[T′]`` as its PSF; the estimate is REGAUSS' corrected
    distortion χ (:meth:`SuperCALSOnProduct.measure`), its response ``∂χ/∂γ``.
    :mod:`radioshear.calibration.metacal` uses ``FindAdaptiveMom`` (observed moments, no
    PSF correction): a different estimator.
    SuperCALS' own calibration (injections of Gaussians, the population m, c) is replaced by
    the response.
:class:`DeepShapeOnProduct`
    The shipped DeepShape model (:class:`radioshear.methods.deepshape.DeepShape`) on the
    five full-size (N²) metacal images as dirty images (Jy/beam: divided by the metacal
    PSF's peak), the metacal PSF (peak 1, on its 2N grid) as the PSF and the images' exact
    noise RMS.  Its domain is the 8 h track's dirty PSF; the product's PSF has no
    sidelobes, so every result carries ``OUTSIDE_DOMAIN``: the bit is recorded
    (``outside_domain``) and removed, the value kept, so that the response is measured.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..constants import ARCSEC_TO_RAD
from ..errors import ConfigError, DataError, Flag
from ..imaging.metacal import METACAL_SHEARS, MetacalParams, UniformCells, rotate_cells

__all__ = ["MC_METHODS", "LENSFIT_PRODUCT", "LENSFIT_STAMP", "SUPERCALS_STAMP",
           "ProductShape", "response_shape", "LensfitOnProduct", "SuperCALSOnProduct",
           "DeepShapeOnProduct", "make_estimator"]

#: The methods calibrated here.
MC_METHODS = ("lensfit", "supercals", "deepshape")
#: Side of the stamp whose DFT gives lensfit's cells, pixels (the product's default
#: stamp: 9.2″ holds the galaxies convolved with ``T′``; 4× fewer cells than the 128 grid).
LENSFIT_STAMP = 64
#: The product lensfit is measured on: the Gaussian taper with ``T(K) = 1e-3`` (PSF σ 0.34″)
#: -- chosen on the validation seed over 1e-12 (the default, σ 0.68″: too little resolution
#: left for a deconvolving fit), 1e-5, 1e-2 and the compact taper (docs/calibration.md).
#: SuperCALS and DeepShape use the default product.
LENSFIT_PRODUCT = MetacalParams(edge=1e-3)
#: SuperCALS' measured stamp, pixels (:class:`radioshear.methods.supercals.SuperCALS`).
SUPERCALS_STAMP = 48


@dataclasses.dataclass(frozen=True)
class ProductShape:
    """One galaxy image measured on its five metacal images.

    Attributes
    ----------
    e : ndarray, shape (2,)
        Ellipticity (reduced shear g, :mod:`radioshear.conventions`) of ``noshear``.
    R : ndarray, shape (2, 2)
        ``R[i, j] = ∂e_i/∂γ_j``.
    flag : int
        :class:`~radioshear.errors.Flag` bits (OR over the five images); e, R NaN if set.
    extra : dict of str -> float
        Diagnostics of the ``noshear`` measurement (e.g. ``outside_domain``: 1 when the
        method flagged its input outside its validated domain).
    """

    e: np.ndarray
    R: np.ndarray
    flag: int
    extra: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def failed(cls, flag: int, **extra) -> ProductShape:
        return cls(np.full(2, np.nan), np.full((2, 2), np.nan), int(flag), dict(extra))


def response_shape(shapes: dict, flags: dict, *, gamma: float, extra=None) -> ProductShape:
    """:class:`ProductShape` from the five images' ellipticities.

    Parameters
    ----------
    shapes : dict of str -> array_like, shape (2,)
        ``e`` of each image of :data:`~radioshear.imaging.metacal.METACAL_SHEARS`.
    flags : dict of str -> int
        Flag of each image.
    gamma : float
        The metacal shear.
    extra : dict, optional
    """
    flag = 0
    for name in METACAL_SHEARS:
        flag |= int(flags[name])
    if flag:
        return ProductShape.failed(flag, **(extra or {}))
    e = np.asarray(shapes["noshear"], float)
    r = np.empty((2, 2))
    for j, (p, m) in enumerate((("1p", "1m"), ("2p", "2m"))):
        r[:, j] = (np.asarray(shapes[p], float) - np.asarray(shapes[m], float)) / (2 * gamma)
    return ProductShape(e, r, 0, dict(extra or {}))


def _crop(image: np.ndarray, size: int) -> np.ndarray:
    n = image.shape[0]
    if size > n:
        raise DataError(f"a {n}² image cannot be cut to {size}²")
    c, h = n // 2, size // 2
    return image[c - h:c + h, c - h:c + h]


class LensfitOnProduct:
    """lensfit's ML exponential fit on the uv cells of metacal images (module docstring).

    Parameters
    ----------
    product : UniformCells
    pixel_scale_arcsec : float
    stamp : int
        Side of the central stamp whose DFT is fitted (even, at most the images' side).
    method : LensFit, optional
        The fitter (default ``LensFit()``: ML estimator, free position).

    Attributes
    ----------
    n_cells : int
        Half-plane cells fitted.
    """

    def __init__(self, product: UniformCells, *, pixel_scale_arcsec: float,
                 stamp: int = LENSFIT_STAMP, method=None):
        from ..methods.lensfit import LensFit

        if not isinstance(stamp, int) or stamp < 16 or stamp % 2 or stamp > product.n:
            raise ConfigError("lensfit_stamp", stamp, f"an even integer in [16, {product.n}]")
        self.method = LensFit() if method is None else method
        self.stamp, self.gamma = stamp, product.params.gamma
        n, s = product.n, stamp
        f = np.fft.fftfreq(s) * s
        ky, kx = np.meshgrid(f, f, indexing="ij")  # stamp-lattice indices, [iky, ikx]
        fine_x, fine_y = kx * (n // s), ky * (n // s)
        tprime = product.taper_metacal(np.hypot(fine_x, fine_y))
        var = product.variance + (rotate_cells(product.variance)
                                  if product.params.fixnoise else 0.0)
        v = var[fine_y.astype(int) % n, fine_x.astype(int) % n]
        half = (ky > 0) | ((ky == 0) & (kx <= 0))  # u = -kx >= 0 on the row v = 0
        self._sel = half & (tprime > 0) & (v > 0)
        du = 1.0 / (s * pixel_scale_arcsec * ARCSEC_TO_RAD)  # wavelengths
        sel = self._sel
        c = np.ascontiguousarray
        self._u, self._v = c(-kx[sel] * du), c(ky[sel] * du)
        self._w = c((n / s) ** 2 / v[sel])
        self._pw = c(tprime[sel])
        self._du = du
        self.n_cells = int(sel.sum())

    def cells(self, image: np.ndarray):
        """lensfit :class:`~radioshear.methods.lensfit.Cells` of one metacal image.

        Parameters
        ----------
        image : ndarray, shape (m, m), float64, Jy/pixel
            Phase centre at ``[m//2, m//2]``, ``m ≥ stamp``.
        """
        from ..methods.lensfit import Cells

        data = np.fft.fft2(np.fft.ifftshift(_crop(image, self.stamp)))[self._sel]
        z = np.zeros(self.n_cells)
        return Cells(u=self._u, v=self._v, cuu=z, cuv=z, cvv=z, w=self._w,
                     data=np.ascontiguousarray(data), pw=self._pw, du=self._du,
                     aptr=np.zeros(self.n_cells + 1, np.int64), au=np.zeros(0),
                     av=np.zeros(0), apw=np.zeros(0), scatter=0.0, l0=0.0, m0=0.0,
                     n_used=self.n_cells, n_flagged=0, n_nonfinite=0)

    def fit(self, image: np.ndarray):
        """The ML fit of one image: ``ShapeResult`` (``e1, e2``, lensfit's flag, ``extra``
        with ``flux_jy``, ``alpha_arcsec``, ``hlr_arcsec``...)."""
        return self.method.fit_cells(self.cells(image), extras=False).result

    def shape(self, images: dict) -> ProductShape:
        """:class:`ProductShape` of the five metacal images (dict of name -> image).

        lensfit's own flags (``|g|`` on the rail, the fit's size at the edge of its range,
        flux SNR below 5) do not flag the galaxy: they select on the measured shape of
        each sheared image, a selection whose response the metacal R does not hold (on
        the validation seed they removed 8 % of the images, the most elliptical ones).
        Metacal needs a fixed functional: the fitted (clipped) values are it.  Only a fit
        without a value (no start, non-finite) flags; ``extra["lensfit_flag"]`` keeps the
        OR of lensfit's flags.
        """
        res = {k: self.fit(images[k]) for k in METACAL_SHEARS}
        ns = res["noshear"].extra
        lf_flag = 0
        for r in res.values():
            lf_flag |= int(r.flag)
        extra = {"size_arcsec": ns.get("hlr_arcsec", math.nan),
                 "flux_jy": ns.get("flux_jy", math.nan), "lensfit_flag": float(lf_flag)}
        flags = {k: 0 if math.isfinite(r.e1) and math.isfinite(r.e2)
                 else int(Flag.MEASUREMENT_FAILED) for k, r in res.items()}
        return response_shape({k: (r.e1, r.e2) for k, r in res.items()}, flags,
                              gamma=self.gamma, extra=extra)


class SuperCALSOnProduct:
    """SuperCALS' HSM (REGAUSS with the PSF) on metacal images (module docstring).

    Parameters
    ----------
    product : UniformCells
    pixel_scale_arcsec : float
    estimator : {"REGAUSS", "KSB"}
        SuperCALS' ``estimator`` (its default REGAUSS).
    stamp : int
        SuperCALS' measured stamp.
    """

    def __init__(self, product: UniformCells, *, pixel_scale_arcsec: float,
                 estimator: str = "REGAUSS", stamp: int = SUPERCALS_STAMP):
        if estimator not in ("REGAUSS", "KSB"):
            raise ConfigError("supercals.estimator", estimator, "REGAUSS or KSB")
        if not isinstance(stamp, int) or stamp < 16 or stamp % 2 or stamp > product.n:
            raise ConfigError("supercals.stamp", stamp, f"an even integer in [16, {product.n}]")
        self.estimator, self.stamp, self.scale = estimator, stamp, float(pixel_scale_arcsec)
        self.gamma = product.params.gamma
        self.psf = _crop(product.psf(metacal=True), stamp).copy()
        self.sky_var = product.noise_variance(metacal=True)

    def measure(self, image: np.ndarray):
        """``(e1, e2, sigma_arcsec)`` of one image, or None when HSM fails.

        REGAUSS: the corrected *distortion* χ (HSM's ``corrected_e1, e2``), not converted
        to g -- the conversion fails for ``|χ| ≥ 1``, which noise reaches for the most
        elliptical galaxies, and a failure selects on the sheared image's shape (on the
        validation seed 6.5 % of the images, intrinsic |g| 0.58 against 0.30).  The
        response is then ``∂χ/∂γ`` (≈ 2): ``⟨R⟩⁻¹⟨χ⟩`` estimates γ all the same.  KSB: its
        shear estimate ``corrected_g1, g2``.
        """
        import galsim

        gi = galsim.Image(np.ascontiguousarray(_crop(image, self.stamp)), scale=self.scale)
        pi = galsim.Image(self.psf, scale=self.scale)
        try:
            r = galsim.hsm.EstimateShear(gi, pi, shear_est=self.estimator,
                                         sky_var=float(self.sky_var), strict=True)
        except galsim.GalSimError:  # HSM did not converge: a flagged image
            return None
        if self.estimator == "KSB":
            e1, e2 = r.corrected_g1, r.corrected_g2
        else:
            e1, e2 = r.corrected_e1, r.corrected_e2
        if not (math.isfinite(e1) and math.isfinite(e2)):
            return None
        return float(e1), float(e2), float(r.moments_sigma * self.scale)

    def shape(self, images: dict) -> ProductShape:
        """:class:`ProductShape` of the five metacal images."""
        got = {k: self.measure(images[k]) for k in METACAL_SHEARS}
        flags = {k: 0 if v is not None else int(Flag.MEASUREMENT_FAILED)
                 for k, v in got.items()}
        shapes = {k: (v[:2] if v is not None else (math.nan, math.nan)) for k, v in got.items()}
        sig = got["noshear"][2] if got["noshear"] is not None else math.nan
        return response_shape(shapes, flags, gamma=self.gamma, extra={"size_arcsec": sig})


class DeepShapeOnProduct:
    """The shipped DeepShape model on full-size metacal images (module docstring).

    Parameters
    ----------
    product : UniformCells
        Its ``params.stamp`` must be the grid (``n``): DeepShape reads N² images.
    pixel_scale_arcsec : float
    method : DeepShape, optional
        Default ``DeepShape(rotations=1)`` (the four-rotation average costs 4×).
    ra_rad, dec_rad : float
        The pointing (recorded in the observations).
    """

    def __init__(self, product: UniformCells, *, pixel_scale_arcsec: float, method=None,
                 ra_rad: float = 0.0, dec_rad: float = 0.0):
        from ..methods.deepshape import DeepShape

        if product.params.stamp != product.n:
            raise ConfigError("metacal.stamp", product.params.stamp,
                              f"the grid size {product.n} for DeepShape (N² images)")
        self.method = DeepShape(rotations=1) if method is None else method
        self.gamma, self.scale = product.params.gamma, float(pixel_scale_arcsec)
        self.ra_rad, self.dec_rad = float(ra_rad), float(dec_rad)
        n = product.n
        psf = product.psf(metacal=True)  # n × n, centre [n/2, n/2], sum 1
        self.peak = float(psf.max())
        big = np.zeros((2 * n, 2 * n))
        big[n // 2:n // 2 + n, n // 2:n // 2 + n] = psf / self.peak  # centre at [n, n]
        self.psf = big
        self.noise_rms = math.sqrt(product.noise_variance(metacal=True)) / self.peak

    def observation(self, image: np.ndarray, source_id: int = 0):
        """The :class:`~radioshear.observation.Observation` DeepShape reads of one image."""
        from ..observation import Observation

        return Observation(source_id=source_id, dirty=image / self.peak, psf=self.psf,
                           pixel_scale_arcsec=self.scale, ra_rad=self.ra_rad,
                           dec_rad=self.dec_rad, noise_rms=self.noise_rms)

    def shapes(self, batch: list) -> list[ProductShape]:
        """:class:`ProductShape` of each galaxy image of ``batch`` (a list of dicts of the
        five metacal images), measured in one :meth:`DeepShape.measure_many` call."""
        names = list(METACAL_SHEARS)
        obs = [self.observation(imgs[k], i * len(names) + j)
               for i, imgs in enumerate(batch) for j, k in enumerate(names)]
        res = self.method.measure_many(obs)
        out = []
        for i in range(len(batch)):
            part = dict(zip(names, res[i * len(names):(i + 1) * len(names)], strict=True))
            outside = float(any(r.flag & Flag.OUTSIDE_DOMAIN for r in part.values()))
            flags = {k: int(r.flag) & ~int(Flag.OUTSIDE_DOMAIN) for k, r in part.items()}
            out.append(response_shape({k: (r.e1, r.e2) for k, r in part.items()}, flags,
                                      gamma=self.gamma, extra={"outside_domain": outside}))
        return out

    def shape(self, images: dict) -> ProductShape:
        """:class:`ProductShape` of one galaxy image's five metacal images."""
        return self.shapes([images])[0]


def make_estimator(name: str, product: UniformCells, *, pixel_scale_arcsec: float,
                   ra_rad: float = 0.0, dec_rad: float = 0.0, options: dict | None = None):
    """The estimator ``name`` (:data:`MC_METHODS`) on ``product``.

    ``options``: keyword arguments of its class (e.g. ``{"estimator": "KSB"}`` for
    SuperCALS, ``{"stamp": 128}`` for lensfit, ``{"method": DeepShape(...)}``).
    """
    opts = dict(options or {})
    if name == "lensfit":
        return LensfitOnProduct(product, pixel_scale_arcsec=pixel_scale_arcsec, **opts)
    if name == "supercals":
        return SuperCALSOnProduct(product, pixel_scale_arcsec=pixel_scale_arcsec, **opts)
    if name == "deepshape":
        return DeepShapeOnProduct(product, pixel_scale_arcsec=pixel_scale_arcsec,
                                  ra_rad=ra_rad, dec_rad=dec_rad, **opts)
    raise ConfigError("method", name, f"one of {MC_METHODS}")
