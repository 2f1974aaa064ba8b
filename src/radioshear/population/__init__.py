"""Galaxy population: T-RECS-like star-forming galaxies, their priors and GalSim images."""

from .catalogue import CATALOGUE_COLUMNS, Galaxy, draw_galaxy, draw_position
from .render import galsim_profile, render_galaxy

__all__ = ["CATALOGUE_COLUMNS", "Galaxy", "draw_galaxy", "draw_position", "galsim_profile",
           "render_galaxy"]
