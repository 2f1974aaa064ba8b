"""Result tables of the benchmark: per-source FITS tables, ``bench.json``, Table 1 Markdown.

Layout of a results directory ``RESULTS``::

    RESULTS/manifest.json              the dataset the results are of (resume checks it)
    RESULTS/bench.json                 metrics per method
    RESULTS/table1.md                  Table 1-style Markdown, both components
    RESULTS/sources_<method>.fits      per-source results of each method
    RESULTS/parts/<method>-<key>/part-NNNNN-FIRST-LAST.fits   per-chunk results (resume)

A per-source table has one row per source: :data:`SOURCE_COLUMNS` (``index``; true and
measured ``e1, e2`` in the convention of :mod:`radioshear.conventions`; errors, weight,
flag bits and the flag's name; seconds of the measurement; the catalogue's ``snr``,
``flux_jy``, ``hlr_arcsec``, ``sersic_n``), then ``x_<name>`` for each extra value a
method reports (NaN where it gave none); ``meta["METHOD"]`` names the method.  Every file
is written atomically (:mod:`radioshear.io.atomic`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import DatasetError, OutputError
from .atomic import atomic_path, write_json, write_text

__all__ = ["SOURCE_COLUMNS", "BENCH_FORMAT", "PART_FORMAT", "PART_VERSION", "source_table",
           "write_table", "part_identity", "write_part", "read_part", "read_parts",
           "write_bench_json", "markdown_table", "write_markdown"]

#: Format name of a results directory's ``manifest.json``.
BENCH_FORMAT = "radioshear-bench"

#: Format name and version of a bench part's identity (``PARTID`` in its header).
PART_FORMAT = "radioshear-bench-part"
PART_VERSION = 1

SOURCE_COLUMNS = ("index", "e1_true", "e2_true", "e1", "e2", "e1_err", "e2_err", "weight",
                  "flag", "seconds", "snr", "flux_jy", "hlr_arcsec", "sersic_n")


def _make_parent(path: Path) -> None:
    """Create ``path``'s folder; an ``OSError`` is an ``OutputError`` naming it."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{path.parent}: cannot create ({exc.strerror or exc})") from None


def source_table(rows: dict, flag_names: list, extras: dict, method: str):
    """An astropy Table of per-source results (module docstring).

    Parameters
    ----------
    rows : dict
        ``{column: list}`` for every column of :data:`SOURCE_COLUMNS`.
    flag_names : list of str
        The readable name of each row's flag.
    extras : dict
        ``{name: list of float}``, stored as ``x_<name>`` float64 columns.
    method : str
        Stored as ``meta["METHOD"]``.
    """
    from astropy.table import Table

    t = Table({k: np.asarray(rows[k]) for k in SOURCE_COLUMNS})
    t["flag_name"] = flag_names
    for k, v in extras.items():
        t[f"x_{k}"] = np.asarray(v, float)
    t.meta["METHOD"] = method
    return t


def write_table(path, table) -> Path:
    """Write an astropy Table as FITS, atomically (the folder is created)."""
    path = Path(path)
    _make_parent(path)
    with atomic_path(path) as tmp:
        table.write(tmp, format="fits", overwrite=True)
    return path


