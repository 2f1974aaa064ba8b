"""What every figure module shares: matplotlib (Agg, imported lazily) and the PNG writer."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..io.atomic import write_bytes

__all__ = ["pyplot", "save_png", "as_float_array"]


def pyplot():
    """``matplotlib.pyplot`` with the Agg backend (no display needed), imported on first use."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path, *, dpi: int) -> Path:
    """Write ``fig`` to ``path`` as PNG, atomically (:mod:`radioshear.io.atomic`), and close it."""
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=dpi)
    finally:
        pyplot().close(fig)
    return write_bytes(Path(path), buf.getvalue())


def as_float_array(values) -> np.ndarray:
    """A list with ``None`` for missing values (as in ``shear.json``) as a float array."""
    return np.array([np.nan if v is None else v for v in values], float)
