r"""Where a shape method is validated: :class:`Domain`, and the PSF statistics it compares.

A learned or calibrated method is only as good as the data it was trained or calibrated on.
Each method carries a frozen :class:`Domain` (``method.domain``); a result whose
observation lies outside it keeps every value the method measured and gains the flag
:attr:`~radioshear.errors.Flag.OUTSIDE_DOMAIN` (so it no longer counts as resolved in
:mod:`radioshear.metrics`) and a one-line reason in :attr:`ShapeResult.reason`.

What a domain can hold (each part optional):

* the image geometry (``image_size``, ``pixel_scale_arcsec``) and the declination range
  of the training or calibration pointings;
* a :class:`PSFReference`: the PSF statistics (:func:`psf_statistics`: main-lobe size and
  ellipticity, sidelobe RMS) of the training telescope and imaging configuration as a
  function of declination, with tolerances.  The PSF is a deterministic function of the
  array, the track, the frequencies, the weighting and the declination, so a PSF whose
  statistics differ from the reference at its own declination comes from another
  configuration -- e.g. a 4 h track has sidelobes 22-35 % higher than the 8 h track at the
  same declination;
* the range of a quantity the method measures itself (``flux_jy``: SuperCALS' CLEAN flux
  against the calibration population's flux range).

:func:`psf_reference` computes a :class:`PSFReference` from a configuration (one PSF per
declination, about a second each); :func:`record_deepshape_domain` stores DeepShape's in
its model's ``manifest.json`` (key ``"domain"``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

__all__ = ["Domain", "NO_DOMAIN", "PSFReference", "psf_statistics", "psf_reference",
           "PSF_CONFIG_KEYS", "psf_config", "shipped_psf_reference",
           "record_deepshape_domain"]

#: Configuration fields that fix the PSF (with the declination): anything else (noise,
#: population) leaves it unchanged.
PSF_CONFIG_KEYS = {
    "telescope": ("layout", "frequency_hz", "bandwidth_hz", "n_channels", "duration_h",
                  "hour_angle_start_h", "integration_s"),
    "imaging": ("image_size", "pixel_scale_arcsec", "weighting", "robust", "wgridding"),
}
#: Main-lobe pixels: above this fraction of the peak, within this radius (pixels).
_LOBE_LEVEL, _LOBE_RADIUS_PX = 0.5, 12
#: Sidelobe region: farther than this many main-lobe radii from the centre.
_SIDELOBE_RADII = 3.0


def psf_config(config: dict) -> dict:
    """The PSF-fixing part (:data:`PSF_CONFIG_KEYS`) of a configuration dict
    (``SimulationConfig.to_dict()`` or a dataset manifest's ``config``)."""
    return {part: {k: config.get(part, {}).get(k) for k in keys}
            for part, keys in PSF_CONFIG_KEYS.items()}


def psf_statistics(psf_n: np.ndarray, pixel_scale_arcsec: float) -> dict:
    """Summary statistics of a PSF's central N×N cut.

    Parameters
    ----------
    psf_n : ndarray, shape (N, N)
        PSF, peak 1 at ``[N//2, N//2]`` (:attr:`Observation.psf_n`).
    pixel_scale_arcsec : float

    Returns
    -------
    dict
        ``size_arcsec``: ``(det Q)^{1/4}`` of the main lobe's second moments Q (pixels
        above half the peak within 12 px), arcsec; ``ellipticity``: its
        ``|(Q11 - Q22, 2 Q12)| / (Q11 + Q22)``; ``sidelobe_rms``: RMS of the PSF farther
        than three main-lobe radii from the centre (fraction of the peak).
    """
    p = np.asarray(psf_n, np.float64)
    n = p.shape[0]
    y, x = np.mgrid[0:n, 0:n] - n // 2
    r = np.hypot(x, y)
    lobe = (p > _LOBE_LEVEL) & (r < _LOBE_RADIUS_PX)
    w = np.where(lobe, p, 0.0)
    s = w.sum()
    if not s > 0:
        return {"size_arcsec": math.nan, "ellipticity": math.nan, "sidelobe_rms": math.nan}
    qxx, qyy, qxy = (w * x * x).sum() / s, (w * y * y).sum() / s, (w * x * y).sum() / s
    outside = r > _SIDELOBE_RADII * math.sqrt(lobe.sum() / math.pi)
    return {"size_arcsec": float(max(qxx * qyy - qxy * qxy, 0.0) ** 0.25
                                 * pixel_scale_arcsec),
            "ellipticity": float(math.hypot(qxx - qyy, 2 * qxy) / (qxx + qyy)),
            "sidelobe_rms": float(np.sqrt(np.mean(p[outside] ** 2)))}


@dataclasses.dataclass(frozen=True, kw_only=True)
class PSFReference:
    """PSF statistics of one configuration against declination, with tolerances.

    Attributes
    ----------
    dec_deg : tuple of float
        Increasing declinations, degrees; statistics are interpolated linearly between.
    size_arcsec, ellipticity, sidelobe_rms : tuple of float
        :func:`psf_statistics` at each declination.
    size_rtol, sidelobe_rtol : float
        Relative tolerance on the size and on the sidelobe RMS.
    ellipticity_atol : float
        Absolute tolerance on the main-lobe ellipticity.
    config : dict
        :func:`psf_config` of the configuration.
    """

    dec_deg: tuple
    size_arcsec: tuple
    ellipticity: tuple
    sidelobe_rms: tuple
    size_rtol: float = 0.05
    ellipticity_atol: float = 0.03
    sidelobe_rtol: float = 0.10
    config: dict = dataclasses.field(default_factory=dict)

    def problem(self, stats: dict, dec_deg: float) -> str | None:
        """Why a PSF with :func:`psf_statistics` ``stats`` at ``dec_deg`` is not one of
        this reference's (None if it is)."""
        if not self.dec_deg[0] - 1e-9 <= dec_deg <= self.dec_deg[-1] + 1e-9:
            return (f"declination {dec_deg:.2f} deg outside the PSF reference's "
                    f"[{self.dec_deg[0]:g}, {self.dec_deg[-1]:g}]")
        ref = {k: float(np.interp(dec_deg, self.dec_deg, getattr(self, k)))
               for k in ("size_arcsec", "ellipticity", "sidelobe_rms")}
        got = {k: stats[k] for k in ref}
        if not all(math.isfinite(v) for v in got.values()):
            return "PSF has no measurable main lobe"
        if abs(got["sidelobe_rms"] / ref["sidelobe_rms"] - 1) > self.sidelobe_rtol:
            return (f"PSF sidelobe RMS {got['sidelobe_rms']:.4f}, training PSFs "
                    f"{ref['sidelobe_rms']:.4f} at this declination (another track, array "
                    "or weighting)")
        if abs(got["size_arcsec"] / ref["size_arcsec"] - 1) > self.size_rtol:
            return (f"PSF main lobe {got['size_arcsec']:.3f} arcsec, training PSFs "
                    f"{ref['size_arcsec']:.3f} at this declination")
        if abs(got["ellipticity"] - ref["ellipticity"]) > self.ellipticity_atol:
            return (f"PSF main-lobe ellipticity {got['ellipticity']:.3f}, training PSFs "
                    f"{ref['ellipticity']:.3f} at this declination")
        return None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> PSFReference:
        fields = {f.name for f in dataclasses.fields(cls)}
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in fields}
        return cls(**kw)