def part_identity(**made_from) -> str:
    """The sha256 (hex) of what a bench part is made from (JSON, sorted keys).

    The pipeline passes the dataset's identity, the digest of the catalogue rows measured,
    the method, its resolved options and the part's first and last source index;
    :data:`PART_FORMAT` and :data:`PART_VERSION` are added.
    """
    import hashlib
    import json

    from .atomic import to_jsonable

    doc = {"format": PART_FORMAT, "version": PART_VERSION, **made_from}
    text = json.dumps(to_jsonable(doc), sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def write_part(path, table, identity: str) -> Path:
    """Write one bench part: ``table`` with ``PARTID = identity`` in its header and FITS
    ``CHECKSUM``/``DATASUM`` cards, atomically (the folder is created)."""
    from astropy.io import fits

    path = Path(path)
    _make_parent(path)
    table.meta["PARTID"] = identity
    hdus = fits.HDUList([fits.PrimaryHDU(), fits.table_to_hdu(table)])
    with atomic_path(path) as tmp:
        hdus.writeto(tmp, checksum=True)
    return path


def read_part(path, identity: str, indices):
    """The table of the bench part ``path``, verified.

    Parameters
    ----------
    path : path
        A part written by :func:`write_part`.
    identity : str
        The :func:`part_identity` the part must carry.
    indices : sequence of int
        The source indices it must hold, in order.

    Returns
    -------
    astropy.table.Table
        Its rows (header cards of the part removed).

    Raises
    ------
    DatasetError
        The part is unreadable, truncated, fails its FITS checksums, was made from
        something else, or holds other sources (the message says which).
    """
    import re
    import warnings

    from astropy.io import fits
    from astropy.table import Table

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with fits.open(path, checksum=True, memmap=False) as hdul:
                if len(hdul) < 2:
                    raise ValueError("no table")
                t = Table.read(hdul[1])
                pid = hdul[1].header.get("PARTID")
        bad = [str(w.message) for w in caught
               if re.search("(?i)checksum|datasum|truncat", str(w.message))]
        if bad:
            raise ValueError(bad[0])
    except (OSError, ValueError, TypeError) as exc:
        reason = " ".join(str(exc).split())
        raise DatasetError(f"bench part {path}: unreadable ({reason})") from None
    if pid != identity:
        raise DatasetError(f"bench part {path}: made from other inputs (dataset, method, "
                           "options or sources)")
    if "index" not in t.colnames or [int(i) for i in t["index"]] != [int(i) for i in indices]:
        raise DatasetError(f"bench part {path}: holds other sources than {indices[0]}.."
                           f"{indices[-1]}")
    for key in ("CHECKSUM", "DATASUM", "PARTID"):
        t.meta.pop(key, None)
    return t


def read_parts(parts, what: str):
    """The verified tables ``parts`` (``[(path, identity, indices)]``, see
    :func:`read_part`) stacked in order.

    Raises
    ------
    DatasetError
        No parts, or a part that fails :func:`read_part`.
    """
    from astropy.table import vstack

    if not parts:
        raise DatasetError(f"bench results: no results for {what}")
    t = vstack([read_part(*p) for p in parts], metadata_conflicts="silent")
    t.sort("index")
    return t


def write_bench_json(path, summary: dict) -> Path:
    """Write ``bench.json`` (key order kept, non-finite numbers as ``null``)."""
    return write_json(path, summary, indent=2, sort_keys=False)


def _fmt(v, scale=1.0, err=None, digits=3):
    if v is None or not np.isfinite(v):
        return "—"
    s = f"{v * scale:.{digits}f}"
    if err is not None and np.isfinite(err):
        s += f" ± {err * scale:.{digits}f}"
    return s


def markdown_table(results: dict, n_sources: int) -> str:
    """Table 1 of the reference (both components) as Markdown."""
    head = ("| Method | RMSE₁ | RMSE₂ | ρ₁ | ρ₂ | m₁ [10⁻³] | m₂ [10⁻³] | c₁ [10⁻⁴] | "
            "c₂ [10⁻⁴] | time [s] (median / mean) | % resolved |")
    lines = [f"Shape measurement on {n_sources} simulated sources.", "", head,
             "|" + "---|" * 11]
    for name, r in results.items():
        m = [_fmt(r["m"][a], 1e3, r["m_err"][a], 1) for a in (0, 1)]
        c = [_fmt(r["c"][a], 1e4, r["c_err"][a], 1) for a in (0, 1)]
        lines.append(
            f"| {name} | {_fmt(r['rmse'][0])} | {_fmt(r['rmse'][1])} | "
            f"{_fmt(r['pearson'][0])} | {_fmt(r['pearson'][1])} | {m[0]} | {m[1]} | "
            f"{c[0]} | {c[1]} | {_fmt(r['time_per_source_s'])} / {_fmt(r['time_mean_s'])} | "
            f"{100 * r['resolved_fraction']:.2f} |")
    return "\n".join(lines) + "\n"


def write_markdown(path, results: dict, n_sources: int) -> Path:
    """Write :func:`markdown_table` to ``path`` atomically."""
    return write_text(path, markdown_table(results, n_sources))
