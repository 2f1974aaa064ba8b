"""Observation: visibilities and noise of a pointing, and the per-source record."""

from .predict import predict_exponential, predict_image, shear_matrix
from .record import Observation, Visibilities
from .simulate import (
    PATHS,
    Instrument,
    draw_noise,
    instrument,
    observe,
    simulate_source,
    snr_from_lag_psf,
    source_seed,
    source_streams,
)

__all__ = ["predict_exponential", "predict_image", "shear_matrix", "Observation",
           "Visibilities", "PATHS", "Instrument", "draw_noise", "instrument", "observe",
           "simulate_source", "source_seed", "source_streams", "snr_from_lag_psf"]
