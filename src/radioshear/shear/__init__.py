"""Shear recovery estimators: M and C with errors, bootstraps, selection curves.

* :mod:`radioshear.shear.estimators` -- per-field (weighted) mean shears, the linear fit
  ``γ_meas = (1 + M) γ_true + C``, bootstraps over fields and over pairs, selection curves.
* figures of a shear run: :mod:`radioshear.plotting.shear`.

Shear fields are simulated by :mod:`radioshear.simulate.fields` and measured by
:func:`radioshear.pipeline.fields.measure_field`; the sharded, resumable Dask driver is
:func:`radioshear.pipeline.shear.run_shear`; the command line is ``radioshear shear``
(:mod:`radioshear.cli.shear`).
"""

from .estimators import CUTS, ESTIMATORS, field_shears, fit_bias, selection_curves, shear_bias

__all__ = ["CUTS", "ESTIMATORS", "field_shears", "fit_bias", "selection_curves", "shear_bias"]
