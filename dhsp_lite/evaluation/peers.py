"""Peer reconstructions to report beside dhsp-lite (``docs/EVALUATION.md``, *Peers*), via pymeshlab.

- :func:`screened_poisson`: normals from k nearest neighbours (MeshLab's
  ``compute_normal_for_point_clouds``, oriented consistently by propagation over a neighbour
  graph, then flipped as a whole to point outward), screened Poisson with ``threads=1``, input
  colours carried to the vertices, optional trimming of the lowest-density vertices.
- :func:`mc_apss`, :func:`mc_rimls`: marching cubes of the APSS / RIMLS implicit surfaces
  (the paper's supplement), with colours copied from the nearest input point.

The benchmark tunes Poisson per condition over :data:`POISSON_SETTINGS` (a win over an untuned
Poisson is no win).
"""

from __future__ import annotations

import numpy as np
import pymeshlab
import trimesh
from scipy.spatial import cKDTree

from dhsp_lite.io import PointCloud

# (k neighbours for normals, fraction of lowest-density vertices trimmed). k = 10 suits clean or
# sparse input; k ≈ 60 and a 10 % trim lift Poisson at 1 % noise from F@1 % ≈ 40 to ≈ 90.
POISSON_SETTINGS: list[tuple[int, float]] = [
    (10, 0.0),
    (10, 0.1),
    (30, 0.0),
    (30, 0.1),
    (60, 0.0),
    (60, 0.1),
    (100, 0.1),
]


def _meshset(pc: PointCloud, normals: np.ndarray | None = None) -> pymeshlab.MeshSet:
    kwargs: dict[str, np.ndarray] = {"vertex_matrix": np.ascontiguousarray(pc.points, dtype=np.float64)}
    if normals is not None:
        kwargs["v_normals_matrix"] = np.ascontiguousarray(normals, dtype=np.float64)
    if pc.colors is not None:
        rgba = np.hstack([pc.colors, np.ones((len(pc), 1))])
        kwargs["v_color_matrix"] = np.ascontiguousarray(rgba, dtype=np.float64)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(**kwargs))
    return ms


def estimate_normals(pc: PointCloud, k: int = 10, smooth_iter: int = 0) -> np.ndarray:
    """Unit normals from k-nearest-neighbour plane fits, consistently oriented, pointing outward.

    MeshLab orients them by propagation over the neighbour graph; the whole set is then flipped
    if most normals point towards the centroid (right for closed, roughly star-shaped objects).

    Args:
        pc: the points (N, 3).
        k: neighbours per plane fit (≥ 3).
        smooth_iter: MeshLab normal smoothing iterations.

    Returns:
        Array (N, 3).
    """
    if k < 3:
        raise ValueError(f"k must be at least 3 for a plane fit, got {k}")
    if len(pc) <= k:
        raise ValueError(f"need more than k = {k} points to estimate normals, got {len(pc)}")
    ms = _meshset(PointCloud(pc.points))
    ms.compute_normal_for_point_clouds(k=int(k), smoothiter=int(smooth_iter), flipflag=False)
    normals = np.asarray(ms.current_mesh().vertex_normal_matrix(), dtype=np.float64).copy()
    outward = np.sum(normals * (pc.points - pc.points.mean(axis=0)), axis=1)
    if np.mean(outward > 0) < 0.5:
        normals = -normals
    return normals


def carry_colors(vertices: np.ndarray, pc: PointCloud, k: int = 1) -> np.ndarray | None:
    """Colours (V, 3) for vertices: the mean colour of their k nearest input points, or None."""
    if pc.colors is None:
        return None
    _, idx = cKDTree(pc.points).query(vertices, k=k, workers=2)
    return pc.colors[idx] if k == 1 else pc.colors[idx].mean(axis=1)


def _to_trimesh(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None) -> trimesh.Trimesh:
    """A trimesh of (V, 3) vertices and (F, 3) faces, with (V, 3) vertex colours in [0, 1] when given."""
    mesh = trimesh.Trimesh(
        vertices=np.asarray(vertices, dtype=np.float64), faces=np.asarray(faces, dtype=np.int64), process=False
    )
    if colors is not None:
        rgba = np.clip(np.round(np.hstack([colors[:, :3], np.ones((len(colors), 1))]) * 255.0), 0, 255)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=rgba.astype(np.uint8))
    return mesh


