"""``radioshear shear``: shear recovery (M, C, selection curves) for one shape method.

Wired into :mod:`radioshear.cli` with::

    from .shear_cli import add_parser, run
    add_parser(sub)                    # registers the "shear" subcommand
    COMMANDS["shear"] = run

``run(args)`` raises :class:`~radioshear.errors.ConfigError` (and other
:class:`~radioshear.errors.RadioshearError`) on bad input, which the main CLI prints as one
line.  Example::

    radioshear shear --method moments --fields 100 --per-field 10000 \\
        --protocol paired-noise --workers 2 --out shear-moments
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .errors import ConfigError

__all__ = ["add_parser", "run"]


def _int_arg(text: str) -> int:
    # negative or non-integer counts reach run(), which raises ConfigError with the name
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``shear`` subcommand on an ``argparse`` subparsers object."""
    s = subparsers.add_parser(
        "shear", help="shear recovery: M and C with errors, selection curves",
        description="Simulate shear fields (one shear and one pointing each, rotated "
                    "pairs), measure them with a shape method, fit γ_meas = (1+M) γ + C.")
    s.add_argument("--method", required=True, help="shape method (registry name)")
    s.add_argument("--fields", type=_int_arg, required=True, help="number of shear fields")
    s.add_argument("--per-field", type=_int_arg, required=True,
                   help="galaxies per field (a multiple of --ring; even for pairs)")
    s.add_argument("--seed", type=_int_arg, default=0, help="master seed (0)")
    s.add_argument("--out", default="shear-output", help="output directory (shear-output)")
    s.add_argument("--protocol", choices=("pairs", "paired-noise"), default="pairs",
                   help="pairs: +γ only; paired-noise: +γ and -γ with the same galaxies "
                        "and noise (pairs)")
    s.add_argument("--ring", type=_int_arg, default=2,
                   help="orientations per galaxy (2: 90°-rotated pairs)")
    s.add_argument("--shear-max", type=float, default=0.1,
                   help="γ1, γ2 ~ U(-max, max) per field (0.1)")
    s.add_argument("--workers", type=_int_arg, default=1,
                   help="local Dask worker processes (1: in this process)")
    s.add_argument("--scheduler", help="address of an existing Dask scheduler")
    s.add_argument("--config", help="TOML simulation configuration")
    s.add_argument("--shard-size", type=_int_arg, default=1, help="fields per shard (1)")
    s.add_argument("--bootstrap", type=_int_arg, default=1000,
                   help="bootstrap resamples (1000)")
    s.add_argument("--method-options", default=None,
                   help='JSON object of method options, e.g. \'{"estimator": "KSB"}\'')
    s.add_argument("--overwrite", action="store_true",
                   help="replace a run in --out made with other parameters")
    s.add_argument("--no-progress", action="store_true")
    return s


def _fmt(v, err, scale):
    if v is None:
        return "n/a"
    s = f"{v * scale:+.2f}"
    return s + (f" ± {err * scale:.2f}" if err is not None else "")


def summary_lines(doc: dict) -> list[str]:
    """Human-readable summary of a ``shear.json`` document."""
    from .constants import REQUIREMENT_C, REQUIREMENT_M

    lines = [f"shear: method {doc['method']}, protocol {doc['protocol']}, "
             f"{doc['n_fields']} fields x {doc['per_field']} galaxies (ring {doc['ring']}), "
             f"{doc['n_images']} images, {doc['n_flagged']} flagged, {doc['n_used']} galaxies "
             f"used, estimator {doc['estimator']}"]
    for a in range(2):
        m, c = doc["M"][a], doc["C"][a]
        mu, cu = doc["M_err_units"][a], doc["C_err_units"][a]
        lines.append(
            f"  M{a + 1} = {_fmt(m, doc['M_err'][a], 1e3)} e-3 (pairs bootstrap ± "
            f"{_fmt(mu, None, 1e3).lstrip('+')})   C{a + 1} = {_fmt(c, doc['C_err'][a], 1e4)} "
            f"e-4 (± {_fmt(cu, None, 1e4).lstrip('+')})")
    ok = [m is not None and abs(m) <= REQUIREMENT_M for m in doc["M"]] + \
         [c is not None and abs(c) <= REQUIREMENT_C for c in doc["C"]]
    lines.append(f"  SKA-Mid requirement |M| <= {REQUIREMENT_M:g}, |C| <= {REQUIREMENT_C:g}: "
                 f"central values {'within' if all(ok) else 'outside'}")
    return lines


def run(args) -> int:
    """Run the ``shear`` subcommand from parsed ``args``; returns the exit status."""
    from .config import load_config
    from .pipeline.shear import run_shear

    options = {}
    if getattr(args, "method_options", None):
        try:
            options = json.loads(args.method_options)
        except ValueError as exc:
            raise ConfigError("--method-options", args.method_options,
                              f"a JSON object ({exc})") from None
        if not isinstance(options, dict):
            raise ConfigError("--method-options", args.method_options, "a JSON object")
    doc = run_shear(method=args.method, n_fields=args.fields, per_field=args.per_field,
                    out=args.out, seed=args.seed, protocol=args.protocol, ring=args.ring,
                    shear_max=args.shear_max, config=load_config(args.config),
                    workers=args.workers, scheduler=args.scheduler,
                    shard_size=args.shard_size, progress=not args.no_progress,
                    n_boot=args.bootstrap, method_options=options,
                    overwrite=getattr(args, "overwrite", False))
    out = Path(args.out)
    for line in summary_lines(doc):
        print(line)
    t = doc["timing"]
    print(f"  {t['wall_s']:.1f} s wall ({t['shards_run']} shards run now)")
    print(f"wrote {out / 'shear.json'}, {out}/selection_*.png, {out / 'shear_fit.png'}")
    return 0


def main(argv=None) -> int:  # pragma: no cover - convenience until cli.py wires it
    from .errors import RadioshearError

    p = argparse.ArgumentParser(prog="radioshear")
    sub = p.add_subparsers(dest="command", required=True)
    add_parser(sub)
    a = p.parse_args(argv)
    try:
        return run(a)
    except RadioshearError as exc:
        print(f"radioshear: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
