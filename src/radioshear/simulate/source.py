"""Single-source pointings: draw a galaxy, render it, observe it in its own pointing.

Source ``i`` of a run with master seed ``S`` is a pure function of ``(S, i, configuration,
path)``: its seed is :func:`~radioshear.simulate.seeds.source_seed`, its catalogue row
comes from the first child stream, its visibility noise (``σ (N(0,1)[nrow, nchan] + i
N(0,1)[nrow, nchan])``, real block first) from the second, so a source is regenerated bit
for bit whichever worker or shard made it.  The paths and the exact SNR are those of
:class:`~radioshear.simulate.pointing.Pointing`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..config import ImagingConfig, SimulationConfig, TelescopeConfig
from ..observation import Observation
from ..population import Galaxy, draw_galaxy, render_galaxy
from .pointing import Pointing, check_path
from .seeds import source_seed, source_streams

__all__ = ["observe", "simulate_source"]


def observe(true_image: np.ndarray, *, dec_rad: float, tel: TelescopeConfig,
            img: ImagingConfig, noise_rng: np.random.Generator, path: str = "fast",
            keep_visibilities: bool = False, source_id: int = 0, ra_rad: float = 0.0,
            catalogue: dict | None = None) -> tuple[Observation, float]:
    """Observe a sky image (Jy/pixel, phase centre at its central pixel) with the array.

    One :class:`~radioshear.simulate.pointing.Pointing` at ``(ra_rad, dec_rad)``, one
    draw of visibility noise from ``noise_rng``.

    Returns
    -------
    observation : Observation
    snr : float
        Visibility SNR ``sqrt(Σ|v|²/σ²)`` of the noiseless model, exact.
    """
    check_path(path, img)
    pointing = Pointing(tel, img, dec_rad=dec_rad, ra_rad=ra_rad)
    noise = pointing.draw_noise(noise_rng)
    return pointing.observe(true_image, noise, path=path, keep_visibilities=keep_visibilities,
                            source_id=source_id, catalogue=catalogue)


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
