"""Run objects: everything one pipeline run needs, frozen and validated on construction.

A run object is what the public entry points take (``simulate_dataset(run)``,
``run_shear(run)``, ``run_bench(run)``) and what their tasks carry to the workers (a run
pickles), so every parameter can be followed from where it is given to where it is used.
Invalid values raise :class:`~radioshear.errors.ConfigError` naming the field
(``ConfigError("per_field", 5, ...)``); the command line maps field names to its flags.

Each run has the execution settings ``workers`` (local Dask worker processes; 1 runs in
this process), ``scheduler`` (address of an existing Dask scheduler, overrides
``workers``) and ``progress`` (a progress bar on stderr); they never change a result.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from ..config import SimulationConfig
from ..errors import ConfigError
from .executor import AUTO, resolve_shard_size

__all__ = ["SimulationRun", "ShearRun", "BenchRun", "MAX_IMAGES"]

#: Galaxy images of a shear run refused up front: more cannot finish.
MAX_IMAGES = 10**9


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _check_int(name: str, value, lo: int) -> None:
    if not (_is_int(value) and value >= lo):
        raise ConfigError(name, value, "a non-negative integer" if lo == 0
                          else f"an integer >= {lo}")


def _check_common(run) -> None:
    """Validate (and normalise) the fields every run has."""
    if run.config is None:
        object.__setattr__(run, "config", SimulationConfig())
    if not isinstance(run.config, SimulationConfig):
        raise ConfigError("config", run.config, "a SimulationConfig")
    if not isinstance(run.out, Path):
        if not isinstance(run.out, (str, Path)) or not str(run.out):
            raise ConfigError("out", run.out, "a directory path")
        object.__setattr__(run, "out", Path(run.out))
    _check_int("workers", run.workers, 1)
    if run.scheduler is not None and not isinstance(run.scheduler, str):
        raise ConfigError("scheduler", run.scheduler, "a Dask scheduler address")


def _check_method(name: str, method) -> None:
    from ..methods import available_methods

    if not (isinstance(method, str) and method in available_methods()):
        raise ConfigError(name, method, f"one of {', '.join(available_methods())}")


def _check_options(name: str, options) -> dict:
    if options is None:
        return {}
    if not isinstance(options, dict) or not all(isinstance(k, str) for k in options):
        raise ConfigError(name, options, "a mapping of option names to values")
    return dict(options)


def _check_calibration(run) -> None:
    """``calibration`` is known, and the run's method and data path can carry it."""
    from ..methods.registry import method_class
    from .fields import CALIBRATIONS, resolve_vis_path

    if run.calibration not in CALIBRATIONS:
        raise ConfigError("calibration", run.calibration, f"one of {CALIBRATIONS}")
    product_methods = ("moments",) if run.calibration == "fpfs" else \
        ("moments", "lensfit", "supercals", "deepshape")
    if run.calibration in ("metacal", "fpfs") and run.method not in product_methods:
        raise ConfigError("calibration", run.calibration,
                          f"a method of {product_methods} (the estimators on the "
                          "metacalibration product: adaptive moments, FPFS AnaCal's, "
                          "lensfit's fit to its cells, SuperCALS' REGAUSS, DeepShape)")
    if run.calibration == "self" and resolve_vis_path(run.vis_path,
                                                      method_class(run.method)) != "cells":
        raise ConfigError("calibration", run.calibration,
                          "'none' for this method and vis_path (self-calibration runs on "
                          "the fast visibility path: lensfit with vis_path 'auto' or "
                          "'cells')")