def psf_reference(config, dec_deg) -> PSFReference:
    """The :class:`PSFReference` of a configuration: one PSF per declination.

    Parameters
    ----------
    config : SimulationConfig
        Telescope and imaging of the training or calibration set.
    dec_deg : sequence of float
        Increasing declinations, degrees (about one second of CPU each).
    """
    from ..simulate import Pointing

    stats = []
    for d in dec_deg:
        pt = Pointing(config.telescope, config.imaging, dec_rad=math.radians(float(d)))
        n = config.imaging.image_size
        stats.append(psf_statistics(pt.psf[n // 2:n // 2 + n, n // 2:n // 2 + n],
                                    config.imaging.pixel_scale_arcsec))
    return PSFReference(dec_deg=tuple(float(d) for d in dec_deg),
                        size_arcsec=tuple(s["size_arcsec"] for s in stats),
                        ellipticity=tuple(s["ellipticity"] for s in stats),
                        sidelobe_rms=tuple(s["sidelobe_rms"] for s in stats),
                        config=psf_config(config.to_dict()))


@dataclasses.dataclass(frozen=True, kw_only=True)
class Domain:
    """Where a method's results are validated (module docstring).

    Attributes
    ----------
    trained : bool
        False: the method has no trained or calibrated domain (it is a direct
        measurement); nothing is checked.
    description : str
        What the domain is and where it comes from, in words.
    image_size : int or None
    pixel_scale_arcsec : float or None
    declination_deg : (float, float) or None
        Range of the training or calibration pointings, degrees.
    psf : PSFReference or None
    flux_jy : (float, float) or None
        Range a measured flux (``flux_jy`` passed to :meth:`problem`) must lie in, Jy.
    peak_snr : (float, float) or None
        Dirty-peak SNR range of the training set; the method enforces it itself
        (DeepShape: NO_SIGNAL below, normalised to the top above), so it is not checked
        here.
    """

    trained: bool
    description: str
    image_size: int | None = None
    pixel_scale_arcsec: float | None = None
    declination_deg: tuple | None = None
    psf: PSFReference | None = None
    flux_jy: tuple | None = None
    peak_snr: tuple | None = None

    def problem(self, obs, *, flux_jy: float | None = None) -> str | None:
        """Why ``obs`` (an :class:`~radioshear.observation.Observation`) lies outside the
        domain, in one line; None when it lies inside or nothing is known."""
        if not self.trained:
            return None
        if self.image_size and obs.image_size != self.image_size:
            return f"image size {obs.image_size}, validated on {self.image_size}"
        if self.pixel_scale_arcsec and not math.isclose(
                obs.pixel_scale_arcsec, self.pixel_scale_arcsec, rel_tol=1e-6):
            return (f"pixel scale {obs.pixel_scale_arcsec} arcsec, validated on "
                    f"{self.pixel_scale_arcsec}")
        dec = math.degrees(float(obs.dec_rad))
        if self.declination_deg is not None:
            lo, hi = self.declination_deg
            if not lo - 1e-6 <= dec <= hi + 1e-6:
                return f"declination {dec:.2f} deg outside the validated [{lo:g}, {hi:g}]"
        if self.psf is not None:
            reason = self.psf.problem(psf_statistics(obs.psf_n, obs.pixel_scale_arcsec), dec)
            if reason:
                return reason
        if self.flux_jy is not None and flux_jy is not None:
            lo, hi = self.flux_jy
            if not lo <= flux_jy <= hi:
                return (f"measured flux {flux_jy * 1e6:.1f} uJy outside the validated "
                        f"[{lo * 1e6:g}, {hi * 1e6:g}] uJy")
        return None


#: The domain of a method that has none to check (a direct measurement).
NO_DOMAIN = Domain(trained=False, description="no trained or calibrated domain: a direct "
                   "measurement, validated by the test battery on any PSF")

_SHIPPED_MANIFEST = ("data", "deepshape", "manifest.json")


def shipped_psf_reference(config: dict) -> PSFReference | None:
    """The PSF reference shipped with DeepShape's model if it was computed for the same
    PSF-fixing configuration (:func:`psf_config`) as ``config``; else None."""
    from importlib import resources

    f = resources.files("radioshear.methods").joinpath(*_SHIPPED_MANIFEST)
    try:
        psf = json.loads(f.read_text("utf-8")).get("domain", {}).get("psf")
    except (OSError, ValueError):
        return None
    if not psf or psf.get("config") != psf_config(config):
        return None
    return PSFReference.from_dict(psf)


def record_deepshape_domain(model_dir, config=None, *, dec_step_deg: float = 5.0) -> dict:
    """Compute DeepShape's domain from its training configuration and store it in
    ``model_dir/manifest.json`` under ``"domain"`` (nothing is retrained).

    Parameters
    ----------
    model_dir : path
        The model directory (its ``shape-net.pt`` and ``denoiser.pt`` are hashed, so a
        domain recorded for other weights is recognised as stale).
    config : SimulationConfig, optional
        The training set's configuration (default: the reference configuration, which is
        what ``radioshear train data --config wide-e.toml`` simulates: wide-e.toml changes
        only the ellipticity prior).
    dec_step_deg : float
        Spacing of the PSF reference over the population's declination range.

    Returns
    -------
    dict
        The ``"domain"`` record written.
    """
    from ..config import SimulationConfig
    from ..io.atomic import write_text
    from ..learn.modeldir import file_sha

    cfg = config or SimulationConfig()
    pop = cfg.population
    n_dec = max(2, round((pop.dec_max_deg - pop.dec_min_deg) / dec_step_deg) + 1)
    decs = np.linspace(pop.dec_min_deg, pop.dec_max_deg, n_dec)
    d = Path(model_dir)
    path = d / "manifest.json"
    man = json.loads(path.read_text("utf-8"))
    shape = man.get("shape-net", {})
    record = {
        "description": "training set of the shipped model: the reference observation "
                       "(8 h track, 300 s integrations), reference imaging, population "
                       "declinations; computed by radioshear.methods.domain."
                       "record_deepshape_domain from the training configuration",
        "weights": {c: file_sha(d / f"{c}.pt") for c in ("denoiser", "shape-net")},
        "image_size": cfg.imaging.image_size,
        "pixel_scale_arcsec": cfg.imaging.pixel_scale_arcsec,
        "declination_deg": [pop.dec_min_deg, pop.dec_max_deg],
        "peak_snr": [None, shape.get("max_peak_snr")],
        "psf": psf_reference(cfg, decs).to_dict(),
    }
    man["domain"] = record
    write_text(path, json.dumps(man, indent=1, default=str) + "\n")
    return record


if __name__ == "__main__":  # python -m radioshear.methods.domain [MODEL_DIR]
    import sys

    from ..learn.modeldir import SHIPPED_MODEL

    rec = record_deepshape_domain(sys.argv[1] if len(sys.argv) > 1 else SHIPPED_MODEL)
    print(json.dumps(rec["psf"], indent=1))
