"""Move inputs into a unit box and back.

The networks' learning rates assume objects of size about 1, so the pipeline
fits in a normalised frame (bounding-box centre at the origin, longest side 1)
and returns results in the input's coordinates. This is also the frame that
``docs/EVALUATION.md`` scores in, with the ground truth's box instead of the input's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass(frozen=True)
class Normalization:
    """A similarity ``x -> (x - center) * scale``.

    Attributes:
        center: array of shape (3,), the bounding-box centre.
        scale: 1 / longest bounding-box side.
    """

    center: np.ndarray
    scale: float

    @classmethod
    def fit(cls, points: np.ndarray) -> Normalization:
        """Return the transform that maps the bounding box of ``points`` (N, 3) to a unit box.

        Raises:
            ValueError: if the points have no extent.
        """
        points = np.asarray(points, dtype=np.float64)
        lo, hi = points.min(axis=0), points.max(axis=0)
        extent = float((hi - lo).max())
        if not np.isfinite(extent) or extent <= 0.0:
            raise ValueError("points have no extent: cannot normalise")
        return cls(center=(lo + hi) / 2.0, scale=1.0 / extent)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map points (N, 3) into the unit frame."""
        return (np.asarray(points, dtype=np.float64) - self.center) * self.scale

    def invert(self, points: np.ndarray) -> np.ndarray:
        """Map points (N, 3) from the unit frame back to input coordinates."""
        return np.asarray(points, dtype=np.float64) / self.scale + self.center

    def apply_mesh(self, mesh: trimesh.Trimesh) -> trimesh.Trimesh:
        """Return a copy of ``mesh`` with its vertices mapped into the unit frame."""
        out = mesh.copy()
        out.vertices = self.apply(mesh.vertices)
        return out

    def invert_mesh(self, mesh: trimesh.Trimesh) -> trimesh.Trimesh:
        """Return a copy of ``mesh`` with its vertices mapped back to input coordinates."""
        out = mesh.copy()
        out.vertices = self.invert(mesh.vertices)
        return out

    def to_dict(self) -> dict:
        """JSON-friendly form."""
        return {"center": [float(c) for c in self.center], "scale": float(self.scale)}

    @classmethod
    def from_dict(cls, data: dict) -> Normalization:
        """Inverse of :meth:`to_dict`."""
        return cls(center=np.asarray(data["center"], dtype=np.float64), scale=float(data["scale"]))
