r"""Shear fields: one pointing, one shear, rings of rotated galaxies, one common PSF.

A *field* is what section 4 of the reference calls a shear field: galaxies that vary in
flux, size, Sérsic index and intrinsic shape, all lensed by the same shear
``γ = (γ1, γ2)`` and observed in the same pointing, so they share one PSF.

Randomness
----------
Field ``f`` of a run with master seed ``S`` draws everything from
``SeedSequence(S, spawn_key=(f,))`` and its four children, in this order:

``shear``
    ``γ1, γ2 ~ U(-shear_max, shear_max)`` (two draws).
``pointing``
    Declination with ``sin δ`` uniform in the population's ``[dec_min, dec_max]``, then
    right ascension uniform in ``[0, 2π)`` (:func:`~radioshear.population.draw_position`,
    a galaxy's own position rule).
``galaxies``
    One :func:`~radioshear.population.draw_galaxy` per *unit* (below); its own position is
    replaced by the field's pointing.
``noise``
    Image methods: the big noise images of the field's
    :class:`~radioshear.imaging.NoiseTiler`, one after another, tiles taken in row-major
    order.  Visibility methods: one :func:`~radioshear.observation.draw_noise` per galaxy.

:func:`field_images` yields every galaxy image of a field with its row values; the
measurement loop that consumes it is :func:`radioshear.pipeline.fields.measure_field`.
Nothing depends on which worker or shard simulates the field, so a field is regenerated
bit for bit from ``(seed, field, configuration, per_field, ring, protocol)``.

Units, rings and protocols
--------------------------
A *unit* is one drawn galaxy and its ``ring - 1`` rotated copies: member ``j`` is the
galaxy rotated by ``φ_j = j π / ring`` (its intrinsic g rotated by ``2 φ_j``,
:func:`radioshear.conventions.rotate_g`; same flux, size and index).  ``ring = 2`` is the
reference's 90°-rotated pair, whose intrinsic ellipticities cancel exactly.  Each member
gets its own, independent noise.

``protocol = "pairs"``
    Every member is observed once, lensed by ``+γ``.
``protocol = "paired-noise"``
    Every member is observed twice, lensed by ``+γ`` and by ``-γ``, with *the same* noise
    realisation (the same noise tile, or the same visibility noise).  The difference of the
    two removes shape noise and most of the noise from the estimate of ``M``.

The shear is applied to the GalSim profile after the intrinsic shape, by GalSim's exact
reduced-shear composition (:func:`radioshear.population.galsim_profile`); it is never
added to ellipticities.

Image path
----------
:class:`FieldPointing` (a :class:`~radioshear.simulate.pointing.Pointing`) builds, once
per field, the imaging weights, the 2N×2N PSF, the natural-weight lag PSF ``Q`` and a
noise source.  A galaxy's dirty image is the model
convolved with the PSF (exact, :class:`~radioshear.imaging.PSFOperator`) plus noise;
its visibility SNR ``sqrt(Σ|V|²/σ²)`` is exact without predicting visibilities:
``Σ|V|²/σ² = Σ_Δ A(Δ) Q(Δ) = Σ_k |M̂_k|² Q̂_k / L²`` (``A`` the model's autocorrelation,
``M̂`` its zero-padded L = 2N transform, which the convolution computes anyway; the same
number as :meth:`~radioshear.imaging.PSFOperator.snr`).  Image methods get
noise tiles cut from big noise images of the pointing; visibility methods
(``needs_visibilities``) get model visibilities predicted with the field's NUFFT plan, their
own visibility noise, and the dirty image of that noise (no tiles).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Iterator

import numpy as np

from ..config import SimulationConfig
from ..conventions import rotate_g
from ..errors import ConfigError
from ..observation import Observation
from ..population import Galaxy, draw_galaxy, draw_position, render_galaxy
from .pointing import Pointing
from .seeds import field_streams

__all__ = ["PROTOCOLS", "MAX_NOISE_IMAGE", "NOISE_GAP", "signs_of", "draw_shear",
           "draw_pointing", "ring_members", "FieldPointing", "FieldDraw", "draw_field",
           "field_members", "lensed_model", "row_values", "field_images"]

PROTOCOLS = ("pairs", "paired-noise")
#: Largest side of one big noise image, pixels (the simulator's default, docs/simulator.md).
MAX_NOISE_IMAGE = 3072
#: Guard pixels between noise tiles.
NOISE_GAP = 32


def signs_of(protocol: str) -> tuple[int, ...]:
    """Shear signs simulated per galaxy: ``(1,)`` for pairs, ``(1, -1)`` for paired-noise."""
    if protocol not in PROTOCOLS:
        raise ConfigError("protocol", protocol, f"one of {PROTOCOLS}")
    return (1,) if protocol == "pairs" else (1, -1)


def draw_shear(rng: np.random.Generator, shear_max: float) -> tuple[float, float]:
    """``(γ1, γ2)``, each ``~ U(-shear_max, shear_max)``."""
    g = rng.uniform(-shear_max, shear_max, size=2)
    return float(g[0]), float(g[1])


def draw_pointing(rng: np.random.Generator, population) -> tuple[float, float]:
    """``(ra, dec)`` in radians of a field's pointing: a galaxy's position rule
    (:func:`~radioshear.population.draw_position`; ``sin δ`` uniform in the population's
    declination range)."""
    return draw_position(rng, population)


def ring_members(gal: Galaxy, ring: int) -> list[Galaxy]:
    """The ``ring`` rotated copies of ``gal``: member j rotated by ``j π / ring``.

    Only the intrinsic ellipticity changes (g → g e^{2iφ_j}); ``ring = 2`` gives g and -g.
    """
    out = []
    for j in range(ring):
        g1, g2 = rotate_g(gal.g1, gal.g2, j * np.pi / ring)
        out.append(dataclasses.replace(gal, g1=float(g1), g2=float(g2)))
    return out


class FieldPointing(Pointing):
    """The pointing of a shear field (or a training pointing) and its noise source.

    Parameters
    ----------
    cfg : SimulationConfig
    dec_rad : float
        Declination of the pointing (phase centre), radians.
    ra_rad : float
    visibilities : bool
        Make :class:`~radioshear.observation.Visibilities` for each galaxy (visibility
        methods); otherwise noise comes from tiles of big noise images.
    n_tiles : int
        Noise tiles the field will need (sizes the big noise images: the smallest square
        number of tiles that holds them, at most :data:`MAX_NOISE_IMAGE` pixels a side).

    Attributes
    ----------
    psf : ndarray, shape (2N, 2N)
        PSF of the imaging weights, peak 1 at ``[N, N]``.
    noise_rms : float
        Exact dirty-image noise RMS, Jy/beam.
    """

    def __init__(self, cfg: SimulationConfig, dec_rad: float, *, ra_rad: float = 0.0,
                 visibilities: bool = False, n_tiles: int = 1):
        if cfg.imaging.wgridding:
            raise ConfigError("imaging.wgridding", True,
                              "False for shear fields (the fast image path is exact only "
                              "without the w-term)")
        super().__init__(cfg.telescope, cfg.imaging, dec_rad=dec_rad, ra_rad=ra_rad)
        self.cfg = cfg
        self.n = n = cfg.imaging.image_size
        self.visibilities_wanted = bool(visibilities)
        self._tiles, self._next = None, 0
        self.tiler = None
        if not self.visibilities_wanted:
            pitch = n + NOISE_GAP
            per_side = min(max(1, math.ceil(math.sqrt(max(n_tiles, 1)))),
                           max(1, MAX_NOISE_IMAGE // pitch))
            self.tiler = self.imager.noise_tiler(big=per_side * pitch, gap=NOISE_GAP)

    def next_noise(self, rng: np.random.Generator) -> np.ndarray:
        """The noise of the next galaxy: an (N, N) tile, or (nrow, nchan) visibility noise."""
        if self.visibilities_wanted:
            return self.draw_noise(rng)
        if self._tiles is None or self._next == len(self._tiles):
            self._tiles = self.tiler.tiles(rng, self.tiler.tiles_per_image)
            self._next = 0
        tile = self._tiles[self._next]
        self._next += 1
        return tile

    def observe_galaxy(self, model: np.ndarray, noise: np.ndarray, *, source_id: int = 0,
                       catalogue: dict | None = None) -> tuple[Observation, float]:
        """The :class:`~radioshear.observation.Observation` of one lensed galaxy model and
        its exact visibility SNR (fast path; visibilities when the field makes them)."""
        return self.observe(model, noise, keep_visibilities=self.visibilities_wanted,
                            exact_snr="fourier", source_id=source_id, catalogue=catalogue)


@dataclasses.dataclass(frozen=True)
class FieldDraw:
    """What field ``field`` of a run draws before its galaxies (module docstring).

    Attributes
    ----------
    field : int
    gamma : (float, float)
        The field's shear.
    ra_rad, dec_rad : float
        Its pointing.
    streams : dict of str -> numpy.random.Generator
        ``galaxies`` and ``noise`` are still to be used.
    """

    field: int
    gamma: tuple[float, float]
    ra_rad: float
    dec_rad: float
    streams: dict


def draw_field(field: int, *, seed: int, cfg: SimulationConfig,
               shear_max: float) -> FieldDraw:
    """The shear and the pointing of field ``field`` (streams ``shear``, ``pointing``)."""
    streams = field_streams(seed, field)
    gamma = draw_shear(streams["shear"], shear_max)
    ra, dec = draw_pointing(streams["pointing"], cfg.population)
    return FieldDraw(field=field, gamma=gamma, ra_rad=ra, dec_rad=dec, streams=streams)


def field_members(draw: FieldDraw, cfg: SimulationConfig, *, per_field: int,
                  ring: int) -> Iterator[tuple[int, int, Galaxy]]:
    """``(unit, member, galaxy)`` of every ring member of the field, in order (stream
    ``galaxies``; each galaxy moved to the field's pointing)."""
    if per_field % ring:
        raise ConfigError("per_field", per_field, f"a multiple of ring = {ring}")
    for unit in range(per_field // ring):
        gal = draw_galaxy(draw.streams["galaxies"], cfg.population)
        gal = dataclasses.replace(gal, ra_rad=draw.ra_rad, dec_rad=draw.dec_rad)
        for member, g in enumerate(ring_members(gal, ring)):
            yield unit, member, g


def lensed_model(g: Galaxy, cfg: SimulationConfig, shear) -> np.ndarray:
    """The sky model of ``g`` lensed by ``shear``: (N, N) Jy/pixel on the imaging grid."""
    img = cfg.imaging
    return render_galaxy(g, image_size=img.image_size,
                         pixel_scale_arcsec=img.pixel_scale_arcsec, shear=shear)


def row_values(draw: FieldDraw, g: Galaxy, *, unit: int, member: int, sign: int,
               snr: float) -> dict:
    """The row values of one galaxy image (:func:`field_images`)."""
    gamma = draw.gamma
    return {"field": draw.field, "unit": unit, "member": member, "sign": sign,
            "gamma1": gamma[0], "gamma2": gamma[1], "flux_jy": g.flux_jy,
            "hlr_arcsec": g.hlr_arcsec, "sersic_n": g.sersic_n, "g1_int": g.g1,
            "g2_int": g.g2, "e_int": math.hypot(g.g1, g.g2), "snr": snr,
            "dec_rad": draw.dec_rad}


def field_images(field: int, *, seed: int, cfg: SimulationConfig, per_field: int,
                 ring: int = 2, protocol: str = "pairs", shear_max: float = 0.1,
                 visibilities: bool = False, timing: dict | None = None
                 ) -> Iterator[tuple[Observation, dict]]:
    """Every galaxy image of field ``field``, in the order unit, member, sign.

    Parameters
    ----------
    field, seed : int
        Field index and master seed (module docstring).
    cfg : SimulationConfig
    per_field : int
        Galaxies per field (a multiple of ``ring``); ``per_field / ring`` units.
    ring : int
        Orientations per unit (2: 90° rotated pairs).
    protocol : {"pairs", "paired-noise"}
    shear_max : float
        γ1, γ2 ~ U(-shear_max, shear_max).
    visibilities : bool
        Give each observation its visibilities (for visibility methods).
    timing : dict, optional
        Seconds spent are added under ``setup, render, image``.

    Yields
    ------
    observation : Observation
    values : dict
        The row values of the image: ``field, unit, member, sign, gamma1, gamma2, flux_jy,
        hlr_arcsec, sersic_n, g1_int, g2_int, e_int, snr, dec_rad``.
    """
    signs = signs_of(protocol)
    if per_field % ring:
        raise ConfigError("per_field", per_field, f"a multiple of ring = {ring}")
    t = timing if timing is not None else {}
    for key in ("setup", "render", "image"):
        t.setdefault(key, 0.0)
    t0 = time.perf_counter()
    draw = draw_field(field, seed=seed, cfg=cfg, shear_max=shear_max)
    gamma = draw.gamma
    pointing = FieldPointing(cfg, draw.dec_rad, ra_rad=draw.ra_rad,
                             visibilities=visibilities, n_tiles=per_field)
    t["setup"] += time.perf_counter() - t0
    n_signs, units = len(signs), per_field // ring
    for unit, member, g in field_members(draw, cfg, per_field=per_field, ring=ring):
        t1 = time.perf_counter()
        noise = pointing.next_noise(draw.streams["noise"])
        t["image"] += time.perf_counter() - t1
        for k, s in enumerate(signs):
            shear = (s * gamma[0], s * gamma[1])
            t1 = time.perf_counter()
            model = lensed_model(g, cfg, shear)
            t2 = time.perf_counter()
            sid = ((field * units + unit) * ring + member) * n_signs + k
            cat = {**dataclasses.asdict(g), "field": field, "unit": unit,
                   "member": member, "sign": s, "shear1": shear[0], "shear2": shear[1]}
            obs, snr = pointing.observe_galaxy(model, noise, source_id=sid, catalogue=cat)
            cat["snr"] = snr
            cat["noise_rms"] = pointing.noise_rms
            t3 = time.perf_counter()
            t["render"] += t2 - t1
            t["image"] += t3 - t2
            yield obs, row_values(draw, g, unit=unit, member=member, sign=s, snr=snr)
