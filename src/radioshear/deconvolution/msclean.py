r"""Multi-scale CLEAN (Cornwell 2008) of a dirty image with its PSF.

Algorithm
---------
Scale functions Φ_s are tapered paraboloids ``1 - (r/a_s)²`` (r < a_s), normalised to unit
sum (``a = 0``: a delta), so a component's amplitude is its flux.  With the PSF P on a
2N×2N lag grid:

* **major cycle**: exact residual ``R = D - P ⊛ M`` (:class:`~radioshear.imaging.PSFConvolver`,
  the same operation the visibilities would give), smoothed residuals ``R_s = Φ_s ⊛ R`` and,
  once per PSF, the cross kernels ``B_{s s'} = Φ_s ⊛ Φ_{s'} ⊛ P``;
* **minor cycle** (numba): pick the scale and pixel maximising ``|R_s| (1 - β s/s_max)``
  inside the clean window, add ``a = gain R_s(p) / B_ss(0)`` times Φ_s at p, and subtract
  ``a B_{s s*}(x - p)`` from every R_s; stop at ``threshold`` or once the peak has fallen
  by the major-cycle factor ``mgain``.

The clean beam is an elliptical Gaussian fitted (least squares) to the PSF main lobe;
the restored image is ``M ⊛ beam + R`` in Jy/beam.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import scipy.fft
from scipy.signal import fftconvolve

from ..imaging import PSFConvolver

__all__ = ["MSCleanConfig", "CleanResult", "CleanBeam", "msclean", "fit_clean_beam",
           "scale_kernel"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class MSCleanConfig:
    """MS-CLEAN parameters.

    Attributes
    ----------
    scales : tuple of float
        Scale radii a_s in pixels; 0 is a delta (the reference used [0, 2, 4]).
    gain : float
        Loop gain of each minor iteration.
    mgain : float
        A major cycle ends when the peak residual has fallen by this fraction.
    threshold_sigma : float
        Stop cleaning at this many noise RMS (Jy/beam).
    max_iter : int
        Total minor iterations, all major cycles together.
    max_major : int
    scale_bias : float
        Cornwell's β: small scales are favoured by ``1 - β s / s_max``.
    window : int
        Components are placed within ``window // 2`` pixels of the centre (a box of
        ``window + 1`` pixels, symmetric about the phase centre).
    """

    scales: tuple = (0.0, 2.0, 4.0)
    gain: float = 0.1
    mgain: float = 0.8
    threshold_sigma: float = 1.5
    max_iter: int = 2000
    max_major: int = 8
    scale_bias: float = 0.6
    window: int = 48

    def __post_init__(self):
        from ..errors import ConfigError

        if not self.scales or any(s < 0 for s in self.scales):
            raise ConfigError("msclean.scales", self.scales, "non-negative pixel radii")
        for name, lo, hi in (("gain", 0, 1), ("mgain", 0, 1), ("scale_bias", 0, 1)):
            v = getattr(self, name)
            if not lo < v <= hi:
                raise ConfigError(f"msclean.{name}", v, f"in ({lo}, {hi}]")
        if self.threshold_sigma < 0:
            raise ConfigError("msclean.threshold_sigma", self.threshold_sigma, ">= 0")
        if self.window < 4:
            raise ConfigError("msclean.window", self.window, ">= 4 pixels")


@dataclasses.dataclass(frozen=True)
class CleanBeam:
    """Elliptical Gaussian restoring beam: σ along its major/minor axes (pixels) and the
    major axis' angle θ from +x towards +y (radians)."""

    sigma_major: float
    sigma_minor: float
    theta: float

    def image(self, n: int) -> np.ndarray:
        """The beam on an n×n grid, peak 1 at [n//2, n//2]."""
        y, x = np.mgrid[0:n, 0:n] - n // 2
        c, s = np.cos(self.theta), np.sin(self.theta)
        xr, yr = c * x + s * y, -s * x + c * y
        return np.exp(-0.5 * ((xr / self.sigma_major) ** 2 + (yr / self.sigma_minor) ** 2))

    @property
    def area_pix(self) -> float:
        """∫ beam = 2π σ_maj σ_min (pixels²): converts Jy/beam to Jy/pixel."""
        return 2 * np.pi * self.sigma_major * self.sigma_minor


