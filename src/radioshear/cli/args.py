"""Shared pieces of the command line: the parser class, argument types, configuration.

* :class:`Parser` -- an ``argparse.ArgumentParser`` whose usage errors raise
  :class:`UsageError` (printed by :func:`radioshear.cli.main` as one line, exit status 2)
  instead of printing the usage text and exiting.
* :func:`int_arg` -- the one integer type (with a lower bound); :func:`json_object` --
  the one JSON-options type.
* :func:`command` -- registers a subcommand with the function that runs it and the
  aliases that map the library's parameter names to the command's flags
  (:func:`flag_of`).
* :func:`load_config` -- a ``--config`` TOML file, or the defaults.
"""

from __future__ import annotations

import argparse
import json

from ..errors import RadioshearError

__all__ = ["Parser", "UsageError", "int_arg", "json_object", "command", "flag_of",
           "load_config", "add_execution"]


class UsageError(RadioshearError, ValueError):
    """A command line that does not parse (unknown flag, bad value, missing argument)."""


class Parser(argparse.ArgumentParser):
    """``ArgumentParser`` whose errors raise :class:`UsageError` (subparsers inherit it)."""

    def error(self, message):
        cmd = self.prog.partition(" ")[2]
        raise UsageError(f"{cmd}: {message}" if cmd else message)


def int_arg(lo: int | None = None):
    """An argparse type: an integer, at least ``lo`` when given."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if lo is not None and value < lo:
            raise argparse.ArgumentTypeError(f"expected an integer >= {lo}, got {value}")
        return value

    parse.__name__ = "integer"
    return parse


def _int_or_auto(text: str):
    """An argparse type: ``auto`` or an integer >= 1."""
    return text if text == "auto" else int_arg(1)(text)


_int_or_auto.__name__ = "integer or auto"


def json_object(text: str) -> dict:
    """An argparse type: a JSON object (``'{"estimator": "KSB"}'``)."""
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a JSON object ({exc})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value


json_object.__name__ = "JSON object"


def command(sub, name: str, run, *, aliases: dict | None = None, **kwargs) -> Parser:
    """Add subcommand ``name`` that calls ``run(args)``.

    ``aliases`` maps library parameter names to this command's flags where they differ
    (``{"n_fields": "--fields"}``); every other parameter maps to the flag of the argument
    with the same ``dest``.
    """
    p = sub.add_parser(name, **kwargs)
    p.set_defaults(_run=run, _aliases=dict(aliases or {}), _parser=p)
    return p


def flag_of(parser: argparse.ArgumentParser, aliases: dict, name: str) -> str:
    """The command-line spelling of library parameter ``name`` for ``parser``'s command.

    A dotted name maps its first part (``method_options.moments`` -> ``--method-options
    moments``); a name with no flag (a configuration field, ``population.flux_min_ujy``)
    is returned as it is.
    """
    head, dot, rest = name.partition(".")
    flag = aliases.get(name) or aliases.get(head)
    if flag is None:
        for action in parser._actions:
            if action.dest == head and action.dest != "help":
                longs = [o for o in action.option_strings if o.startswith("--")]
                flag = (longs or action.option_strings or [action.metavar or head])[0]
                break
    if flag is None:
        return name
    if aliases.get(name):
        return flag
    return f"{flag} {rest}" if dot else flag


def load_config(path):
    """The simulation configuration of ``--config`` (``None``: the defaults)."""
    from ..config import load_config as load

    return load(path)


def add_execution(p, *, shard_help: str | None = None, shard_default: int | None = None,
                  shard_auto: bool = False):
    """``--workers``, ``--scheduler``, ``--no-progress`` (and ``--shard-size``, which
    takes ``auto`` too with ``shard_auto``)."""
    p.add_argument("--workers", type=int_arg(1), default=1,
                   help="local Dask worker processes (1: in this process)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler")
    if shard_help is not None:
        p.add_argument("--shard-size", type=_int_or_auto if shard_auto else int_arg(1),
                       default=shard_default, help=shard_help)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