@dataclasses.dataclass(frozen=True, kw_only=True)
class SimulationRun:
    """A dataset simulation (:func:`radioshear.pipeline.simulate_dataset`).

    Parameters
    ----------
    out : path
        Dataset directory (created).  If it holds a dataset made with the same ``n, seed,
        shard_size, config, path, store_visibilities``, the run resumes.
    n : int
        Number of sources, >= 1.
    seed : int
        Master seed, >= 0.
    config : SimulationConfig, optional
        Default ``SimulationConfig()``.
    shard_size : int
        Sources per shard file (and per task), >= 1.
    path : {"fast", "visibility"}
        Imaging path of :func:`radioshear.observation.observe` (same images to ~1e-9).
    store_visibilities : bool
        Store raw visibilities in the shards (~80 MB per source at full size).
    overwrite : bool
        Replace a dataset in ``out`` made with other parameters.
    workers, scheduler, progress
        Execution (module docstring).
    """

    out: Path
    n: int
    seed: int = 0
    config: SimulationConfig | None = None
    shard_size: int = 32
    path: str = "fast"
    store_visibilities: bool = False
    overwrite: bool = False
    workers: int = 1
    scheduler: str | None = None
    progress: bool = True

    def __post_init__(self):
        from ..simulate import PATHS

        _check_common(self)
        _check_int("n", self.n, 1)
        _check_int("seed", self.seed, 0)
        _check_int("shard_size", self.shard_size, 1)
        if self.path not in PATHS:
            raise ConfigError("path", self.path, f"one of {PATHS}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class ShearRun:
    """A shear-recovery experiment (:func:`radioshear.pipeline.shear.run_shear`).

    Parameters
    ----------
    out : path
        Output directory; an existing run with the same parameters resumes, one with other
        parameters is refused unless ``overwrite``.
    method : str
        Registry name of the shape method.
    method_options : dict, optional
        Keyword arguments of the method's constructor.
    n_fields : int
        Shear fields, >= 1.
    per_field : int
        Galaxies per field, a positive multiple of ``ring``.
    seed : int
        Master seed, >= 0.
    protocol : {"pairs", "paired-noise"}
        ``pairs``: +γ only; ``paired-noise``: +γ and −γ with the same galaxies and noise.
    ring : int
        Orientations per drawn galaxy, >= 2 (2: 90° pairs).
    shear_max : float
        γ1, γ2 ~ U(−shear_max, shear_max) per field, 0 < shear_max < 1.
    config : SimulationConfig, optional
        ``imaging.wgridding`` must be false (the fast image path).
    vis_path : {"auto", "cells", "full"}
        How a visibility method gets its data (:data:`radioshear.pipeline.fields.VIS_PATHS`;
        ``"auto"``: its fast path when it has one).  Image methods ignore it.
    calibration : {"none", "self", "metacal", "fpfs"}
        ``"self"``: every image self-calibrated (:mod:`radioshear.calibration.selfcal`;
        visibility methods with a fast path, on it), the shear divided by the mean
        response; ``"metacal"`` / ``"fpfs"`` (method ``"moments"``): every image
        measured on the metacalibration product by adaptive moments with its metacal
        response, or by AnaCal's FPFS with its analytic one
        (:func:`~radioshear.pipeline.fields.measure_field_product`; use a small
        ``shear_max``, e.g. 0.02: the response is not linear to 1e-3 over ±0.1).
        shear.json then also reports the uncalibrated M and C of the same rows.
    shard_size : int or "auto"
        Fields per shard (and per task), >= 1; ``"auto"``: resolved when the run starts
        (:func:`~radioshear.pipeline.executor.resolve_shard_size`: the size a resumed run
        recorded, else 16 shards per worker), and the manifest records the resolved size.
    n_boot : int
        Bootstrap resamples (fields, and units), >= 2.
    overwrite : bool
        Replace a run in ``out`` made with other parameters.
    plots : bool
        Write the selection-curve and field-fit figures.
    workers, scheduler, progress
        Execution (module docstring).
    """

    out: Path
    method: str
    n_fields: int
    per_field: int
    method_options: dict | None = None
    seed: int = 0
    protocol: str = "pairs"
    ring: int = 2
    shear_max: float = 0.1
    config: SimulationConfig | None = None
    vis_path: str = "auto"
    calibration: str = "none"
    shard_size: int | str = 1
    n_boot: int = 1000
    overwrite: bool = False
    plots: bool = True
    workers: int = 1
    scheduler: str | None = None
    progress: bool = True

    def __post_init__(self):
        from ..simulate.fields import PROTOCOLS

        _check_common(self)
        _check_method("method", self.method)
        object.__setattr__(self, "method_options",
                           _check_options("method_options", self.method_options))
        _check_int("n_fields", self.n_fields, 1)
        _check_int("ring", self.ring, 2)
        if not (_is_int(self.per_field) and self.per_field >= self.ring
                and self.per_field % self.ring == 0):
            raise ConfigError("per_field", self.per_field,
                              f"a positive multiple of the ring size {self.ring} (galaxies come in "
                              f"rotated {'pairs' if self.ring == 2 else 'rings'})")
        _check_int("seed", self.seed, 0)
        if self.protocol not in PROTOCOLS:
            raise ConfigError("protocol", self.protocol, f"one of {PROTOCOLS}")
        from .fields import VIS_PATHS

        if self.vis_path not in VIS_PATHS:
            raise ConfigError("vis_path", self.vis_path, f"one of {VIS_PATHS}")
        _check_calibration(self)
        s = self.shear_max
        if not (isinstance(s, (int, float)) and not isinstance(s, bool) and math.isfinite(s)
                and 0 < s < 1):
            raise ConfigError("shear_max", s, "a number in (0, 1)")
        if self.shard_size != AUTO:
            resolve_shard_size(self.shard_size, n_items=self.n_fields)  # int >= 1 or raises
        _check_int("n_boot", self.n_boot, 2)
        if self.config.imaging.wgridding:
            raise ConfigError("imaging.wgridding", True,
                              "false for shear runs (fast image path)")
        images = self.n_fields * self.per_field * (2 if self.protocol == "paired-noise" else 1)
        if images > MAX_IMAGES:
            name = "per_field" if self.per_field > self.n_fields else "n_fields"
            raise ConfigError(name, getattr(self, name),
                              f"at most {MAX_IMAGES:.0e} galaxy images in all (this run "
                              f"would measure {images:.3g}, at ~10 ms each "
                              f"{images * 0.01 / 3.15e7:.3g} CPU years)")


@dataclasses.dataclass(frozen=True, kw_only=True)
class BenchRun:
    """The Table 1 benchmark (:func:`radioshear.pipeline.bench.run_bench`).

    Parameters
    ----------
    out : path
        Results directory (created; a run with other methods, options or ``n`` on the same
        dataset adds to it, one on another dataset is refused unless ``overwrite``).
    methods : tuple of str
        Registry names, at least one.
    method_options : dict, optional
        ``{method name: {option: value}}``, keyword arguments of each method's constructor.
    data : path, optional
        Dataset directory; with ``simulate`` it is created (default ``out/dataset``).
    n : int, optional
        Use the first ``n`` sources (default all).
    simulate : int, optional
        Simulate this many sources with ``seed`` and ``config`` first (resumes).
    seed : int
        Seed of ``simulate``.
    config : SimulationConfig, optional
        Configuration of ``simulate``.
    chunk : int
        Sources per task (and per resumable part file), >= 1.
    calibration : {"none", "self"}
        ``"self"``: the methods with a fast visibility path (lensfit) self-calibrate
        every source (:func:`radioshear.calibration.selfcal.self_calibrate_sources` on
        its own visibilities): the per-source table gains the response, the additive
        bias and ``e_cal = e − b`` (``x_r11`` … ``x_e2_cal``), ``bench.json`` the
        metrics of ``e_cal`` under ``calibrated``.
    figure : bool
        Write Fig. 4 (``fig4_residuals.png``).
    overwrite : bool
        Replace the results of another dataset in ``out``.
    workers, scheduler, progress
        Execution (module docstring).
    """

    out: Path
    methods: tuple[str, ...]
    method_options: dict | None = None
    data: Path | None = None
    n: int | None = None
    simulate: int | None = None
    seed: int = 0
    config: SimulationConfig | None = None
    chunk: int = 32
    calibration: str = "none"
    figure: bool = True
    overwrite: bool = False
    workers: int = 1
    scheduler: str | None = None
    progress: bool = True

    def __post_init__(self):
        _check_common(self)
        methods = self.methods
        if isinstance(methods, str) or not methods:
            raise ConfigError("methods", methods, "at least one method name")
        methods = tuple(methods)
        for name in methods:
            _check_method("methods", name)
        if len(set(methods)) != len(methods):
            raise ConfigError("methods", ",".join(methods), "each method once")
        object.__setattr__(self, "methods", methods)
        opts = _check_options("method_options", self.method_options)
        for name, o in opts.items():
            if name not in methods:
                raise ConfigError("method_options", name,
                                  f"options of one of the methods run ({', '.join(methods)})")
            opts[name] = _check_options(f"method_options.{name}", o)
        object.__setattr__(self, "method_options", opts)
        if self.data is not None:
            if not isinstance(self.data, (str, Path)):
                raise ConfigError("data", self.data, "a dataset directory")
            object.__setattr__(self, "data", Path(self.data))
        if self.n is not None:
            _check_int("n", self.n, 1)
        if self.simulate is not None:
            _check_int("simulate", self.simulate, 1)
        elif self.data is None:
            raise ConfigError("data", None, "a dataset directory (or sources to simulate)")
        _check_int("seed", self.seed, 0)
        _check_int("chunk", self.chunk, 1)
        from .fields import CALIBRATIONS

        if self.calibration not in CALIBRATIONS:
            raise ConfigError("calibration", self.calibration, f"one of {CALIBRATIONS}")
        if self.calibration != "none" and not self.calibrated_methods():
            raise ConfigError("calibration", self.calibration,
                              "'none' for these methods (self-calibration needs a method "
                              "with a fast visibility path: lensfit)")

    def calibrated_methods(self) -> tuple[str, ...]:
        """The methods ``calibration`` applies to (those with a fast visibility path)."""
        from ..methods.registry import method_class

        if self.calibration == "none":
            return ()
        return tuple(m for m in self.methods
                     if getattr(method_class(m), "has_fast_path", False))

    def options_of(self, method: str) -> dict:
        """The options given for ``method`` (``{}`` when none)."""
        return self.method_options.get(method, {})
