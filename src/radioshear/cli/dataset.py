"""Dataset commands: ``simulate``, ``info``, ``export-ms``, ``export-fits``, ``plot``, and
``measure`` (one Measurement Set with one shape method)."""

from __future__ import annotations

import json
from pathlib import Path

from .args import add_execution, command, int_arg, json_object, load_config
from .measure_field import field_args

__all__ = ["add_parsers"]


def _source_args(p):
    p.add_argument("data", help="dataset directory (from `radioshear simulate`)")
    p.add_argument("--source", type=int_arg(0), default=0, help="source index (0)")


def add_parsers(sub) -> None:
    """Register the dataset commands."""
    s = command(sub, "simulate", _simulate, help="simulate a sharded dataset of sources",
                aliases={"store_visibilities": "--visibilities"})
    s.add_argument("--n", type=int_arg(1), required=True, help="number of sources")
    s.add_argument("--out", required=True, help="dataset directory to create or resume")
    s.add_argument("--seed", type=int_arg(0), default=0, help="master seed (0)")
    s.add_argument("--config", help="TOML configuration file (see docs/simulator.md)")
    s.add_argument("--visibilities", action="store_true",
                   help="store raw visibilities (~80 MB/source); otherwise they are "
                        "regenerated on demand from each source's seed")
    add_execution(s, shard_help="sources per shard (32)", shard_default=32)
    s.add_argument("--path", choices=("fast", "visibility"), default="fast",
                   help="imaging path: PSF convolution + exact noise (fast) or full "
                        "predict/grid; identical images to ~1e-9 of the peak")
    s.add_argument("--overwrite", action="store_true",
                   help="replace a dataset in --out made with other parameters")

    i = command(sub, "info", _info, help="summarise a dataset")
    i.add_argument("data")
    i.add_argument("--verify", action="store_true",
                   help="check every shard and the catalogue against their checksums")

    e = command(sub, "export-ms", _export_ms, help="write one source as a Measurement Set")
    _source_args(e)
    e.add_argument("--out", required=True, help="output .ms directory")
    e.add_argument("--overwrite", action="store_true")

    f = command(sub, "export-fits", _export_fits,
                help="write PREFIX-true/-dirty/-psf.fits of a source")
    _source_args(f)
    f.add_argument("--out", required=True, help="output prefix")
    f.add_argument("--overwrite", action="store_true")

    pl = command(sub, "plot", _plot, help="figures of one source (Fig. 1: uv, psf)")
    pl.add_argument("what", choices=("uv", "psf", "overview"))
    _source_args(pl)
    pl.add_argument("--out", help="PNG path (default: DATA/plot-WHAT-SOURCE.png)")
    pl.add_argument("--overwrite", action="store_true", help="replace an existing PNG")

    m = command(sub, "measure", _measure, help="measure the source of a Measurement Set",
                aliases={"options": "--method-options", "size_arcmin": "--field-size",
                         "field_imaging.npix": "--field-size",
                         "field_imaging.pixel_scale_arcsec": "--pixel-scale",
                         "field_imaging.taper_arcsec": "--taper"})
    m.add_argument("ms", help="Measurement Set directory")
    m.add_argument("--method", "--methods", dest="method", required=True,
                   help="shape method (registry name); with --catalog or --detect a "
                        "comma-separated list (e.g. lensfit,moments,supercals)")
    m.add_argument("--separation", choices=("none", "subtract"), default="subtract",
                   help="with --catalog/--detect, for the image methods: 'subtract' "
                        "(default) removes every other source's lensfit model from the "
                        "visibilities before imaging each source; 'none' keeps them")
    m.add_argument("--calibration", choices=("none", "self"), default="none",
                   help="with --catalog/--detect: 'self' self-calibrates lensfit's fits "
                        "on the MS's own coverage and noise (response r11..r22_lensfit and "
                        "bias b1, b2_lensfit columns)")
    m.add_argument("--method-options", type=json_object, default=None,
                   help='JSON object of the method\'s options, e.g. \'{"estimator": "KSB"}\'')
    m.add_argument("--config", help="TOML configuration: the [imaging] table is used")
    m.add_argument("--data-column", default="DATA", help="MAIN column to image (DATA)")
    m.add_argument("--field", type=int_arg(0), default=0, help="FIELD_ID (0)")
    m.add_argument("--catalog", help="FITS table of the field's sources (ra_deg, dec_deg; "
                   "optional flux_jy with scale_arcsec or hlr_arcsec for seed models), or "
                   "RadioLensfit2's text catalogue (SNR l m flux[uJy] scale[arcsec] [e1 e2]):"
                   " measure every source of the field (lensfit) into --out")
    m.add_argument("--out", help="with --catalog or --detect: the shape catalogue to write "
                   "(FITS)")
    _detect_args(m)
    field_args(m)
    m.add_argument("--convention", choices=("radioshear", "radiolensfit2", "radec"),
                   default="radioshear",
                   help="with --catalog/--detect: ellipticity convention of the output: "
                        "radioshear's g (angle from West to North), RadioLensfit2's e, or "
                        "the celestial frame's (angle from +RA to +Dec), both (g1, -g2); "
                        "stated in its header")
    m.add_argument("--sigma", choices=("column", "radiometer", "scatter"), default="column",
                   help="where each visibility's noise comes from: the SIGMA/WEIGHT columns "
                        "(default), the radiometer equation, or the data's scatter (for an "
                        "MS whose noise column is zero)")


