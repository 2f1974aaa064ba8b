"""Simulate one source's observation: uv coverage, visibilities, noise, Briggs imaging.

Randomness
----------
Source ``i`` of a run with master seed ``S`` gets the 64-bit seed
``source_seed(S, i)`` (``SeedSequence(S, spawn_key=(i,))``); everything random about the
source -- its catalogue row, then its visibility noise -- comes from two child streams of
that seed, so a source is regenerated bit for bit from ``(seed, configuration)`` alone,
whichever worker or shard made it.  The noise is drawn as
``σ (N(0,1)[nrow, nchan] + i N(0,1)[nrow, nchan])``, real block first.

Paths
-----
``"visibility"``: predict model visibilities from the GalSim image with ducc0, add noise,
Briggs-weight, grid the dirty image and the PSF.  ``"fast"``: the same noise visibilities
are gridded alone and the noiseless part is the model convolved with the 2N PSF
(:class:`~radioshear.imaging.PSFConvolver`) -- the same image to the gridder's accuracy,
without degridding.  Both compute the visibility SNR exactly.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from ..config import ImagingConfig, SimulationConfig, TelescopeConfig
from ..constants import DEG_TO_RAD
from ..errors import ConfigError
from ..imaging import PSFConvolver, grid_image, imaging_weights, noise_rms, psf_image
from ..imaging.gridder import PointingGridder
from ..population import Galaxy, draw_galaxy, render_galaxy
from ..telescope import (
    UVCoverage,
    baseline_sigma_jy,
    hour_angles,
    load_layout,
    sefd_jy,
)
from ..telescope.uvcoverage import baseline_xyz, project_baselines
from .predict import predict_image
from .record import Observation, Visibilities

__all__ = ["Instrument", "instrument", "source_seed", "source_streams", "simulate_source",
           "observe", "PATHS"]

PATHS = ("fast", "visibility")


@dataclasses.dataclass(frozen=True, eq=False)
class Instrument:
    """Everything about the telescope that does not depend on the pointing."""

    config: TelescopeConfig
    ant1: np.ndarray  # (n_baselines,)
    ant2: np.ndarray
    sigma_baseline: np.ndarray  # (n_baselines,), Jy on Re and Im
    time_s: np.ndarray  # (n_times,)
    ha_rad: np.ndarray  # (n_times,)
    freq_hz: np.ndarray  # (nchan,)
    xyz_m: np.ndarray  # (n_baselines, 3) equatorial baseline vectors

    def coverage(self, dec_rad: float) -> UVCoverage:
        """uv coverage of a pointing at declination ``dec_rad`` (time-major rows)."""
        uvw = project_baselines(self.xyz_m, dec_rad, self.ha_rad)
        nt, nb = len(self.time_s), len(self.ant1)
        return UVCoverage(uvw_m=uvw, time_s=np.repeat(self.time_s, nb),
                          ant1=np.tile(self.ant1, nt), ant2=np.tile(self.ant2, nt),
                          freq_hz=self.freq_hz, chan_width_hz=self.config.channel_width_hz,
                          integration_s=self.config.integration_s, dec_rad=dec_rad)

    def sigma_rows(self) -> np.ndarray:
        """σ of every row (time-major), Jy; shape (n_times * n_baselines,)."""
        return np.tile(self.sigma_baseline, len(self.time_s))


@functools.lru_cache(maxsize=8)
def instrument(cfg: TelescopeConfig) -> Instrument:
    """Build (and cache) the :class:`Instrument` of a telescope configuration."""
    layout = load_layout(cfg.layout)
    ant1, ant2 = layout.baseline_indices()
    sefd = sefd_jy(layout.diameter_m, model=cfg.radiometer, aeff_over_tsys=cfg.aeff_over_tsys)
    sigma = baseline_sigma_jy(sefd, ant1, ant2, integration_s=cfg.integration_s,
                              bandwidth_hz=cfg.channel_width_hz, efficiency=cfg.efficiency)
    t, ha = hour_angles(start_h=cfg.hour_angle_start_h, duration_h=cfg.duration_h,
                        integration_s=cfg.integration_s)
    lat = layout.lat_deg * DEG_TO_RAD
    xyz = baseline_xyz(layout.enu_m, lat, ant1, ant2)
    for a in (ant1, ant2, sigma, t, ha, xyz):
        a.setflags(write=False)
    return Instrument(config=cfg, ant1=ant1, ant2=ant2,
                      sigma_baseline=sigma, time_s=t, ha_rad=ha,
                      freq_hz=cfg.channel_frequencies_hz(), xyz_m=xyz)


def source_seed(master_seed: int, index: int) -> int:
    """The 64-bit seed of source ``index`` of a run with ``master_seed``."""
    ss = np.random.SeedSequence(int(master_seed), spawn_key=(int(index),))
    return int(ss.generate_state(1, np.uint64)[0])


def source_streams(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """``(population_rng, noise_rng)`` of a source seed."""
    pop, noise = np.random.SeedSequence(int(seed)).spawn(2)
    return np.random.default_rng(pop), np.random.default_rng(noise)


def draw_noise(rng: np.random.Generator, sigma_rows: np.ndarray, nchan: int) -> np.ndarray:
    """Complex visibility noise, shape (nrow, nchan), complex128: σ (N(0,1) + i N(0,1)).

    The standard normals are drawn in single precision (twice as fast; a float32 normal
    deviate is exact to 6e-8 of itself), real block first, then the imaginary block.
    """
    shape = (sigma_rows.shape[0], nchan)
    noise = np.empty(shape, np.complex128)
    noise.real = rng.standard_normal(shape, dtype=np.float32)
    noise.imag = rng.standard_normal(shape, dtype=np.float32)
    noise *= sigma_rows[:, None]
    return noise


def observe(true_image: np.ndarray, *, dec_rad: float, tel: TelescopeConfig,
            img: ImagingConfig, noise_rng: np.random.Generator, path: str = "fast",
            keep_visibilities: bool = False, source_id: int = 0, ra_rad: float = 0.0,
            catalogue: dict | None = None) -> tuple[Observation, float]:
    """Observe a sky image (Jy/pixel, phase centre at its central pixel) with the array.

    Returns
    -------
    observation : Observation
    snr : float
        Visibility SNR ``sqrt(Σ|v|²/σ²)`` of the noiseless model, exact.
    """
    if path not in PATHS:
        raise ValueError(f"path must be one of {PATHS}, got {path!r}")
    if img.wgridding and path == "fast":
        raise ConfigError("imaging.wgridding", True,
                          "False with the fast path (PSF convolution is exact only without "
                          "the w-term); use path='visibility'")
    inst = instrument(tel)
    cov = inst.coverage(dec_rad)
    n, pix, eps = img.image_size, img.pixel_scale_rad, img.epsilon
    sigma = inst.sigma_rows()
    nchan = len(inst.freq_hz)
    shape = (cov.nrow, nchan)
    weights = imaging_weights(cov.uvw_m, inst.freq_hz, sigma, weighting=img.weighting,
                              robust=img.robust, n=n, pixel_scale_rad=pix)
    natural = np.broadcast_to((1.0 / sigma**2)[:, None], shape)
    wsum = weights.sum()
    noise = draw_noise(noise_rng, sigma, nchan)
    model_vis = None
    if img.wgridding:  # slow, exact w-term path through ducc0.wgridder
        grid = dict(pixel_scale_rad=pix, epsilon=eps, wgridding=True)
        psf2 = psf_image(cov.uvw_m, inst.freq_hz, weights, npix=2 * n, **grid)
        model_vis = predict_image(true_image, cov.uvw_m, inst.freq_hz, **grid)
        dirty = grid_image(model_vis + noise, cov.uvw_m, inst.freq_hz, weights, npix=n,
                           **grid) / wsum
    else:
        gr = PointingGridder(cov.uvw_m, inst.freq_hz, n=n, pixel_scale_rad=pix, epsilon=eps)
        psf_w, q_natural = gr.psf_pair(weights, natural)
        psf2 = psf_w / wsum
        if path == "visibility" or keep_visibilities:
            model_vis = gr.predict(true_image)
        if path == "visibility":
            dirty = gr.image(model_vis + noise, weights) / wsum
        else:
            dirty = PSFConvolver(psf2)(true_image) + gr.image(noise, weights) / wsum
    if model_vis is not None:
        mv = model_vis.view(np.float64).reshape(cov.nrow, nchan, 2)
        snr = float(np.sqrt(np.einsum("rci,rci,rc->", mv, mv, natural)))
    else:
        snr = snr_from_lag_psf(true_image, q_natural)
    vis = None
    if keep_visibilities:
        vis = Visibilities(uvw_m=cov.uvw_m, freq_hz=inst.freq_hz, vis=model_vis + noise,
                           sigma=sigma, weight=weights, ant1=cov.ant1, ant2=cov.ant2,
                           time_s=cov.time_s, model=model_vis)
    obs = Observation(source_id=source_id, dirty=dirty, psf=psf2,
                      pixel_scale_arcsec=img.pixel_scale_arcsec, ra_rad=ra_rad,
                      dec_rad=dec_rad, noise_rms=noise_rms(weights, sigma),
                      true_image=true_image, visibilities=vis, catalogue=catalogue)
    return obs, snr


def snr_from_lag_psf(model: np.ndarray, q_natural: np.ndarray) -> float:
    r"""Exact ``sqrt(Σ_i |V(k_i)|² / σ_i²)`` of a pixel model without predicting visibilities.

    ``Σ_i |V_i|²/σ_i² = Σ_Δ A(Δ) Q(Δ)``, with ``A`` the model's autocorrelation and ``Q`` the
    unnormalised PSF made with natural weights ``1/σ²`` on the 2N×2N lag grid.
    """
    import scipy.fft

    n = model.shape[0]
    ft = scipy.fft.rfft2(model, s=(2 * n, 2 * n), workers=1)
    acorr = scipy.fft.fftshift(scipy.fft.irfft2(ft * np.conj(ft), s=(2 * n, 2 * n), workers=1))
    return float(np.sqrt(max(np.sum(acorr * q_natural), 0.0)))


def simulate_source(index: int, master_seed: int, cfg: SimulationConfig, *,
                    path: str = "fast", keep_visibilities: bool = False,
                    seed: int | None = None) -> tuple[Observation, dict]:
    """Simulate source ``index`` of a run: draw it, render it, observe it.

    Returns
    -------
    observation : Observation
    row : dict
        Catalogue row: index, seed, the :class:`Galaxy` fields, ``snr``, ``noise_rms``.
    """
    seed = source_seed(master_seed, index) if seed is None else int(seed)
    pop_rng, noise_rng = source_streams(seed)
    gal: Galaxy = draw_galaxy(pop_rng, cfg.population)
    true = render_galaxy(gal, image_size=cfg.imaging.image_size,
                         pixel_scale_arcsec=cfg.imaging.pixel_scale_arcsec)
    row = {"index": int(index), "seed": seed, **dataclasses.asdict(gal)}
    obs, snr = observe(true, dec_rad=gal.dec_rad, tel=cfg.telescope, img=cfg.imaging,
                       noise_rng=noise_rng, path=path, keep_visibilities=keep_visibilities,
                       source_id=int(index), ra_rad=gal.ra_rad, catalogue=row)
    row["snr"] = snr
    row["noise_rms"] = obs.noise_rms
    return obs, row
