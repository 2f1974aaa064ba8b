"""Shear recovery: shear fields, rotated pairs, M and C with errors, selection curves.

* :mod:`radioshear.shear.fields` -- one pointing and one shear per field, rings of rotated
  galaxies, the ``pairs`` and ``paired-noise`` protocols, the fast image path per field.
* :mod:`radioshear.shear.estimators` -- per-field (weighted) mean shears, the linear fit
  ``γ_meas = (1 + M) γ_true + C``, bootstraps over fields and over pairs, selection curves.
* :mod:`radioshear.shear.plots` -- selection-curve and field-fit figures.

The sharded, resumable Dask driver is :func:`radioshear.pipeline.shear.run_shear`; the
command line is ``radioshear shear`` (:mod:`radioshear.cli.shear`).
"""

from .estimators import CUTS, ESTIMATORS, field_shears, fit_bias, selection_curves, shear_bias
from .fields import PROTOCOLS, FieldImager, ring_members, simulate_field

__all__ = ["CUTS", "ESTIMATORS", "PROTOCOLS", "FieldImager", "field_shears", "fit_bias",
           "ring_members", "selection_curves", "shear_bias", "simulate_field"]
