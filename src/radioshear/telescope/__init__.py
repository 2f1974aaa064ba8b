"""Telescope: array layouts, the site, earth-rotation uv coverage, the radiometer equation,
and the :class:`Instrument` (array + track + channels) a pointing is observed with."""

from .instrument import Instrument, instrument
from .layout import LAYOUTS, Layout, load_layout
from .radiometer import baseline_sigma_jy, sefd_jy
from .uvcoverage import UVCoverage, compute_uvw, hour_angles

__all__ = ["LAYOUTS", "Layout", "load_layout", "baseline_sigma_jy", "sefd_jy",
           "UVCoverage", "compute_uvw", "hour_angles", "Instrument", "instrument"]
