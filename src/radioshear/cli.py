"""The ``radioshear`` command line: thin subcommands over the library.

Errors that radioshear raises on bad input (:class:`~radioshear.errors.RadioshearError`)
are printed as one line, ``radioshear: error: ...``, with exit status 2.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from .errors import ConfigError, RadioshearError

log = logging.getLogger("radioshear")


def _int(name, lo=0):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") \
                from None
        if value < lo:
            raise argparse.ArgumentTypeError(f"{name} must be >= {lo}, got {value}")
        return value
    return parse


def _source_args(p):
    p.add_argument("data", help="dataset directory (from `radioshear simulate`)")
    p.add_argument("--source", type=_int("--source"), default=0, help="source index (0)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="radioshear", description=__doc__.splitlines()[0])
    p.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("simulate", help="simulate a sharded dataset of sources")
    s.add_argument("--n", type=_int("--n", 1), required=True, help="number of sources")
    s.add_argument("--out", required=True, help="dataset directory to create or resume")
    s.add_argument("--seed", type=_int("--seed"), default=0, help="master seed (0)")
    s.add_argument("--config", help="TOML configuration file (see docs/simulator.md)")
    s.add_argument("--visibilities", action="store_true",
                   help="store raw visibilities (~80 MB/source); otherwise they are "
                        "regenerated on demand from each source's seed")
    s.add_argument("--workers", type=_int("--workers", 1), default=1,
                   help="local worker processes (Dask) (1)")
    s.add_argument("--scheduler", help="address of an existing Dask scheduler")
    s.add_argument("--shard-size", type=_int("--shard-size", 1), default=32)
    s.add_argument("--path", choices=("fast", "visibility"), default="fast",
                   help="imaging path: PSF convolution + exact noise (fast) or full "
                        "predict/grid; identical images to ~1e-9 of the peak")
    s.add_argument("--overwrite", action="store_true")
    s.add_argument("--no-progress", action="store_true")

    e = sub.add_parser("export-ms", help="write one source as a Measurement Set")
    _source_args(e)
    e.add_argument("--out", required=True, help="output .ms directory")
    e.add_argument("--overwrite", action="store_true")

    f = sub.add_parser("export-fits", help="write PREFIX-true/-dirty/-psf.fits of a source")
    _source_args(f)
    f.add_argument("--out", required=True, help="output prefix")
    f.add_argument("--overwrite", action="store_true")

    pl = sub.add_parser("plot", help="figures of one source (Fig. 1: uv, psf)")
    pl.add_argument("what", choices=("uv", "psf", "overview"))
    _source_args(pl)
    pl.add_argument("--out", help="PNG path (default: DATA/plot-WHAT-SOURCE.png)")

    b = sub.add_parser("bench", help="Table 1: shape methods on a dataset, metrics, Fig. 4")
    b.add_argument("--data", help="dataset directory (created with --simulate)")
    b.add_argument("--methods", required=True, help="comma-separated, e.g. supercals,moments")
    b.add_argument("--n", type=_int("--n", 1), help="use the first N sources (all)")
    b.add_argument("--out", default="bench-output", help="results directory (bench-output)")
    b.add_argument("--simulate", type=_int("--simulate", 1), metavar="N",
                   help="simulate N sources first (into --data or OUT/dataset)")
    b.add_argument("--seed", type=_int("--seed"), default=0, help="seed for --simulate (0)")
    b.add_argument("--config", help="TOML simulation configuration for --simulate")
    b.add_argument("--workers", type=_int("--workers", 1), default=1)
    b.add_argument("--scheduler", help="address of an existing Dask scheduler")
    b.add_argument("--no-progress", action="store_true")
    b.add_argument("--supercals-population", default="default",
                   help="SuperCALS population calibration: default, none or a JSON file")
    b.add_argument("--model", help="DeepShape model directory (default: the shipped model)")

    c = sub.add_parser("calibrate", help="fit SuperCALS' population-level calibration")
    c.add_argument("method", choices=("supercals",))
    c.add_argument("--data", help="calibration dataset (created with --simulate)")
    c.add_argument("--simulate", type=_int("--simulate", 1), metavar="N")
    c.add_argument("--seed", type=_int("--seed"), default=999)
    c.add_argument("--out", required=True, help="calibration JSON file to write")
    c.add_argument("--work", default="calibration-work", help="scratch directory")
    c.add_argument("--workers", type=_int("--workers", 1), default=1)
    c.add_argument("--no-progress", action="store_true")

    from .shear_cli import add_parser as add_shear_parser

    add_shear_parser(sub)

    from .train_cli import add_parser as add_train_parser

    add_train_parser(sub)

    i = sub.add_parser("info", help="summarise a dataset")
    i.add_argument("data")

    d = sub.add_parser("demo", help="the main job on small defaults")
    d.add_argument("--out", default="demo-output", help="output directory (demo-output)")
    d.add_argument("--n", type=_int("--n", 1), default=24)
    d.add_argument("--seed", type=_int("--seed"), default=2026)
    return p


def _cmd_simulate(a):
    from .config import load_config
    from .pipeline import simulate_dataset

    cfg = load_config(a.config)
    ds = simulate_dataset(a.out, n=a.n, seed=a.seed, config=cfg, shard_size=a.shard_size,
                          workers=a.workers, scheduler=a.scheduler, path=a.path,
                          store_visibilities=a.visibilities, progress=not a.no_progress,
                          overwrite=a.overwrite)
    print(f"dataset {ds.root}: {ds.n_sources} sources, seed {ds.seed}")
    return 0


def _dataset(path):
    from .io.dataset import Dataset

    return Dataset(path)


def _cmd_export_ms(a):
    from .io.ms import write_ms

    ds = _dataset(a.data)
    obs = ds.observation(a.source, visibilities=True)
    out = write_ms(a.out, obs, telescope=ds.config.telescope, overwrite=a.overwrite)
    print(f"wrote {out}")
    return 0


def _cmd_export_fits(a):
    from .io.fits import write_fits

    ds = _dataset(a.data)
    for path in write_fits(a.out, ds.observation(a.source), overwrite=a.overwrite):
        print(f"wrote {path}")
    return 0


def _cmd_plot(a):
    from . import plotting

    ds = _dataset(a.data)
    out = Path(a.out) if a.out else Path(a.data) / f"plot-{a.what}-{a.source}.png"
    obs = ds.observation(a.source, visibilities=a.what in ("uv", "overview"))
    fn = {"uv": plotting.plot_uv, "psf": plotting.plot_psf,
          "overview": lambda o, p: plotting.plot_overview([o], p)}[a.what]
    print(f"wrote {fn(obs, out)}")
    return 0


def _cmd_info(a):
    import numpy as np

    ds = _dataset(a.data)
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


def _cmd_bench(a):
    from .config import load_config
    from .pipeline.bench import run_bench

    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    summary = run_bench(data=a.data, methods=methods, out=a.out, n=a.n, simulate=a.simulate,
                        seed=a.seed, config=load_config(a.config), workers=a.workers,
                        scheduler=a.scheduler, progress=not a.no_progress,
                        method_options={"supercals": {"population": a.supercals_population},
                                        "deepshape": {"model": a.model}})
    print((Path(a.out) / "table1.md").read_text(), end="")
    print(f"wrote {Path(a.out) / 'bench.json'}, table1.md, fig4_residuals.png, "
          f"sources_<method>.fits ({summary['n_sources']} sources)")
    return 0


def _cmd_calibrate(a):
    from .pipeline.calibrate import calibrate_supercals

    cal = calibrate_supercals(out=a.out, data=a.data, simulate=a.simulate, seed=a.seed,
                              work=a.work, workers=a.workers, progress=not a.no_progress,
                              command="radioshear " + " ".join(sys.argv[1:]))
    print(f"m = {cal['m']}, c = {cal['c']} from {cal['n']} sources; wrote {a.out}")
    return 0


def _cmd_demo(a):
    from . import plotting
    from .config import SimulationConfig
    from .pipeline.bench import run_bench
    from .pipeline.simulate import simulate_dataset

    out = Path(a.out)
    ds = simulate_dataset(out / "dataset", n=a.n, seed=a.seed, config=SimulationConfig(),
                          shard_size=8)
    shown = [ds.observation(i, visibilities=True) for i in range(min(3, ds.n_sources))]
    fig = plotting.plot_overview(shown, out / "demo-overview.png")
    fig1 = plotting.plot_uv(shown[0], out / "demo-fig1-uv-psf.png")
    print(f"simulated {ds.n_sources} sources, {shown[0].visibilities.n_visibilities:,} "
          f"visibilities each; pixel noise {shown[0].noise_rms * 1e6:.3f} µJy/beam "
          f"(source 0)")
    from .methods import available_methods

    summary = run_bench(data=ds.root, methods=available_methods(), out=out / "bench",
                        progress=True)
    print((out / "bench" / "table1.md").read_text(), end="")
    print(f"wrote {fig}\nwrote {fig1}\nwrote {out / 'bench' / 'fig4_residuals.png'}\n"
          f"wrote {out / 'bench' / 'bench.json'} ({summary['n_sources']} sources)")
    return 0


def _cmd_shear(a):
    from .shear_cli import run

    return run(a)


def _cmd_train(a):
    from .train_cli import run

    return run(a)


COMMANDS = {"simulate": _cmd_simulate, "export-ms": _cmd_export_ms,
            "export-fits": _cmd_export_fits, "plot": _cmd_plot, "info": _cmd_info,
            "demo": _cmd_demo, "bench": _cmd_bench, "calibrate": _cmd_calibrate,
            "shear": _cmd_shear, "train": _cmd_train}


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``radioshear`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if not args.verbose:  # Dask's scheduler/worker chatter only with --verbose
        for name in ("distributed", "dask"):
            logging.getLogger(name).setLevel(logging.WARNING)
    try:
        return COMMANDS[args.command](args)
    except RadioshearError as exc:
        print(f"radioshear: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("radioshear: interrupted; run the same command again to resume",
              file=sys.stderr)
        return 130


__all__ = ["main", "build_parser", "ConfigError"]

if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
