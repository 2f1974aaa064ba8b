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
    right ascension uniform in ``[0, 2π)``.
``galaxies``
    One :func:`~radioshear.population.draw_galaxy` per *unit* (below); its own position is
    replaced by the field's pointing.
``noise``
    Image methods: the big noise images of the field's
    :class:`~radioshear.imaging.NoiseTiler`, one after another, tiles taken in row-major
    order.  Visibility methods: one :func:`~radioshear.observation.draw_noise` per galaxy.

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
:class:`FieldImager` builds, once per field, the imaging weights, the 2N×2N PSF, the
natural-weight lag PSF ``Q`` and a noise source.  A galaxy's dirty image is the model
convolved with the PSF (exact, as :class:`~radioshear.imaging.PSFConvolver`) plus noise;
its visibility SNR ``sqrt(Σ|V|²/σ²)`` is exact without predicting visibilities:
``Σ|V|²/σ² = Σ_Δ A(Δ) Q(Δ) = Σ_k |M̂_k|² Q̂_k / L²`` (``A`` the model's autocorrelation,
``M̂`` its zero-padded L = 2N transform, which the convolution computes anyway; the same
number as :func:`~radioshear.observation.simulate.snr_from_lag_psf`).  Image methods get
noise tiles cut from big noise images of the pointing; visibility methods
(``needs_visibilities``) get model visibilities predicted with the field's NUFFT plan, their
own visibility noise, and the dirty image of that noise (no tiles).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import scipy.fft

from ..config import SimulationConfig
from ..constants import DEG_TO_RAD
from ..conventions import rotate_g
from ..errors import ConfigError
from ..population import Galaxy, draw_galaxy, render_galaxy

__all__ = ["PROTOCOLS", "FIELD_STREAMS", "ROW_COLUMNS", "field_streams", "draw_shear",
           "draw_pointing", "ring_members", "FieldImager", "simulate_field", "signs_of"]

PROTOCOLS = ("pairs", "paired-noise")
FIELD_STREAMS = ("shear", "pointing", "galaxies", "noise")
#: Largest side of one big noise image, pixels (the simulator's default, docs/simulator.md).
MAX_NOISE_IMAGE = 3072
#: Guard pixels between noise tiles.
NOISE_GAP = 32

#: Per-image columns returned by :func:`simulate_field` (and stored in shards).
ROW_COLUMNS = {
    "field": np.int64,  # field index
    "unit": np.int64,  # unit (drawn galaxy) index within the field
    "member": np.int64,  # ring member j (rotation j π / ring)
    "sign": np.int64,  # +1: lensed by +γ, -1: by -γ (paired-noise only)
    "gamma1": np.float64,  # the field's shear γ (the applied shear is sign × γ)
    "gamma2": np.float64,
    "e1": np.float64,  # measured ellipticity (reduced shear), NaN when flagged
    "e2": np.float64,
    "weight": np.float64,  # the method's shear weight (0 when flagged)
    "flag": np.int64,  # radioshear.errors.Flag bits
    "flux_jy": np.float64,  # true flux, Jy
    "hlr_arcsec": np.float64,
    "sersic_n": np.float64,
    "g1_int": np.float64,  # intrinsic ellipticity of this member (after rotation)
    "g2_int": np.float64,
    "e_int": np.float64,  # |g_int|
    "snr": np.float64,  # visibility SNR sqrt(Σ|V|²/σ²) of the noiseless lensed model
    "dec_rad": np.float64,  # the field's pointing
    "seconds": np.float64,  # wall time of the method's measure()
}


def signs_of(protocol: str) -> tuple[int, ...]:
    """Shear signs simulated per galaxy: ``(1,)`` for pairs, ``(1, -1)`` for paired-noise."""
    if protocol not in PROTOCOLS:
        raise ConfigError("--protocol", protocol, f"one of {PROTOCOLS}")
    return (1,) if protocol == "pairs" else (1, -1)


def field_streams(seed: int, field: int) -> dict[str, np.random.Generator]:
    """The independent generators of field ``field`` (keys :data:`FIELD_STREAMS`)."""
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(field),))
    return {name: np.random.default_rng(child)
            for name, child in zip(FIELD_STREAMS, ss.spawn(len(FIELD_STREAMS)), strict=True)}


def draw_shear(rng: np.random.Generator, shear_max: float) -> tuple[float, float]:
    """``(γ1, γ2)``, each ``~ U(-shear_max, shear_max)``."""
    g = rng.uniform(-shear_max, shear_max, size=2)
    return float(g[0]), float(g[1])


def draw_pointing(rng: np.random.Generator, population) -> tuple[float, float]:
    """``(ra, dec)`` in radians: ``sin δ`` uniform in the population's declination range."""
    s_lo = math.sin(population.dec_min_deg * DEG_TO_RAD)
    s_hi = math.sin(population.dec_max_deg * DEG_TO_RAD)
    dec = float(np.arcsin(rng.uniform(s_lo, s_hi)))
    ra = float(rng.uniform(0.0, 2.0 * np.pi))
    return ra, dec


