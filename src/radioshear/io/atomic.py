"""Atomic output: every file radioshear writes appears whole or not at all.

One pattern, written once: the content goes to a temporary name beside the target
(``NAME.partial``), is flushed, and is renamed onto the target with :func:`os.replace`
(atomic on POSIX within one file system).  On any error, the temporary file is removed and
the error is re-raised as :class:`~radioshear.errors.OutputError` naming the target when it
is an ``OSError`` (disk full, permission denied, read-only file system, missing parent).

:func:`write_json` is the one JSON writer of the package: numpy scalars and arrays become
Python numbers and lists, paths strings, and non-finite floats ``null``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..errors import OutputError

__all__ = ["PARTIAL_SUFFIX", "atomic_path", "write_bytes", "write_text", "write_json",
           "to_jsonable", "remove_stale_partials"]

#: Suffix of a file being written; such a file is never read, and is removed on resume.
PARTIAL_SUFFIX = ".partial"


def _partial(path: Path) -> Path:
    return path.with_name(path.name + PARTIAL_SUFFIX)


@contextlib.contextmanager
def atomic_path(path, *, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; move it onto ``path`` when the block ends.

    Parameters
    ----------
    path : str or Path
        The file to (re)write.
    overwrite : bool
        If False and ``path`` exists, raise :class:`OutputError` before writing anything.

    Yields
    ------
    Path
        ``path`` + :data:`PARTIAL_SUFFIX`; the block writes the whole content there
        (a file or a directory).  If the block raises, the temporary is removed and nothing
        replaces ``path``.
    """
    path = Path(path)
    if not overwrite and path.exists():
        raise OutputError(f"{path}: already exists (pass overwrite=True to replace it)")
    tmp = _partial(path)
    _remove(tmp)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException as exc:
        _remove(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
        raise


def _remove(p: Path) -> None:
    import shutil

    with contextlib.suppress(FileNotFoundError):
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()


def write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``Path(path)``."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    return path


def write_text(path, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically; returns ``Path(path)``."""
    return write_bytes(path, text.encode("utf-8"))


def to_jsonable(x):
    """A JSON-safe copy of ``x``.

    dicts (keys as strings), lists and tuples recursively; numpy booleans, integers and
    floats as Python values; numpy arrays as lists; non-finite floats as ``None``; paths as
    strings.  Anything else is returned as it is (``json`` then refuses what it cannot
    write, rather than writing a silently wrong value).
    """
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return to_jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, os.PathLike):
        return os.fspath(x)
    return x


def write_json(path, data, *, indent: int = 2, sort_keys: bool = True) -> Path:
    """Write ``data`` as JSON (:func:`to_jsonable`, then strict ``json``) atomically."""
    text = json.dumps(to_jsonable(data), indent=indent, sort_keys=sort_keys, allow_nan=False)
    return write_text(path, text + "\n")


def remove_stale_partials(folder) -> list[Path]:
    """Remove the ``*.partial`` files and folders a killed run left in ``folder``."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    stale = sorted(folder.glob("*" + PARTIAL_SUFFIX))
    for p in stale:
        _remove(p)
    return stale


#: Suffix of the previous directory while :func:`atomic_dir` swaps a new one into place:
#: not :data:`PARTIAL_SUFFIX`, so that :func:`remove_stale_partials` never deletes the
#: only complete copy (a swap cut short is undone by the next :func:`atomic_dir` call).
OLD_SUFFIX = ".radioshear-old"


def _as_output_error(path: Path, exc: OSError) -> OutputError:
    return OutputError(f"{path}: cannot write ({exc.strerror or exc})")


def _recover_swap(path: Path, old: Path) -> None:
    """Undo what a run killed in the middle of :func:`atomic_dir`'s swap left: the previous
    directory comes back if nothing replaced it, else it is removed."""
    if not (old.exists() or old.is_symlink()):
        return
    if path.exists() or path.is_symlink():
        _remove(old)
    else:
        os.replace(old, path)


@contextlib.contextmanager
def atomic_dir(path, *, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary directory beside ``path``; move it onto ``path`` when the block ends.

    The directory counterpart of :func:`atomic_path`, for outputs that are directories
    (a Measurement Set).  The temporary is ``path`` + :data:`PARTIAL_SUFFIX`, a fixed name,
    so a run killed while writing leaves a stale temporary that the next call on the same
    ``path`` removes before it starts (as does :func:`remove_stale_partials`).  On every
    exit path other than success the temporary is removed.  An existing ``path`` is moved
    aside (``path`` + :data:`OLD_SUFFIX`), the new directory renamed onto ``path`` and the
    old one deleted; if that rename fails the old one is put back, and a swap cut short by
    a kill is undone by the next call.  Two writers of the same ``path`` at once are not
    supported.

    Parameters
    ----------
    path : str or Path
        The directory to create.  Its parent must exist.
    overwrite : bool
        Replace an existing ``path`` (a file or a directory).  If False and ``path``
        exists, raise :class:`OutputError` before anything is written.

    Yields
    ------
    Path
        The temporary path; it does not exist yet: the block creates it (``mkdir``, or a
        library that makes its own directory) and fills it.

    Raises
    ------
    OutputError
        ``path`` exists and ``overwrite`` is False; or an ``OSError`` (disk full, read-only
        file system, permission denied) in the block or the move, naming ``path``.
    """
    path = Path(path)
    tmp, old = _partial(path), path.with_name(path.name + OLD_SUFFIX)
    try:
        _recover_swap(path, old)
        _remove(tmp)
    except OSError as exc:
        raise _as_output_error(path, exc) from None
    if not overwrite and (path.exists() or path.is_symlink()):
        raise OutputError(f"{path}: already exists (pass overwrite=True to replace it)")
    try:
        yield tmp
        if not (tmp.exists() or tmp.is_symlink()):
            raise OutputError(f"{path}: nothing was written")
        if path.exists() or path.is_symlink():
            os.replace(path, old)
        try:
            os.replace(tmp, path)
        except OSError:
            if old.exists() or old.is_symlink():
                os.replace(old, path)
            raise
        with contextlib.suppress(OSError):  # the new directory is in place; a stale old
            _remove(old)  # one is removed by the next call
    except BaseException as exc:
        with contextlib.suppress(OSError):
            _remove(tmp)
        from ..errors import RadioshearError

        if isinstance(exc, OSError) and not isinstance(exc, RadioshearError):
            raise _as_output_error(path, exc) from None
        raise


__all__ += ["atomic_dir", "OLD_SUFFIX"]
