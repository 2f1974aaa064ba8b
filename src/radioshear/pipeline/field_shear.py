r"""Shear from fields: M and C of lensfit with and without source separation (issue 16).

Protocol (``docs/field-shear.md``)
----------------------------------
Field ``k`` of a run with master seed ``S`` (:class:`FieldShearRun`):

* its shear ``γ_k = (γ1, γ2)``, each ``U(−shear_max, shear_max)``, from the ``"shear"``
  stream of :func:`~radioshear.simulate.seeds.field_streams` ``(S, k)``
  (:func:`~radioshear.simulate.fields.draw_shear`, as a shear run draws it), and the seed
  of its sky, one 63-bit integer from the ``"galaxies"`` stream of the same field;
* its sky, :func:`~radioshear.simulate.sky.draw_sky` of that seed (counts, positions,
  sizes, Sérsic indices, intrinsic shapes, one bright source at least), and its **twin**:
  the whole field rotated by 90° about the phase centre, ``(l, m) → (−m, l)`` and every
  intrinsic shape ``g_int → −g_int`` (:func:`rotated_sky`; flux, size, index and spectrum
  unchanged);
* each of the two lensed by ``+γ_k`` and by ``−γ_k`` (:func:`lensed_sky`): four skies,
  observed on the same rows with **the same visibility noise** (the ``"noise"`` stream of
  ``field_streams(sky seed, 0)``, as :func:`~radioshear.simulate.field_ms.observe_field`
  draws it);
* on each sky, lensfit (:func:`~radioshear.methods.lensfit.fit_field`) fits every source
  of flux ``≥ fit_flux_min_ujy`` (the catalogue a detection would hand over; the fainter
  ones stay in the data, unmodelled), at its true position, once per separation
  (:data:`SEPARATION_FITS`); and every weak-lensing galaxy (``flux ≥
  field.wl_flux_min_ujy``, ``FieldSky.is_wl``) is fitted **isolated**: the same galaxy at
  the same position with the same noise, ``data = noise + V_k`` (``V_k`` its own exact
  visibilities), by the same ``fit_field`` on that one source.

A weak-lensing galaxy of a field is one *unit* of the shear estimators
(:mod:`radioshear.shear.estimators`): ``ring = 2`` members (the field and its twin) at two
shear signs (``protocol = "paired-noise"``); :mod:`.field_shear_stats` turns the rows into
M and C.  Every field is a pure function of ``(run, k)``: the rows are the same bits for
any worker count or order.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import time

import numpy as np

from ..config import FieldConfig, SimulationConfig
from ..constants import ARCSEC_TO_RAD, UJY_TO_JY
from ..errors import ConfigError

__all__ = ["SEPARATION_FITS", "VARIANTS", "FieldShearRun", "field_draw", "rotated_sky",
           "lensed_sky", "nearest_neighbour_arcsec", "fit_kwargs", "measure_field_shear",
           "ROW_COLUMNS", "variant_columns", "run_field_shear", "field_shear_shard",
           "finished_fields", "read_field_rows", "run_identity", "subsky"]

#: ``fit_field`` keywords of each separation.  ``"none"``: each source fitted once on its
#: facet of the data as they are (no seed models, no sweeps: nothing subtracted);
#: ``"subtract"``: ``fit_field``'s default (round seed models found from the data, then
#: Gauss-Seidel sweeps, each source fitted on the residual of all the others).  Any other
#: name is passed on as ``fit_field(separation=NAME)`` where ``fit_field`` takes one.
SEPARATION_FITS = {"none": {"n_iter": 1, "auto_seed": False}, "subtract": {}}
#: The isolated fit's name among the variants.
ISOLATED = "isolated"
VARIANTS = (*SEPARATION_FITS, ISOLATED)

#: Columns shared by every variant (one row per weak-lensing galaxy image).
ROW_COLUMNS = ("field", "unit", "member", "sign", "gamma1", "gamma2", "g1_true", "g2_true",
               "g1_int", "g2_int", "e_int", "flux_jy", "hlr_arcsec", "sersic_n", "snr",
               "d_nn_arcsec", "l_rad", "m_rad")
#: Columns of each variant ``v``: ``e1_v``, ``e2_v``, ``e1_err_v``, ``e2_err_v``,
#: ``weight_v``, ``flag_v``, ``seconds_v``.
_VARIANT_FIELDS = ("e1", "e2", "e1_err", "e2_err", "weight", "flag", "seconds")


def variant_columns(variant: str) -> tuple[str, ...]:
    """The row columns of one variant (``e1_<variant>`` ...)."""
    return tuple(f"{f}_{variant}" for f in _VARIANT_FIELDS)


def _fit_field_takes_separation() -> bool:
    from ..methods.lensfit import fit_field

    return "separation" in inspect.signature(fit_field).parameters


def fit_kwargs(separation: str) -> dict:
    """``fit_field`` keywords of a separation (:data:`SEPARATION_FITS`).

    Raises
    ------
    ConfigError
        ``separations``: a name ``fit_field`` knows nothing of.
    """
    if separation in SEPARATION_FITS:
        return dict(SEPARATION_FITS[separation])
    if isinstance(separation, str) and _fit_field_takes_separation():
        return {"separation": separation}
    raise ConfigError("separations", separation,
                      f"names among {tuple(SEPARATION_FITS)} (or fit_field's separations)")


@dataclasses.dataclass(frozen=True, kw_only=True)
class FieldShearRun:
    """A field shear run (module docstring).

    Attributes
    ----------
    seed : int
        Master seed (≥ 0).
    n_fields : int
        Fields ``first_field ... first_field + n_fields − 1``.
    first_field : int
    config : SimulationConfig
        ``[telescope]`` (track, integration time, radiometer) and ``[population]`` priors.
    field : FieldConfig
        The sky of a field; ``wl_flux_min_ujy`` is the weak-lensing cut.
    shear_max : float
        ``γ1, γ2 ~ U(−shear_max, shear_max)``.
    fit_flux_min_ujy : float
        Sources at least this bright are handed to ``fit_field`` (µJy).
    separations : tuple of str
        :data:`SEPARATION_FITS` keys (or ``fit_field``'s own separation names).
    isolated : bool
        Also fit every weak-lensing galaxy alone.
    lensfit : dict
        :class:`~radioshear.methods.lensfit.LensFit` options.
    noise_free : bool
        No visibility noise (checks of the method's own bias, e.g. of the time sampling).
    """

    seed: int
    n_fields: int
    first_field: int = 0
    config: SimulationConfig = dataclasses.field(default_factory=SimulationConfig)
    field: FieldConfig = dataclasses.field(default_factory=FieldConfig)
    shear_max: float = 0.05
    fit_flux_min_ujy: float = 5.0
    separations: tuple = ("none", "subtract")
    isolated: bool = True
    lensfit: dict = dataclasses.field(default_factory=lambda: {"pixel_window": None})
    noise_free: bool = False

    def __post_init__(self):
        for name in ("seed", "n_fields", "first_field"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < (name == "n_fields"):
                raise ConfigError(f"field_shear.{name}", v,
                                  "an integer >= 1" if name == "n_fields" else
                                  "an integer >= 0")
        if not (isinstance(self.shear_max, (int, float)) and 0 < self.shear_max < 0.5):
            raise ConfigError("field_shear.shear_max", self.shear_max, "in (0, 0.5)")
        if not (isinstance(self.fit_flux_min_ujy, (int, float))
                and 0 < self.fit_flux_min_ujy <= self.field.wl_flux_min_ujy):
            raise ConfigError("field_shear.fit_flux_min_ujy", self.fit_flux_min_ujy,
                              "in (0, field.wl_flux_min_ujy]: every weak-lensing galaxy "
                              "is fitted")
        if not isinstance(self.separations, tuple) or len(set(self.separations)) != len(
                self.separations):
            raise ConfigError("field_shear.separations", self.separations,
                              "a tuple of distinct names")
        for s in self.separations:
            fit_kwargs(s)
        if not self.separations and not self.isolated:
            raise ConfigError("field_shear.separations", self.separations,
                              "at least one separation (or isolated=True)")

    @property
    def variants(self) -> tuple[str, ...]:
        return (*self.separations, *((ISOLATED,) if self.isolated else ()))

    @property
    def fields(self) -> range:
        return range(self.first_field, self.first_field + self.n_fields)

    def method(self):
        from ..methods.lensfit import LensFit

        return LensFit(**self.lensfit)


def field_draw(seed: int, k: int, shear_max: float) -> tuple[tuple[float, float], int]:
    """``(γ_k, sky seed)`` of field ``k`` (module docstring)."""
    from ..simulate.fields import draw_shear
    from ..simulate.seeds import field_streams

    streams = field_streams(seed, k)
    gamma = draw_shear(streams["shear"], shear_max)
    return gamma, int(streams["galaxies"].integers(0, 2**63 - 1))


def _replace(sky, **arrays):
    return dataclasses.replace(sky, **arrays)


def rotated_sky(sky):
    """The twin of ``sky``: rotated by 90° about the phase centre (module docstring).

    ``(l, m) → (−m, l)`` and ``g_int → −g_int`` (a 90° rotation of a shape,
    :func:`radioshear.conventions.rotate_g`, exactly); the observed shapes are the rotated
    intrinsic ones lensed by the same ``sky.gamma``.  Everything else is unchanged.

    Parameters
    ----------
    sky : FieldSky

    Returns
    -------
    FieldSky
    """
    from ..conventions import lm_to_radec
    from ..simulate.sky import compose_shear

    l_, m_ = -sky.m, sky.l.copy()
    ra, dec = lm_to_radec(l_, m_, sky.ra0_rad, sky.dec0_rad)
    g1_int, g2_int = -sky.g1_int, -sky.g2_int
    g1, g2 = compose_shear(g1_int, g2_int, *sky.gamma)
    return _replace(sky, l=l_, m=m_, ra_rad=ra, dec_rad=dec, g1_int=g1_int, g2_int=g2_int,
                    g1=g1, g2=g2)


def lensed_sky(sky, gamma):
    """``sky`` with its intrinsic shapes lensed by ``gamma`` instead (same positions)."""
    from ..simulate.sky import compose_shear

    g = (float(gamma[0]), float(gamma[1]))
    g1, g2 = compose_shear(sky.g1_int, sky.g2_int, *g)
    return _replace(sky, gamma=g, g1=g1, g2=g2)


def subsky(sky, index):
    """The sources ``index`` of ``sky`` alone (a :class:`FieldSky` of those rows)."""
    arrays = {f.name: getattr(sky, f.name)[index] for f in dataclasses.fields(sky)
              if isinstance(getattr(sky, f.name), np.ndarray)}
    return _replace(sky, **arrays)


def nearest_neighbour_arcsec(sky) -> np.ndarray:
    """Distance of each source to the nearest other source of ``sky``, arcsec, (n,).

    In the tangent plane (``hypot(Δl, Δm)``; over a field of a few arcminutes this is the
    angle to 1e-7).  Infinite for a lone source.
    """
    from scipy.spatial import cKDTree

    pts = np.stack([sky.l, sky.m], axis=1)
    if len(pts) < 2:
        return np.full(len(pts), math.inf)
    d, _ = cKDTree(pts).query(pts, k=2)
    return d[:, 1] / ARCSEC_TO_RAD


def _results(results) -> dict:
    return {"e1": np.array([r.e1 for r in results], float),
            "e2": np.array([r.e2 for r in results], float),
            "e1_err": np.array([r.e1_err for r in results], float),
            "e2_err": np.array([r.e2_err for r in results], float),
            "weight": np.array([r.weight for r in results], float),
            "flag": np.array([r.flag for r in results], np.int64),
            "seconds": np.array([r.seconds for r in results], float)}


def _observe(run: FieldShearRun, sky, noise, fitted, wl, separations):
    """Fits of one of a field's four skies: every separation on the field, and each
    weak-lensing galaxy isolated (module docstring).  Returns ``{variant: columns}``
    (each over ``wl``) and each weak-lensing galaxy's model SNR."""
    from ..methods.lensfit import fit_field
    from ..observation import Visibilities
    from ..simulate.field_ms import predict_field
    from ..telescope import instrument

    tel, method = run.config.telescope, run.method()
    inst = instrument(tel)
    cov, sigma = inst.coverage(sky.dec0_rad), inst.sigma_rows()

    def vis_of(model):
        return Visibilities(uvw_m=cov.uvw_m, freq_hz=np.asarray(inst.freq_hz, float),
                            vis=model + noise, sigma=sigma, ant1=cov.ant1, ant2=cov.ant2,
                            time_s=cov.time_s)

    rest = np.setdiff1d(np.arange(sky.n_sources), wl)
    total = predict_field(subsky(sky, rest), tel, beam=run.field.beam, nthreads=1)
    iso, snr = [], np.zeros(len(wl))
    lm = np.stack([sky.l, sky.m], axis=1)
    for j, k in enumerate(wl):
        own = predict_field(subsky(sky, [k]), tel, beam=run.field.beam, nthreads=1)
        total += own
        snr[j] = math.sqrt(float(np.sum(np.abs(own) ** 2 / (sigma[:, None] ** 2))))
        if run.isolated:
            iso.extend(fit_field(vis_of(own), lm[[k]], method=method, extras=False))
    out = {ISOLATED: _results(iso)} if run.isolated else {}
    where = np.searchsorted(fitted, wl)
    vis = vis_of(total)
    for sep in separations:
        res = fit_field(vis, lm[fitted], method=method, extras=False, **fit_kwargs(sep))
        out[sep] = _results([res[i] for i in where])
    return out, snr


def measure_field_shear(run: FieldShearRun, k: int) -> dict:
    """The rows of field ``k``: one per weak-lensing galaxy image (module docstring).

    Returns
    -------
    dict of str -> ndarray
        :data:`ROW_COLUMNS` and :func:`variant_columns` of each of ``run.variants``, rows
        ordered by (member, sign, galaxy); ``n_sources``, ``n_fitted``, ``n_wl`` and
        ``seconds`` (wall, the whole field) as 1-element arrays.
    """
    from ..observation import draw_noise
    from ..simulate.seeds import field_streams
    from ..simulate.sky import draw_sky
    from ..telescope import instrument

    t0 = time.perf_counter()
    gamma, sky_seed = field_draw(run.seed, k, run.shear_max)
    base = draw_sky(run.field, run.config.population, seed=sky_seed, gamma=gamma)
    inst = instrument(run.config.telescope)
    noise = draw_noise(field_streams(sky_seed, 0)["noise"], inst.sigma_rows(),
                       len(inst.freq_hz))
    if run.noise_free:
        noise[:] = 0.0
    fitted = np.flatnonzero(base.flux_jy >= run.fit_flux_min_ujy * UJY_TO_JY)
    wl = np.flatnonzero(base.is_wl)
    d_nn = nearest_neighbour_arcsec(base)[wl]
    cols = {c: [] for c in ROW_COLUMNS}
    cols.update({c: [] for v in run.variants for c in variant_columns(v)})
    for member, sky0 in enumerate((base, rotated_sky(base))):
        for sign in (1, -1):
            sky = lensed_sky(sky0, (sign * gamma[0], sign * gamma[1]))
            fits, snr = _observe(run, sky, noise, fitted, wl, run.separations)
            shared = {"field": np.full(len(wl), k), "unit": np.arange(len(wl)),
                      "member": np.full(len(wl), member), "sign": np.full(len(wl), sign),
                      "gamma1": np.full(len(wl), gamma[0]),
                      "gamma2": np.full(len(wl), gamma[1]),
                      "g1_true": sky.g1[wl], "g2_true": sky.g2[wl],
                      "g1_int": sky.g1_int[wl], "g2_int": sky.g2_int[wl],
                      "e_int": np.hypot(sky.g1_int[wl], sky.g2_int[wl]),
                      "flux_jy": sky.flux_jy[wl], "hlr_arcsec": sky.hlr_arcsec[wl],
                      "sersic_n": sky.sersic_n[wl], "snr": snr, "d_nn_arcsec": d_nn,
                      "l_rad": sky.l[wl], "m_rad": sky.m[wl]}
            for c, v in shared.items():
                cols[c].append(np.asarray(v))
            for v, res in fits.items():
                for f, c in zip(_VARIANT_FIELDS, variant_columns(v), strict=True):
                    cols[c].append(res[f])
    out = {c: np.concatenate(v) for c, v in cols.items()}
    out.update({"n_sources": np.array([base.n_sources]), "n_fitted": np.array([len(fitted)]),
                "n_wl": np.array([len(wl)]),
                "seconds": np.array([time.perf_counter() - t0])})
    return out


def run_identity(run: FieldShearRun) -> str:
    """What a field's shard is made from (everything but the fields' range), a sha256."""
    from ..io.tables import part_identity

    doc = dataclasses.asdict(run)
    for key in ("n_fields", "first_field"):
        doc.pop(key)
    return part_identity(kind="field-shear", **doc)


def _shard_done(path, k: int, identity: str) -> bool:
    from ..io.shear_run import shard_ok

    try:
        with np.load(path) as z:
            n = int(z["field"].shape[0])
    except (OSError, ValueError, KeyError, EOFError):
        return False
    return shard_ok(path, [k], n, identity=identity)


def field_shear_shard(run: FieldShearRun, k: int, out: str) -> int:
    """Measure field ``k`` into ``out/shards/shard-KKKKK.npz`` (skipped when a complete
    shard of the same run is there); returns ``k``."""
    from ..io.shear_run import shard_path, write_shard

    path, identity = shard_path(out, k), run_identity(run)
    if path.exists() and _shard_done(path, k, identity):
        return k
    c0 = time.process_time()
    rows = measure_field_shear(run, k)
    n = len(rows["field"])
    timing = {"total": float(rows.pop("seconds")[0]), "cpu": time.process_time() - c0}
    for key in ("n_sources", "n_fitted", "n_wl"):
        timing[key] = float(rows.pop(key)[0])
    write_shard(path, [k], timing, {c: np.asarray(v)[:n] for c, v in rows.items()},
                identity=identity)
    return k


def run_field_shear(run: FieldShearRun, out, *, workers: int = 1, progress: bool = True
                    ) -> tuple[dict, dict]:
    """Every field of ``run`` (resumable: finished fields are kept), then its rows.

    Parameters
    ----------
    run : FieldShearRun
    out : str or Path
        Folder of the shards (``out/shards``).
    workers : int
        Local Dask workers (1: in this process); the rows do not depend on it.
    progress : bool

    Returns
    -------
    rows : dict of str -> ndarray
        Every field's rows (:func:`measure_field_shear`), fields in order.
    timing : dict
        Seconds and counts summed over the fields (``total``, ``cpu``, ``n_sources``,
        ``n_fitted``, ``n_wl``).
    """
    from .executor import run_tasks

    tasks = [(run, k, str(out)) for k in run.fields]
    run_tasks(field_shear_shard, tasks, workers=workers, progress=progress, desc="fields",
              unit="field")
    return read_field_rows(run, out, run.fields)


def finished_fields(run: FieldShearRun, out) -> list[int]:
    """The fields of ``run`` whose shard under ``out`` is complete (e.g. of a run stopped
    early: its M and C can be summarised on those fields alone)."""
    from ..io.shear_run import shard_path

    ident = run_identity(run)
    return [k for k in run.fields
            if shard_path(out, k).exists() and _shard_done(shard_path(out, k), k, ident)]


def read_field_rows(run: FieldShearRun, out, fields) -> tuple[dict, dict]:
    """The rows and summed timings of the finished ``fields`` of ``run`` under ``out``."""
    from ..io.shear_run import read_shards, shard_path

    columns = list(ROW_COLUMNS) + [c for v in run.variants for c in variant_columns(v)]
    parts, timing = read_shards([shard_path(out, k) for k in fields], columns)
    return {c: np.concatenate([p[c] for p in parts]) for c in columns}, timing
