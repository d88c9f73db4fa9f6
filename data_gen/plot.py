"""Quick static pictures of colored point clouds with matplotlib (no OpenGL needed).

:func:`splat` projects the points orthographically for a camera at elevation
``elev`` / azimuth ``azim`` (degrees, z up), drops the points whose normal
faces away from the camera (when normals are given) and paints the rest far
to near, so dense clouds look like an opaque surface.

The camera is :func:`dhsp_lite.plotting.view_basis` (re-exported here).
"""

from __future__ import annotations

import numpy as np

from dhsp_lite.io import PointCloud
from dhsp_lite.plotting import view_basis


def _auto_size(ax, points: np.ndarray, x: np.ndarray, y: np.ndarray) -> float:
    """Marker area (points²) whose diameter is 1.8 median 3D nearest-neighbour distances on screen."""
    from scipy.spatial import cKDTree

    if len(points) < 2 or len(x) == 0:
        return 4.0
    spacing = float(np.median(cKDTree(points).query(points, k=2)[0][:, 1]))
    fig = ax.figure
    bbox = ax.get_window_extent().transformed(fig.dpi_scale_trans.inverted())  # inches
    extent = max(float(np.ptp(x)), float(np.ptp(y)), 1e-12)
    points_per_unit = 72.0 * min(bbox.width, bbox.height) / extent
    return float(np.clip((1.8 * spacing * points_per_unit) ** 2, 0.5, 400.0))


def splat(
    ax,
    cloud: PointCloud,
    elev: float = 20.0,
    azim: float = -60.0,
    size: float | None = None,
    cull: bool = True,
    title: str | None = None,
) -> int:
    """Draw a colored point cloud on 2D matplotlib axes as seen from (elev, azim).

    Args:
        ax: matplotlib axes (2D).
        cloud: the points; colours grey when None; normals used for culling.
        elev: camera elevation in degrees.
        azim: camera azimuth in degrees.
        size: marker area in points²; None: large enough for neighbouring
            points to touch (from the median nearest-neighbour distance).
        cull: drop back-facing points (needs ``cloud.normals``).
        title: axes title.

    Returns:
        Number of points drawn.
    """
    right, up, toward = view_basis(elev, azim)
    pts = cloud.points
    keep = np.ones(len(pts), dtype=bool)
    if cull and cloud.normals is not None:
        keep = cloud.normals @ toward > 0.0
    depth = pts[keep] @ toward
    order = np.argsort(depth)
    shown = pts[keep][order]
    colors = (0.6, 0.6, 0.62) if cloud.colors is None else cloud.colors[keep][order]
    x, y = shown @ right, shown @ up
    ax.set_aspect("equal")
    if size is None:
        size = _auto_size(ax, pts, x, y)
    ax.scatter(x, y, c=colors, s=size, marker="o", linewidths=0)
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=9)
    return int(keep.sum())


__all__ = ["splat", "view_basis"]
