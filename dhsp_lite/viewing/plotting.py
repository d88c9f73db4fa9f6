"""Static matplotlib pictures of meshes, colored point clouds, edge neighbourhoods and fit histories.

For notebooks and reports where an interactive pythreejs view (``dhsp_lite.viewing.viewer``) is not
wanted or cannot render. Meshes are projected orthographically for a z-up camera at elevation
``elev`` / azimuth ``azim`` (degrees) and painted far to near with flat two-sided shading;
:func:`splat` draws a point cloud with the same camera (back-facing points dropped when normals
are given), so a mesh and its points drawn with the same angles line up. UV maps are drawn by
:mod:`dhsp_lite.viewing.plot_maps`. Every function draws on axes it is given and returns nothing or a count; none
calls ``plt.show``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.collections import LineCollection, PolyCollection

from dhsp_lite.io import PointCloud
from dhsp_lite.meshcheck import check_mesh
from dhsp_lite.prior3d.meshnet import MeshTopology

__all__ = ["view_basis", "view_angles", "draw_mesh", "splat", "draw_edge_neighbourhood", "plot_history"]

MESH_COLOR = (0.62, 0.70, 0.86)
NEIGHBOUR_COLORS = {"a": "#d62728", "b": "#2ca02c", "c": "#ff7f0e", "d": "#1f77b4"}


def view_basis(elev: float, azim: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Screen right, screen up and toward-camera unit vectors for a z-up camera.

    Args:
        elev: elevation in degrees.
        azim: azimuth in degrees.

    Returns:
        Three (3,) unit vectors: right, up, toward the camera.
    """
    e, a = np.radians(elev), np.radians(azim)
    toward = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    right = np.array([-np.sin(a), np.cos(a), 0.0])
    up = np.cross(toward, right)
    return right, up, toward


def view_angles(direction: np.ndarray) -> tuple[float, float]:
    """Elevation and azimuth (degrees) of a camera looking back along ``direction``.

    Args:
        direction: (3,) vector from the object toward the camera (need not be unit).

    Returns:
        ``(elev, azim)`` such that :func:`view_basis` gives ``toward = direction / |direction|``.

    Raises:
        ValueError: for a zero or non-finite direction.
    """
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    norm = float(np.linalg.norm(d))
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError("the view direction must be a finite non-zero 3-vector")
    d = d / norm
    return float(np.degrees(np.arcsin(np.clip(d[2], -1.0, 1.0)))), float(np.degrees(np.arctan2(d[1], d[0])))


