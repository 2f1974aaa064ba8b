"""Shape methods behind one interface: ``get_method(name).measure(observation)``.

Built in: ``moments`` (HSM on the dirty image), ``supercals`` (MS-CLEAN + HSM + two-level
calibration).  See :mod:`radioshear.methods.base` for the interface and result record.
"""

from .base import ShapeMethod, ShapeResult, flag_names
from .registry import available_methods, get_method, register

__all__ = ["ShapeMethod", "ShapeResult", "flag_names", "available_methods", "get_method",
           "register"]