def ring_members(gal: Galaxy, ring: int) -> list[Galaxy]:
    """The ``ring`` rotated copies of ``gal``: member j rotated by ``j π / ring``.

    Only the intrinsic ellipticity changes (g → g e^{2iφ_j}); ``ring = 2`` gives g and -g.
    """
    out = []
    for j in range(ring):
        g1, g2 = rotate_g(gal.g1, gal.g2, j * np.pi / ring)
        out.append(dataclasses.replace(gal, g1=float(g1), g2=float(g2)))
    return out


class FieldImager:
    """Everything about one pointing that all of a field's galaxies share.

    Parameters
    ----------
    cfg : SimulationConfig
    dec_rad : float
        Declination of the pointing (phase centre), radians.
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

    def __init__(self, cfg: SimulationConfig, dec_rad: float, *, visibilities: bool = False,
                 n_tiles: int = 1):
        from ..imaging import NoiseTiler, imaging_weights, noise_rms
        from ..imaging.gridder import PointingGridder
        from ..observation.simulate import instrument

        img = cfg.imaging
        if img.wgridding:
            raise ConfigError("imaging.wgridding", True,
                              "False for shear fields (the fast image path is exact only "
                              "without the w-term)")
        self.cfg = cfg
        self.n = n = img.image_size
        self.dec_rad = float(dec_rad)
        inst = instrument(cfg.telescope)
        cov = inst.coverage(self.dec_rad)
        sigma = inst.sigma_rows()
        pix = img.pixel_scale_rad
        weights = imaging_weights(cov.uvw_m, inst.freq_hz, sigma, weighting=img.weighting,
                                  robust=img.robust, n=n, pixel_scale_rad=pix)
        natural = np.broadcast_to((1.0 / sigma**2)[:, None], weights.shape)
        gr = PointingGridder(cov.uvw_m, inst.freq_hz, n=n, pixel_scale_rad=pix,
                             epsilon=img.epsilon)
        psf_w, q_natural = gr.psf_pair(weights, natural)
        self.wsum = float(weights.sum())
        self.psf = psf_w / self.wsum
        self.noise_rms = noise_rms(weights, sigma)
        self._psf_ft = scipy.fft.rfft2(scipy.fft.ifftshift(self.psf), workers=1)
        # Q is even, so its transform is real; rfft bins other than the first and the
        # Nyquist column stand for two bins of the full spectrum
        q_ft = scipy.fft.rfft2(scipy.fft.ifftshift(q_natural), workers=1).real
        q_ft[:, 1:n] *= 2.0
        self._q_ft = q_ft / (2 * n) ** 2
        self.visibilities = bool(visibilities)
        self._tiles, self._next = None, 0
        if self.visibilities:
            self._gridder, self._cov, self._sigma, self._weights = gr, cov, sigma, weights
            self._freq = inst.freq_hz
            self.tiler = None
        else:
            pitch = n + NOISE_GAP
            per_side = min(max(1, math.ceil(math.sqrt(max(n_tiles, 1)))),
                           max(1, MAX_NOISE_IMAGE // pitch))
            self.tiler = NoiseTiler(cov.uvw_m, inst.freq_hz, weights, sigma, tile=n,
                                    pixel_scale_rad=pix, big=per_side * pitch, gap=NOISE_GAP)

    def model_dirty_and_snr(self, model: np.ndarray) -> tuple[np.ndarray, float]:
        """Noiseless dirty image (Jy/beam) of ``model`` (Jy/pixel, (N, N)) and its SNR."""
        n = self.n
        ft = scipy.fft.rfft2(model, s=(2 * n, 2 * n), workers=1)
        dirty = scipy.fft.irfft2(ft * self._psf_ft, s=(2 * n, 2 * n), workers=1)[:n, :n]
        p = ft.real * ft.real + ft.imag * ft.imag
        snr2 = float(np.sum(p * self._q_ft))
        return np.ascontiguousarray(dirty), math.sqrt(max(snr2, 0.0))

    def next_noise(self, rng: np.random.Generator):
        """The noise of the next galaxy: an (N, N) tile, or (nrow, nchan) visibility noise."""
        if self.visibilities:
            from ..observation.simulate import draw_noise

            return draw_noise(rng, self._sigma, len(self._freq))
        if self._tiles is None or self._next == len(self._tiles):
            self._tiles = self.tiler.tiles(rng, self.tiler.tiles_per_image)
            self._next = 0
        tile = self._tiles[self._next]
        self._next += 1
        return tile

    def observe(self, model: np.ndarray, noise, *, source_id: int = 0, ra_rad: float = 0.0,
                catalogue: dict | None = None):
        """The :class:`~radioshear.observation.Observation` of one lensed galaxy model.

        Returns
        -------
        observation : Observation
        snr : float
            Exact visibility SNR of the noiseless model.
        """
        from ..observation.record import Observation, Visibilities

        dirty, snr = self.model_dirty_and_snr(model)
        vis = None
        if self.visibilities:
            gr = self._gridder
            model_vis = gr.predict(model)
            dirty = dirty + gr.image(noise, self._weights) / self.wsum
            cov = self._cov
            vis = Visibilities(uvw_m=cov.uvw_m, freq_hz=self._freq, vis=model_vis + noise,
                               sigma=self._sigma, weight=self._weights, ant1=cov.ant1,
                               ant2=cov.ant2, time_s=cov.time_s, model=model_vis)
        else:
            dirty = dirty + noise
        obs = Observation(source_id=source_id, dirty=dirty, psf=self.psf,
                          pixel_scale_arcsec=self.cfg.imaging.pixel_scale_arcsec,
                          ra_rad=ra_rad, dec_rad=self.dec_rad, noise_rms=self.noise_rms,
                          true_image=model, visibilities=vis, catalogue=catalogue)
        return obs, snr


def simulate_field(field: int, *, seed: int, cfg: SimulationConfig, method, per_field: int,
                   ring: int = 2, protocol: str = "pairs", shear_max: float = 0.1,
                   timing: dict | None = None) -> dict[str, np.ndarray]:
    """Simulate and measure every galaxy image of field ``field``.

    Parameters
    ----------
    field, seed : int
        Field index and master seed (module docstring).
    cfg : SimulationConfig
    method : ShapeMethod
        An instance (``radioshear.methods.get_method``); visibility methods get visibilities.
    per_field : int
        Galaxies per field (a multiple of ``ring``); ``per_field / ring`` units.
    ring : int
        Orientations per unit (2: 90°-rotated pairs).
    protocol : {"pairs", "paired-noise"}
    shear_max : float
        γ1, γ2 ~ U(-shear_max, shear_max).
    timing : dict, optional
        Seconds spent are added under ``setup, render, image, measure``.

    Returns
    -------
    dict of ndarray
        One entry per :data:`ROW_COLUMNS` key, shape ``(per_field * len(signs),)``, in the
        order unit, member, sign.
    """
    signs = signs_of(protocol)
    if per_field % ring:
        raise ConfigError("--per-field", per_field, f"a multiple of --ring = {ring}")
    t = {"setup": 0.0, "render": 0.0, "image": 0.0, "measure": 0.0}
    t0 = time.perf_counter()
    streams = field_streams(seed, field)
    gamma = draw_shear(streams["shear"], shear_max)
    ra, dec = draw_pointing(streams["pointing"], cfg.population)
    imager = FieldImager(cfg, dec, visibilities=bool(method.needs_visibilities),
                         n_tiles=per_field)
    img = cfg.imaging
    rows = {k: [] for k in ROW_COLUMNS}
    t["setup"] += time.perf_counter() - t0
    n_signs = len(signs)
    # image methods that measure in batches (DeepShape) get up to batch_size images at once
    batch = 1 if method.needs_visibilities else max(1, int(getattr(method, "batch_size", 1)))
    pending: list = []

    def flush():
        t3 = time.perf_counter()
        results = method.measure_many([obs for obs, _ in pending])
        t["measure"] += time.perf_counter() - t3
        for (_, vals), res in zip(pending, results, strict=True):
            vals.update(e1=res.e1, e2=res.e2, weight=res.weight, flag=res.flag,
                        seconds=res.seconds)
            for key in ROW_COLUMNS:
                rows[key].append(vals[key])
        pending.clear()

    for unit in range(per_field // ring):
        gal = draw_galaxy(streams["galaxies"], cfg.population)
        gal = dataclasses.replace(gal, ra_rad=ra, dec_rad=dec)
        for member, g in enumerate(ring_members(gal, ring)):
            t1 = time.perf_counter()
            noise = imager.next_noise(streams["noise"])
            t["image"] += time.perf_counter() - t1
            for k, s in enumerate(signs):
                shear = (s * gamma[0], s * gamma[1])
                t1 = time.perf_counter()
                model = render_galaxy(g, image_size=img.image_size,
                                      pixel_scale_arcsec=img.pixel_scale_arcsec, shear=shear)
                t2 = time.perf_counter()
                sid = ((field * (per_field // ring) + unit) * ring + member) * n_signs + k
                cat = {**dataclasses.asdict(g), "field": field, "unit": unit,
                       "member": member, "sign": s, "shear1": shear[0], "shear2": shear[1]}
                obs, snr = imager.observe(model, noise, source_id=sid, ra_rad=ra,
                                          catalogue=cat)
                cat["snr"] = snr
                cat["noise_rms"] = imager.noise_rms
                t3 = time.perf_counter()
                t["render"] += t2 - t1
                t["image"] += t3 - t2
                pending.append((obs, {
                    "field": field, "unit": unit, "member": member, "sign": s,
                    "gamma1": gamma[0], "gamma2": gamma[1], "flux_jy": g.flux_jy,
                    "hlr_arcsec": g.hlr_arcsec, "sersic_n": g.sersic_n, "g1_int": g.g1,
                    "g2_int": g.g2, "e_int": math.hypot(g.g1, g.g2), "snr": snr,
                    "dec_rad": dec}))
                if len(pending) >= batch:
                    flush()
    if pending:
        flush()
    if timing is not None:
        for key, v in t.items():
            timing[key] = timing.get(key, 0.0) + v
    return {k: np.asarray(v, dtype=ROW_COLUMNS[k]) for k, v in rows.items()}