def _detect_args(m) -> None:
    """``measure --detect`` and its imaging and PyBDSF options (docs/detection.md)."""
    m.add_argument("--detect", action="store_true",
                   help="instead of --catalog: image the field (w-term, Briggs), CLEAN it "
                        "and detect its sources with PyBDSF on the restored image; the "
                        "detection columns (det_*) go into --out too")
    m.add_argument("--field-size", type=float, default=4.0,
                   help="with --detect: side of the imaged field, arcmin (4)")
    m.add_argument("--pixel-scale", type=float, default=0.15,
                   help="with --detect: pixel scale, arcsec (0.15)")
    m.add_argument("--taper", type=float, default=0.0,
                   help="with --detect: Gaussian uv taper, FWHM in arcsec (0: none)")
    m.add_argument("--thresh-pix", type=float, default=5.0,
                   help="with --detect: PyBDSF detection threshold, in rms (5)")
    m.add_argument("--thresh-isl", type=float, default=3.0,
                   help="with --detect: PyBDSF island threshold, in rms (3)")
    m.add_argument("--images", help="with --detect: write the field's FITS images as "
                   "PREFIX-dirty/-psf/-model/-residual/-image.fits")
    m.add_argument("--overwrite", action="store_true",
                   help="with --detect --images: replace existing images")


def _simulate(a) -> int:
    from ..pipeline import SimulationRun, simulate_dataset

    ds = simulate_dataset(SimulationRun(
        out=a.out, n=a.n, seed=a.seed, config=load_config(a.config), shard_size=a.shard_size,
        path=a.path, store_visibilities=a.visibilities, overwrite=a.overwrite,
        workers=a.workers, scheduler=a.scheduler, progress=not a.no_progress))
    print(f"dataset {ds.root}: {ds.n_sources} sources, seed {ds.seed}")
    return 0


def _dataset(path):
    from ..io.dataset import Dataset

    return Dataset(path)


def _export_ms(a) -> int:
    from ..io.ms import write_ms

    ds = _dataset(a.data)
    obs = ds.observation(a.source, visibilities=True)
    out = write_ms(a.out, obs, telescope=ds.config.telescope, overwrite=a.overwrite)
    print(f"wrote {out}")
    return 0


def _export_fits(a) -> int:
    from ..io.fits import write_fits

    ds = _dataset(a.data)
    for path in write_fits(a.out, ds.observation(a.source), overwrite=a.overwrite):
        print(f"wrote {path}")
    return 0