@dataclasses.dataclass(frozen=True, eq=False)
class CleanResult:
    """model (Jy/pixel), residual and restored (Jy/beam), all N×N; the beam; counts."""

    model: np.ndarray
    residual: np.ndarray
    restored: np.ndarray
    beam: CleanBeam
    n_iter: int
    n_major: int


def scale_kernel(a: float) -> np.ndarray:
    """Unit-sum tapered paraboloid of radius ``a`` pixels (a delta for a < 1)."""
    if a < 1:
        return np.ones((1, 1))
    r = int(np.ceil(a))
    y, x = np.mgrid[-r:r + 1, -r:r + 1]
    k = np.clip(1.0 - (x * x + y * y) / (a * a), 0.0, None)
    return k / k.sum()


def fit_clean_beam(psf2: np.ndarray, *, floor: float = 0.35) -> CleanBeam:
    """Least-squares elliptical Gaussian (peak 1) fit to the PSF main lobe above ``floor``.

    ``psf2`` is peaked at its centre pixel; the main lobe is the connected region around
    the peak above ``floor``.
    """
    from scipy import ndimage, optimize

    n = psf2.shape[0]
    c = n // 2
    h = 16
    cut = psf2[c - h:c + h + 1, c - h:c + h + 1]
    labels, _ = ndimage.label(cut > floor)
    lobe = labels == labels[h, h]
    y, x = np.nonzero(lobe)
    y, x, v = y - h, x - h, cut[lobe]
    # initial guess from second moments
    m_xx, m_yy, m_xy = (np.sum(v * x * x), np.sum(v * y * y), np.sum(v * x * y))
    m_xx, m_yy, m_xy = m_xx / v.sum(), m_yy / v.sum(), m_xy / v.sum()
    theta0 = 0.5 * np.arctan2(2 * m_xy, m_xx - m_yy)
    s0 = max(np.sqrt(max(m_xx + m_yy, 0.5)), 0.7)

    def resid(p):
        smaj, smin, th = p
        cc, ss = np.cos(th), np.sin(th)
        xr, yr = cc * x + ss * y, -ss * x + cc * y
        return np.exp(-0.5 * ((xr / smaj) ** 2 + (yr / smin) ** 2)) - v

    sol = optimize.least_squares(resid, [s0, s0, theta0], bounds=([0.3, 0.3, -np.pi],
                                                                  [50, 50, np.pi]))
    smaj, smin, th = sol.x
    if smin > smaj:
        smaj, smin, th = smin, smaj, th + np.pi / 2
    th = (th + np.pi / 2) % np.pi - np.pi / 2
    return CleanBeam(float(smaj), float(smin), float(th))


@functools.lru_cache(maxsize=4)
def _kernels(scales: tuple):
    return [scale_kernel(a) for a in scales]


def _minor_cycle_py(rs, B, bias, lo, hi, gain, stop, max_iter, comps):  # pragma: no cover
    n_s, n = rs.shape[0], rs.shape[1]
    it = 0
    while it < max_iter:
        best, bs, by, bx = 0.0, -1, -1, -1
        for s in range(n_s):
            for y in range(lo, hi):
                for x in range(lo, hi):
                    v = abs(rs[s, y, x]) * bias[s]
                    if v > best:
                        best, bs, by, bx = v, s, y, x
        if bs < 0 or abs(rs[bs, by, bx]) < stop:
            break
        a = gain * rs[bs, by, bx] / B[bs, bs, n, n]
        comps[bs, by, bx] += a
        for s in range(n_s):
            for y in range(lo, hi):
                for x in range(lo, hi):
                    rs[s, y, x] -= a * B[s, bs, n + y - by, n + x - bx]
        it += 1
    return it