def draw_mesh(
    ax,
    vertices: np.ndarray,
    faces: np.ndarray,
    elev: float = 20.0,
    azim: float = -60.0,
    color: tuple[float, float, float] = MESH_COLOR,
    edgecolor: str | tuple | None = None,
    linewidth: float = 0.2,
    light: tuple[float, float, float] = (0.4, -0.3, 1.0),
    title: str | None = None,
    extent: float | None = None,
    highlight: np.ndarray | None = None,
    highlight_color: str = "black",
) -> int:
    """Draw a triangle mesh on 2D axes: orthographic, painted far to near, flat-shaded.

    Shading is two-sided (``0.35 + 0.65 |n . l|`` with the light given in camera
    coordinates: right, up, toward), so inward-facing or flipped triangles are lit like
    the others; faces are painted by mean depth, which is exact for convex parts and a good
    approximation for the small triangles of a fitted mesh.

    Args:
        ax: matplotlib axes (2D).
        vertices: (V, 3) positions.
        faces: (F, 3) vertex indices.
        elev: camera elevation in degrees.
        azim: camera azimuth in degrees.
        color: base RGB in [0, 1].
        edgecolor: colour of the triangle edges (None: no edges).
        linewidth: width of the triangle edges.
        light: light direction in camera coordinates (right, up, toward).
        title: axes title.
        extent: half-width of the square view around the projected centre (None: fit the mesh).
        highlight: (K, 2) vertex index pairs drawn as thick lines on top of the mesh.
        highlight_color: colour of those lines.

    Returns:
        Number of faces drawn.

    Raises:
        ValueError: on bad shapes or indices.
    """
    vertices, faces = check_mesh(vertices, faces)
    right, up, toward = view_basis(elev, azim)
    tri = vertices[faces]  # (F, 3, 3)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-15)
    light_world = np.asarray(light, dtype=np.float64) @ np.stack([right, up, toward])
    light_world /= np.linalg.norm(light_world)
    shade = 0.35 + 0.65 * np.abs(normals @ light_world)
    order = np.argsort(tri.mean(axis=1) @ toward)  # far to near
    xy = np.stack([tri @ right, tri @ up], axis=-1)[order]  # (F, 3, 2)
    rgb = np.clip(shade[order, None] * np.asarray(color, dtype=np.float64)[None, :], 0.0, 1.0)
    ax.add_collection(
        PolyCollection(
            xy,
            facecolors=rgb,
            edgecolors=rgb if edgecolor is None else edgecolor,
            linewidths=linewidth if edgecolor is not None else 0.3,
        )
    )
    if highlight is not None:
        pairs = vertices[np.asarray(highlight, dtype=np.int64).reshape(-1, 2)]  # (K, 2, 3)
        segs = np.stack([pairs @ right, pairs @ up], axis=-1)
        ax.add_collection(LineCollection(segs, colors=highlight_color, linewidths=2.5))
    _frame(ax, xy.reshape(-1, 2), extent)
    if title:
        ax.set_title(title, fontsize=9)
    return int(len(faces))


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


def _frame(ax, xy: np.ndarray, extent: float | None) -> None:
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    centre = 0.5 * (lo + hi)
    half = 0.52 * float((hi - lo).max()) if extent is None else float(extent)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal")
    ax.set_axis_off()


def draw_edge_neighbourhood(
    ax,
    vertices: np.ndarray,
    faces: np.ndarray,
    topology: MeshTopology,
    edge: int,
    title: str | None = None,
) -> np.ndarray:
    """Draw one edge, its two faces and its four MeshCNN neighbours ``a, b, c, d``, labelled.

    The view looks along the mean normal of the edge's two faces, so the "diamond" of the
    two faces is seen almost flat; the faces around it are drawn in light grey. Face 1 (which
    gives ``a, b``) and face 2 (``c, d``) are tinted and labelled.

    Args:
        ax: matplotlib axes (2D).
        vertices: (V, 3) positions.
        faces: (F, 3) vertex indices (the faces ``topology`` was built from).
        topology: :func:`~dhsp_lite.prior3d.meshnet.build_edge_topology` of ``faces``.
        edge: index of the edge to show.
        title: axes title.

    Returns:
        (4,) int64 the neighbour edges ``(a, b, c, d)`` that were drawn.

    Raises:
        ValueError: for an edge index out of range or a boundary edge.
    """
    vertices, faces = check_mesh(vertices, faces)
    if not 0 <= edge < topology.n_edges:
        raise ValueError(f"edge {edge} is out of range [0, {topology.n_edges})")
    f1, f2 = (int(f) for f in topology.edge_faces[edge])
    if f2 < 0:
        raise ValueError(f"edge {edge} is a boundary edge (it has one face)")
    tri = vertices[faces[[f1, f2]]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]).sum(axis=0)
    right, up, toward = view_basis(*view_angles(n))
    centre = vertices[topology.edges[edge]].mean(axis=0)

    def project(p: np.ndarray) -> np.ndarray:
        q = np.asarray(p) - centre
        return np.stack([q @ right, q @ up], axis=-1)

    # The faces that share a vertex with the diamond, front-facing ones only.
    diamond = np.unique(faces[[f1, f2]])
    ring = np.flatnonzero(np.isin(faces, diamond).any(axis=1))
    fn = np.cross(
        vertices[faces[ring, 1]] - vertices[faces[ring, 0]],
        vertices[faces[ring, 2]] - vertices[faces[ring, 0]],
    )
    ring = ring[np.abs(fn @ toward) > 0.2 * np.linalg.norm(fn, axis=1)]
    ax.add_collection(
        PolyCollection(
            project(vertices[faces[ring]]), facecolors="#f2f2f2", edgecolors="#bbbbbb", linewidths=0.8
        )
    )
    for f, label, tint in ((f1, "face 1", "#fde0dd"), (f2, "face 2", "#deebf7")):
        poly = project(vertices[faces[f]])
        ax.add_collection(PolyCollection([poly], facecolors=tint, edgecolors="none"))
        ax.text(*poly.mean(axis=0), label, ha="center", va="center", fontsize=8, color="#555555")

    gemm = topology.gemm[edge]
    segs = project(vertices[topology.edges[gemm]])  # (4, 2, 2)
    for (name, color), seg in zip(NEIGHBOUR_COLORS.items(), segs, strict=True):
        ax.add_collection(LineCollection([seg], colors=color, linewidths=3.0))
        mid = seg.mean(axis=0)
        ax.text(*(mid * 1.25), name, color=color, fontsize=12, fontweight="bold", ha="center", va="center")
    e_seg = project(vertices[topology.edges[edge]])
    ax.add_collection(LineCollection([e_seg], colors="black", linewidths=3.5))
    along = e_seg[1] - e_seg[0]
    beside = 0.12 * np.array([-along[1], along[0]])
    ax.text(*(e_seg[0] + 0.3 * along + beside), "e", fontsize=12, fontweight="bold", ha="center", va="center")
    _frame(ax, project(vertices[faces[ring]]).reshape(-1, 2), None)
    if title:
        ax.set_title(title, fontsize=9)
    return np.asarray(gemm, dtype=np.int64)