def trim_low_density(mesh: trimesh.Trimesh, density: np.ndarray, fraction: float) -> trimesh.Trimesh:
    """Drop the ``fraction`` of vertices with the lowest density, with their faces.

    Args:
        mesh: the mesh (V vertices).
        density: array (V,), e.g. screened Poisson's per-vertex quality.
        fraction: share of vertices to drop, in [0, 1).

    Returns:
        A new mesh without the dropped vertices and unreferenced ones (vertex colours kept).
    """
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"trim fraction must lie in [0, 1), got {fraction}")
    if fraction == 0.0:
        return mesh.copy()
    keep = density >= np.quantile(density, fraction)
    out = mesh.copy()
    out.update_faces(keep[out.faces].all(axis=1))
    out.remove_unreferenced_vertices()
    return out


def screened_poisson(
    pc: PointCloud,
    k_normals: int = 10,
    depth: int = 8,
    trim_fraction: float = 0.0,
    smooth_iter: int = 0,
) -> trimesh.Trimesh:
    """Screened Poisson reconstruction (pymeshlab, ``threads=1``) with colours at the vertices.

    Args:
        pc: the input points, with colours or not.
        k_normals: neighbours for normal estimation.
        depth: octree depth.
        trim_fraction: share of the lowest-density vertices to remove afterwards.
        smooth_iter: normal smoothing iterations.

    Returns:
        The mesh; vertex colours (interpolated by Poisson from the input colours) when ``pc`` has
        colours.
    """
    normals = estimate_normals(pc, k_normals, smooth_iter)
    ms = _meshset(pc, normals)
    ms.generate_surface_reconstruction_screened_poisson(depth=int(depth), threads=1, preclean=True)
    m = ms.current_mesh()
    colors = None
    if pc.colors is not None:
        colors = (
            np.asarray(m.vertex_color_matrix(), dtype=np.float64)[:, :3] if m.has_vertex_color() else None
        )
        if colors is None:
            colors = carry_colors(m.vertex_matrix(), pc)
    mesh = _to_trimesh(m.vertex_matrix(), m.face_matrix(), colors)
    density = np.asarray(m.vertex_scalar_array(), dtype=np.float64)
    return trim_low_density(mesh, density, trim_fraction)


def _mc(
    pc: PointCloud, filter_name: str, k_normals: int, resolution: int, filter_scale: float
) -> trimesh.Trimesh:
    normals = estimate_normals(pc, k_normals)
    ms = _meshset(PointCloud(pc.points), normals)
    getattr(ms, filter_name)(resolution=int(resolution), filterscale=float(filter_scale))
    m = ms.current_mesh()
    if m.face_number() == 0:
        raise ValueError(f"{filter_name} produced no surface (try a larger filter scale)")
    return _finite_mesh(m.vertex_matrix(), m.face_matrix(), pc, filter_name)


def _finite_mesh(vertices: np.ndarray, faces: np.ndarray, pc: PointCloud, what: str) -> trimesh.Trimesh:
    """The mesh without the vertices marching cubes left non-finite (and their faces), coloured from ``pc``.

    The MLS projections can leave NaN vertices where the surface is undefined (seen with APSS on
    o3d_sword); they would break every later KD-tree query.
    """
    vertices, faces = np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    finite = np.isfinite(vertices).all(axis=1)
    if not finite.all():
        faces = faces[finite[faces].all(axis=1)]
        if len(faces) == 0:
            raise ValueError(f"{what} produced no finite surface")
        used, inverse = np.unique(faces.reshape(-1), return_inverse=True)
        vertices, faces = vertices[used], inverse.reshape(-1, 3)
    return _to_trimesh(vertices, faces, carry_colors(vertices, pc))


def mc_apss(
    pc: PointCloud, k_normals: int = 10, resolution: int = 200, filter_scale: float = 2.0
) -> trimesh.Trimesh:
    """Marching cubes of the APSS (algebraic point set surface) of the points.

    Args:
        pc: the input points.
        k_normals: neighbours for normal estimation.
        resolution: marching-cubes grid resolution.
        filter_scale: MLS kernel support, in multiples of the local point spacing.

    Returns:
        The mesh, with vertex colours from the nearest input point when ``pc`` has colours.
    """
    return _mc(pc, "generate_marching_cubes_apss", k_normals, resolution, filter_scale)


def mc_rimls(
    pc: PointCloud, k_normals: int = 10, resolution: int = 200, filter_scale: float = 2.0
) -> trimesh.Trimesh:
    """Marching cubes of the RIMLS (robust implicit MLS) surface of the points.

    Args and returns as :func:`mc_apss`.
    """
    return _mc(pc, "generate_marching_cubes_rimls", k_normals, resolution, filter_scale)
