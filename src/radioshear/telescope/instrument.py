"""The instrument: everything about the array and its track that no pointing changes."""

from __future__ import annotations

import dataclasses
import functools
from typing import TYPE_CHECKING

import numpy as np

from ..constants import DEG_TO_RAD
from .layout import load_layout
from .radiometer import baseline_sigma_jy, sefd_jy
from .uvcoverage import UVCoverage, baseline_xyz, hour_angles, project_baselines

if TYPE_CHECKING:  # config validates layout names against telescope: no import cycle
    from ..config import TelescopeConfig

__all__ = ["Instrument", "instrument"]


@dataclasses.dataclass(frozen=True, eq=False, kw_only=True)
class Instrument:
    """Everything about the telescope that does not depend on the pointing.

    Attributes
    ----------
    config : TelescopeConfig
    ant1, ant2 : ndarray, shape (n_baselines,), int
        Antenna indices of each baseline (:meth:`Layout.baseline_indices` order).
    sigma_baseline : ndarray, shape (n_baselines,), float64, Jy
        Radiometer noise on each of Re and Im of one visibility.
    time_s : ndarray, shape (n_times,), float64
        Integration centres, seconds from the middle of the track.
    ha_rad : ndarray, shape (n_times,), float64
        Hour angles of the integration centres.
    freq_hz : ndarray, shape (nchan,), float64
    xyz_m : ndarray, shape (n_baselines, 3), float64
        Equatorial baseline vectors, metres.
    """

    config: TelescopeConfig
    ant1: np.ndarray
    ant2: np.ndarray
    sigma_baseline: np.ndarray
    time_s: np.ndarray
    ha_rad: np.ndarray
    freq_hz: np.ndarray
    xyz_m: np.ndarray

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