@functools.lru_cache(maxsize=1)
def _minor_cycle():
    """The minor cycle, compiled with numba (cached on disk); pure Python if unavailable."""
    try:
        import numba
    except ImportError:  # pragma: no cover
        return _minor_cycle_py
    return numba.njit(cache=True, nogil=True)(_minor_cycle_py)


class MSClean:
    """MS-CLEAN bound to one PSF (cross kernels computed once, reused for many images)."""

    def __init__(self, psf2: np.ndarray, config: MSCleanConfig | None = None):
        self.config = MSCleanConfig() if config is None else config
        psf2 = np.asarray(psf2, float)
        self.n = psf2.shape[0] // 2
        self.conv = PSFConvolver(psf2)
        self.beam = fit_clean_beam(psf2)
        ks = _kernels(tuple(float(s) for s in self.config.scales))
        self.kernels = ks
        n_s = len(ks)
        B = np.empty((n_s, n_s, 2 * self.n, 2 * self.n))
        pk = [fftconvolve(psf2, k, mode="same") for k in ks]
        for i in range(n_s):
            for j in range(i, n_s):
                B[i, j] = fftconvolve(pk[i], ks[j], mode="same")
                B[j, i] = B[i, j]
        self.B = B
        smax = max(self.config.scales) or 1.0
        self.bias = np.array([1.0 - self.config.scale_bias * s / smax
                              for s in self.config.scales])
        self._beam_ft = scipy.fft.rfft2(scipy.fft.ifftshift(
            self.beam.image(2 * self.n)), workers=1)

    def _smooth(self, img, k):
        return img if k.size == 1 else fftconvolve(img, k, mode="same")

    def restore(self, model: np.ndarray) -> np.ndarray:
        """``model ⊛ beam`` in Jy/beam (beam peak 1), exact linear convolution."""
        n = self.n
        ft = scipy.fft.rfft2(model, s=(2 * n, 2 * n), workers=1)
        return scipy.fft.irfft2(ft * self._beam_ft, s=(2 * n, 2 * n), workers=1)[:n, :n]

    def __call__(self, dirty: np.ndarray, noise_rms: float) -> CleanResult:
        cfg, n = self.config, self.n
        # a box symmetric about the phase-centre pixel (so 90° rotations commute with CLEAN)
        lo = max(0, n // 2 - cfg.window // 2)
        hi = min(n, n // 2 + cfg.window // 2 + 1)
        comps = np.zeros((len(self.kernels), n, n))
        model = np.zeros((n, n))
        residual = np.array(dirty, float)
        threshold = cfg.threshold_sigma * noise_rms
        minor = _minor_cycle()
        total, major = 0, 0
        for major in range(1, cfg.max_major + 1):  # noqa: B007 - count is reported
            rs = np.stack([self._smooth(residual, k) for k in self.kernels])
            peak = np.max(np.abs(rs[:, lo:hi, lo:hi]) * self.bias[:, None, None])
            if peak < threshold or total >= cfg.max_iter:
                major -= 1
                break
            stop = max(threshold, (1.0 - cfg.mgain) * peak)
            total += minor(rs, self.B, self.bias, lo, hi, cfg.gain, stop,
                           cfg.max_iter - total, comps)
            model = sum(self._smooth(comps[s], k) for s, k in enumerate(self.kernels))
            residual = dirty - self.conv(model)
        restored = self.restore(model) + residual
        return CleanResult(model=model, residual=residual, restored=restored, beam=self.beam,
                           n_iter=total, n_major=major)


def msclean(dirty, psf2, noise_rms, config: MSCleanConfig | None = None) -> CleanResult:
    """MS-CLEAN ``dirty`` (Jy/beam, N×N) with ``psf2`` (2N×2N); see :class:`MSClean`."""
    return MSClean(psf2, config)(dirty, noise_rms)
