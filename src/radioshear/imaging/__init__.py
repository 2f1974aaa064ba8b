"""Imaging: Briggs weights, dirty images and PSFs (ducc0), the one imaging step
(:func:`image_visibilities`, :class:`PointingImager`), the PSF operator and the exact fast
image path."""

from .dirty import dirty_image, grid_image, noise_rms, psf_image
from .fastpath import NoiseTiler, tile_correlation
from .gridder import PointingGridder
from .imager import ImagedPointing, PointingImager, image_visibilities
from .psf_operator import PSFConvolver, PSFOperator, psf_transfer
from .weighting import grid_density, imaging_weights, per_visibility

__all__ = ["dirty_image", "grid_image", "noise_rms", "psf_image", "NoiseTiler",
           "tile_correlation", "PointingGridder", "ImagedPointing", "PointingImager",
           "image_visibilities", "PSFConvolver", "PSFOperator", "psf_transfer", "grid_density",
           "imaging_weights", "per_visibility"]
