"""Observation: model visibilities and noise of a pointing, and the per-source record.

Nothing here images (that is :mod:`radioshear.imaging`, one layer up) or simulates a
source end to end (:mod:`radioshear.simulate`, above imaging).
"""

from .noise import draw_noise, per_visibility
from .predict import predict_exponential, predict_image, shear_matrix
from .record import Observation, Visibilities

__all__ = ["predict_exponential", "predict_image", "shear_matrix", "Observation",
           "Visibilities", "draw_noise", "per_visibility"]
