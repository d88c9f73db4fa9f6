"""The one check of a triangle mesh given as arrays (vertices, faces), used by every stage that takes one."""

from __future__ import annotations

import numpy as np

__all__ = ["check_mesh"]


def check_mesh(vertices: np.ndarray, faces: np.ndarray, min_size: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices, faces)`` as contiguous float64 (V, 3) and int64 (F, 3) arrays, or a ``ValueError``.

    Args:
        vertices: (V, 3) positions (finite).
        faces: (F, 3) integer vertex indices into ``vertices``.
        min_size: the least V and F accepted (1; 4 where a closed surface is needed).

    Returns:
        The checked (vertices, faces).

    Raises:
        ValueError: naming the problem: a shape, too few vertices or faces, non-integer or
            out-of-range indices, NaN or infinite positions.
    """
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or vertices.shape[0] < min_size:
        raise ValueError(f"vertices must be (V, 3) with V >= {min_size}, got shape {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] < min_size:
        raise ValueError(f"faces must be (F, 3) with F >= {min_size}, got shape {faces.shape}")
    if faces.dtype.kind not in "iu":
        if not np.array_equal(faces, np.round(faces)):
            raise ValueError(f"faces must hold integer vertex indices, got dtype {faces.dtype}")
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError(f"faces index vertices outside [0, {len(vertices)})")
    if not np.isfinite(vertices).all():
        raise ValueError("vertices contain NaN or infinite values")
    return vertices, faces
