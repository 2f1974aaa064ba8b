"""Imaging: Briggs weights, dirty images and PSFs (ducc0), and the exact fast image path."""

from .dirty import dirty_image, grid_image, noise_rms, psf_image
from .fastpath import NoiseTiler, PSFConvolver, tile_correlation
from .weighting import grid_density, imaging_weights, per_visibility

__all__ = ["dirty_image", "grid_image", "noise_rms", "psf_image", "NoiseTiler", "PSFConvolver",
           "tile_correlation", "grid_density", "imaging_weights", "per_visibility"]
