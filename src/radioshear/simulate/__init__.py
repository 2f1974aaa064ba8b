"""The simulation stage (above imaging): single-source pointings and shear fields.

* :mod:`~radioshear.simulate.seeds` -- the seed streams of sources and fields.
* :mod:`~radioshear.simulate.pointing` -- :class:`Pointing`: one pointing's uv coverage,
  noise and imager, built once, observing sky models (fast or visibility path).
* :mod:`~radioshear.simulate.source` -- :func:`simulate_source`, :func:`observe`: one
  galaxy in its own pointing (datasets, benchmarks).
* :mod:`~radioshear.simulate.fields` -- shear fields: one pointing and one shear per
  field, rings of rotated galaxies, :func:`field_images` (the generator the pipeline's
  measurement loop consumes, :mod:`radioshear.pipeline.fields`), and the pieces the
  fast visibility path uses without images (:func:`draw_field`, :func:`field_members`,
  :func:`lensed_model`, :func:`row_values`).
"""

from .fields import (
    PROTOCOLS,
    FieldDraw,
    FieldPointing,
    draw_field,
    draw_pointing,
    draw_shear,
    field_images,
    field_members,
    lensed_model,
    ring_members,
    row_values,
    signs_of,
)
from .pointing import PATHS, Pointing
from .seeds import FIELD_STREAMS, field_streams, source_seed, source_streams
from .source import observe, simulate_source

__all__ = ["PROTOCOLS", "FieldPointing", "FieldDraw", "draw_field", "field_members",
           "lensed_model", "row_values", "draw_pointing", "draw_shear", "field_images",
           "ring_members", "signs_of", "PATHS", "Pointing", "FIELD_STREAMS", "field_streams",
           "source_seed", "source_streams", "observe", "simulate_source"]
