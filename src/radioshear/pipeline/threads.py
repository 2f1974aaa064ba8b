"""One BLAS / OpenMP thread wherever bits must not depend on the machine.

OpenBLAS splits a matrix product differently for different thread counts, and the sums it
forms then round differently (about 5e-16 relative in a dataset's ``dirty`` and
``noise_rms``).  Dask workers run with one thread; the inline path (``workers = 1``) runs
in the main process, where OpenBLAS would use every core.  So every task runs under
:func:`pinned_threads`, which sets the thread count of every OpenBLAS and OpenMP library
loaded in the process to 1 (through their own C entry points, as ``threadpoolctl`` does,
which is not a dependency), and local Dask workers are spawned with
``OMP_NUM_THREADS = OPENBLAS_NUM_THREADS = MKL_NUM_THREADS = 1`` (:data:`WORKER_ENV`).
The previous counts are restored when the block ends.
"""

from __future__ import annotations

import contextlib
import ctypes
import os

__all__ = ["pinned_threads", "WORKER_ENV"]

#: Environment of local Dask worker processes (read by the libraries at load time).
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

_OPENBLAS = (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
             ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
             ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
             ("openblas_get_num_threads", "openblas_set_num_threads"))
_OMP = ("omp_get_max_threads", "omp_set_num_threads")


def _loaded_libraries() -> list[str]:
    """Paths of the BLAS and OpenMP shared libraries loaded in this process (Linux)."""
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as fh:
            paths = {line.split()[-1] for line in fh if ".so" in line}
    except OSError:
        return []
    return sorted(p for p in paths if os.path.isabs(p) and any(
        key in os.path.basename(p).lower() for key in ("openblas", "gomp", "libomp", "iomp")))


def _controls() -> list[tuple]:
    """``(getter, setter)`` C functions of every loaded thread pool."""
    found = []
    for path in _loaded_libraries():
        try:
            lib = ctypes.CDLL(path, mode=os.RTLD_NOLOAD | ctypes.RTLD_GLOBAL)
        except OSError:
            continue
        for get, set_ in (*_OPENBLAS, _OMP):
            if hasattr(lib, get) and hasattr(lib, set_):
                found.append((getattr(lib, get), getattr(lib, set_)))
                break
    return found


@contextlib.contextmanager
def pinned_threads(n: int = 1):
    """Run the block with ``n`` BLAS/OpenMP threads in every loaded library (module
    docstring); the previous counts are restored afterwards."""
    import numpy.linalg  # noqa: F401 - load both OpenBLAS copies before pinning them
    import scipy.linalg  # noqa: F401

    saved = []
    for get, set_ in _controls():
        get.restype = ctypes.c_int
        old = int(get())
        set_(ctypes.c_int(n))
        saved.append((set_, old))
    try:
        yield
    finally:
        for set_, old in saved:
            set_(ctypes.c_int(old))
