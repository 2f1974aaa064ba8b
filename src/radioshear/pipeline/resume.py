"""Resume or overwrite: the one rule for every output directory of a sharded run.

A run directory holds ``manifest.json``, the parameters that fix its results.  Starting a
run on a directory

* that does not exist or is empty: it is created (a fresh run);
* whose manifest equals the run's (except the keys that only add or leave out whole
  shards): the run resumes, keeping every finished shard;
* whose manifest differs: refused with :class:`~radioshear.errors.OutputError`, unless
  ``overwrite``, which removes the old results first;
* that holds anything else: refused, unless ``overwrite`` (nothing of it is removed but
  the names ``clear`` lists);
* whose manifest is of another kind (its ``"format"``: a dataset, a shear run, bench
  results): always refused, ``overwrite`` or not: a command never removes what another
  command made.

The caller writes the new manifest (:func:`radioshear.io.atomic.write_json`).  Stale
``*.partial`` files a killed run left are removed from ``root`` and from the result folders
(``clear``) and their subfolders.  :func:`removed_if_failed` removes a directory that a
failed run created and left holding nothing but manifests; :func:`check_telescope` reads
the array layout before anything is written.
"""

from __future__ import annotations

import contextlib
import fnmatch
import json
import os
import shutil
from pathlib import Path

from ..errors import OutputError
from ..io.atomic import remove_stale_partials, to_jsonable

__all__ = ["manifest_matches", "prepare_run_dir", "KINDS", "kind_of", "removed_if_failed",
           "check_telescope", "remove_output", "recorded"]

MANIFEST = "manifest.json"

#: The kind of directory each manifest ``"format"`` marks, in words.
KINDS = {"radioshear-dataset": "dataset", "radioshear-shear": "shear run",
         "radioshear-bench": "bench results"}


def kind_of(path) -> str | None:
    """The kind (:data:`KINDS`) of the run directory ``path``, or None (no radioshear
    manifest)."""
    try:
        old = json.loads((Path(path) / MANIFEST).read_text("utf-8"))
    except (OSError, ValueError):
        return None
    return KINDS.get(old.get("format")) if isinstance(old, dict) else None


def recorded(path, key: str, *, fmt: str):
    """The value ``key`` of the manifest of run directory ``path`` when it is a run of
    format ``fmt`` (its ``"format"``), else None."""
    try:
        old = json.loads((Path(path) / MANIFEST).read_text("utf-8"))
    except (OSError, ValueError):
        return None
    return old.get(key) if isinstance(old, dict) and old.get("format") == fmt else None


def manifest_matches(path, manifest: dict, *, ignore=()) -> bool:
    """Whether the JSON manifest at ``path`` equals ``manifest`` (as JSON) except for keys
    ``ignore``; an unreadable file matches nothing."""
    try:
        old = json.loads(Path(path).read_text("utf-8"))
    except (OSError, ValueError):
        return False
    if not isinstance(old, dict):
        return False
    new = json.loads(json.dumps(to_jsonable(manifest)))
    drop = set(ignore)
    return ({k: v for k, v in old.items() if k not in drop}
            == {k: v for k, v in new.items() if k not in drop})


def prepare_run_dir(root, manifest: dict, *, what: str, ignore=(), overwrite: bool = False,
                    clear=("shards",), own=()) -> dict | None:
    """Make ``root`` ready for a run with ``manifest`` (module docstring).

    Parameters
    ----------
    root : path
        The run directory.
    manifest : dict
        The run's manifest (JSON-able).
    what : str
        What the directory holds, in words (``"dataset"``, ``"shear run"``): for messages.
    ignore : iterable of str
        Manifest keys a resumed run may change (e.g. the number of shards).
    overwrite : bool
        Replace results made with other parameters.
    clear : iterable of str
        Entries of ``root`` (files or folders) that hold results, removed on overwrite.
    own : iterable of str
        Names (``fnmatch`` patterns) of entries a run may find in a ``root`` without a
        manifest (e.g. the dataset a bench simulated there).

    Returns
    -------
    dict or None
        The old manifest when the run resumes, else None.  ``root`` exists afterwards and
        holds no stale ``*.partial`` files.

    Raises
    ------
    OutputError
        ``root`` holds other results or something else, and ``overwrite`` is false; or it
        cannot be created.
    """
    root = Path(root)
    mpath = root / MANIFEST
    old = None
    if root.exists() and not root.is_dir():
        raise OutputError(f"{what} {root}: is a file, not a directory; choose another "
                          "output directory")
    kind = kind_of(root) if mpath.is_file() else None
    if kind is not None and KINDS.get(manifest.get("format")) != kind:
        raise OutputError(f"{what} {root}: holds a radioshear {kind}, which another "
                          "command never replaces (overwrite or not); choose another "
                          "output directory")
    if mpath.is_file():
        if manifest_matches(mpath, manifest, ignore=ignore):
            old = json.loads(mpath.read_text("utf-8"))
        elif not overwrite:
            raise OutputError(f"{what} {root}: exists with different parameters; choose "
                              "another output directory or pass overwrite")
        else:
            _clear(root, clear)
    elif root.exists() and (not root.is_dir() or any(
            not any(fnmatch.fnmatch(p.name, pat) for pat in own) for p in root.iterdir())):
        if not overwrite:
            raise OutputError(f"{what} {root}: exists and is not a radioshear {what}; "
                              "choose another output directory")
        _clear(root, clear)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{what} {root}: cannot create ({exc.strerror or exc})") from None
    if not os.access(root, os.W_OK | os.X_OK):
        raise OutputError(f"{what} {root}: cannot write (permission denied)")
    _remove_partials(root, clear)
    return old


def _remove_partials(root: Path, clear) -> None:
    """Remove the ``*.partial`` files in ``root``, in its result folders ``clear`` and in
    their subfolders (bench parts live one level down)."""
    try:
        remove_stale_partials(root)
        for name in clear:
            folder = root / name
            if folder.is_dir() and not folder.is_symlink():
                remove_stale_partials(folder)
                for sub in folder.iterdir():
                    if sub.is_dir() and not sub.is_symlink():
                        remove_stale_partials(sub)
    except OSError as exc:
        raise OutputError(f"{root}: cannot remove a killed run's temporary files "
                          f"({exc.strerror or exc})") from None


def remove_output(path) -> None:
    """Remove the file ``path`` if it exists (the output that marks a run's results
    complete, removed before they are rewritten); an ``OSError`` is an ``OutputError``."""
    try:
        Path(path).unlink(missing_ok=True)
    except OSError as exc:
        raise OutputError(f"{path}: cannot remove ({exc.strerror or exc})") from None


def check_telescope(config) -> None:
    """Read the array layout of ``config`` (a :class:`~radioshear.config.Config`) and
    build its instrument, so that a bad layout file fails before anything is written.

    Raises
    ------
    LayoutError
        The layout file is unreadable or malformed.
    """
    from ..telescope.instrument import instrument

    instrument(config.telescope)


@contextlib.contextmanager
def removed_if_failed(root):
    """Remove ``root`` if the block fails, ``root`` did not exist before it, and it holds
    nothing but ``manifest.json`` files (no result a resumed run could reuse)."""
    root = Path(root)
    existed = root.exists() or root.is_symlink()
    try:
        yield
    except BaseException:
        if not existed and root.is_dir() and not root.is_symlink():
            with contextlib.suppress(OSError):
                if all(p.is_dir() or p.name == MANIFEST for p in root.rglob("*")):
                    shutil.rmtree(root)
        raise


def _clear(root: Path, names) -> None:
    for name in names:
        p = root / name
        with contextlib.suppress(FileNotFoundError):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
