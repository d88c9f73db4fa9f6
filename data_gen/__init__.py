"""Synthetic inputs: procedural textured ground-truth meshes and colored point samples.

``make_shape`` builds a ground truth, ``sample_colored_points`` turns any
textured (or vertex-colored) mesh into a :class:`dhsp_lite.io.PointCloud`, and
``write_example`` writes an ``input.ply`` / ``gt.obj`` pair. The command line
is ``python -m data_gen``.
"""

from data_gen.sample import (
    sample_colored_points,
    sample_surface,
    texture_colors,
    write_example,
)
from data_gen.shapes import SHAPE_DESCRIPTIONS, SHAPES, WATERTIGHT, is_closed_surface, make_shape

__all__ = [
    "SHAPES",
    "SHAPE_DESCRIPTIONS",
    "WATERTIGHT",
    "is_closed_surface",
    "make_shape",
    "sample_colored_points",
    "sample_surface",
    "texture_colors",
    "write_example",
]
