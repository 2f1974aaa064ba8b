"""Deconvolution: multi-scale CLEAN, used by image-domain shape methods."""

from .msclean import CleanBeam, CleanResult, MSClean, MSCleanConfig, fit_clean_beam, msclean

__all__ = ["CleanBeam", "CleanResult", "MSClean", "MSCleanConfig", "fit_clean_beam", "msclean"]