def _plot(a) -> int:
    from .. import plotting
    from ..errors import OutputError

    ds = _dataset(a.data)
    out = Path(a.out) if a.out else Path(a.data) / f"plot-{a.what}-{a.source}.png"
    if out.is_dir() or (out.exists() and not a.overwrite):
        raise OutputError(f"{out}: already exists (pass --overwrite to replace it)"
                          if not out.is_dir() else f"{out}: is a directory, expected a PNG path")
    if not out.parent.is_dir():
        raise OutputError(f"{out}: cannot write (no directory {out.parent})")
    obs = ds.observation(a.source, visibilities=a.what in ("uv", "overview"))
    fn = {"uv": plotting.plot_uv, "psf": plotting.plot_psf,
          "overview": lambda o, p: plotting.plot_overview([o], p)}[a.what]
    print(f"wrote {fn(obs, out)}")
    return 0


def _info(a) -> int:
    import numpy as np

    ds = _dataset(a.data)
    if a.verify:
        n_files = ds.verify()
        print(f"dataset {ds.root}: verified ({n_files} files: checksums, sources, finite "
              "values)")
    cat = ds.catalogue()
    cfg = ds.config
    print(f"dataset {ds.root}: {ds.n_sources} sources, seed {ds.seed}, shards of "
          f"{ds.shard_size}, path {ds.manifest['path']}, visibilities "
          f"{'stored' if ds.has_visibilities else 'regenerated on demand'}")
    print(f"  layout {cfg.telescope.layout}, {cfg.imaging.image_size}² px at "
          f"{cfg.imaging.pixel_scale_arcsec}″, {cfg.imaging.weighting} R={cfg.imaging.robust}")
    for name, scale, unit in (("flux_jy", 1e6, "µJy"), ("hlr_arcsec", 1, "″"),
                              ("sersic_n", 1, ""), ("snr", 1, ""), ("noise_rms", 1e6, "µJy/b")):
        v = cat[name] * scale
        print(f"  {name:11s} min {v.min():9.3f}  median {np.median(v):9.3f}  max {v.max():9.3f}"
              f" {unit}")
    return 0


def _read_ms_observation(path, cfg, data_column: str, field_id: int, sigma: str = "column"):
    """The imaged observation of a Measurement Set (:func:`radioshear.io.ms.read_ms`, then
    :func:`radioshear.imaging.image_visibilities`)."""
    from ..io.ms import read_ms_observation

    return read_ms_observation(path, imaging=cfg.imaging, data_column=data_column,
                               field_id=field_id, sigma=sigma)


def _measure(a) -> int:
    from ..errors import ConfigError
    from ..methods import get_method
    from ..methods.registry import method_class

    names = [n.strip() for n in a.method.split(",") if n.strip()]
    for name in names:
        method_class(name)  # an unknown name fails before the MS is read
    if len(names) != len(set(names)) or not names:
        raise ConfigError("method", a.method, "each method once")
    cfg = load_config(a.config)
    methods, specs = {}, {}
    for name in names:
        opts = a.method_options or {}
        if len(names) > 1:  # options keyed by method, as bench takes them
            opts = opts.get(name, {}) if isinstance(opts.get(name, {}), dict) else {}
        specs[name] = dict(opts)
        try:
            methods[name] = get_method(name, **opts)
        except ConfigError:
            raise
        except (TypeError, ValueError) as exc:  # an option the method does not take
            raise ConfigError("options", a.method_options,
                              f"options {name!r} accepts ({exc})") from None
    if a.catalog is not None or a.out is not None or a.detect:
        from ..pipeline.threads import pinned_threads
        from .measure_field import measure_field

        with pinned_threads():  # detections and fits independent of the machine's cores
            return measure_field(a, methods, specs)
    if len(names) > 1:
        raise ConfigError("method", a.method, "one method without --catalog or --detect")
    method = methods[names[0]]
    obs = _read_ms_observation(a.ms, cfg, a.data_column, a.field, a.sigma)
    res = method.measure(obs)
    from ..io.atomic import to_jsonable

    print(json.dumps(to_jsonable({"ms": str(a.ms), "method": a.method, "e1": res.e1, "e2": res.e2,
                      "e1_err": res.e1_err, "e2_err": res.e2_err, "flag": int(res.flag),
                      "flag_name": res.flag_name, "noise_rms_jy": obs.noise_rms})))
    return 0
