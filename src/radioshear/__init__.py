"""radioshear: radio weak lensing with SKA-Mid -- simulator, shape methods, shear metrics.

The pipeline runs one way (see ``docs/architecture.md``)::

    population -> telescope -> observation -> imaging -> methods -> shear
         io (datasets, Measurement Sets, FITS) / pipeline (sharding, Dask) / cli

Conventions (ellipticity, axes, uv signs) are in :mod:`radioshear.conventions`; constants
with their derivations in :mod:`radioshear.constants`.  Heavy modules import lazily.
"""

__version__ = "0.1.0"