def plot_history(
    ax,
    history: Sequence[dict],
    keys: Sequence[str] = ("chamfer", "edge"),
    scales: Sequence[float] | None = None,
    log: bool = True,
    label_prefix: str = "",
    stage_lines: bool = True,
    **line_kwargs,
) -> None:
    """Plot per-step loss terms of a fit against the step count over all stages.

    Args:
        ax: matplotlib axes.
        history: one dict per step with the ``keys`` (and ``stage``), as in
            :class:`~dhsp_lite.prior3d.fit.Prior3DResult.history`.
        keys: the terms to plot.
        scales: a factor per key (e.g. the edge weight, to plot the weighted term); None: 1.
        log: logarithmic y axis.
        label_prefix: text put before each legend label.
        stage_lines: dashed vertical lines where a new stage starts.
        **line_kwargs: passed to ``ax.plot`` (e.g. ``color``, ``alpha``).

    Raises:
        ValueError: for an empty history or a key it does not hold.
    """
    if len(history) == 0:
        raise ValueError("the history is empty: nothing to plot")
    missing = [k for k in keys if k not in history[0]]
    if missing:
        raise ValueError(f"the history has no {missing}; it holds {sorted(history[0])}")
    scales = [1.0] * len(keys) if scales is None else list(scales)
    if len(scales) != len(keys):
        raise ValueError(f"{len(scales)} scales given for {len(keys)} keys")
    steps = np.arange(len(history))
    for key, scale in zip(keys, scales, strict=True):
        values = scale * np.array([h[key] for h in history], dtype=np.float64)
        label = f"{label_prefix}{key}" if scale == 1.0 else f"{label_prefix}{scale:g} x {key}"
        ax.plot(steps, values, label=label, **line_kwargs)
    if stage_lines and "stage" in history[0]:
        stages = np.array([h["stage"] for h in history])
        for s in np.flatnonzero(np.diff(stages)) + 1:
            ax.axvline(s, color="grey", linestyle="--", linewidth=0.8)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("step (all stages)")
