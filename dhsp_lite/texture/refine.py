"""A finer mesh for the texture: the final mesh subdivided and laid onto the points.

The render of a textured mesh puts each texel where the mesh is, so a mesh a fraction of a point
spacing off the true surface shifts every colour edge in the picture, however good the colours
are. The 3D <-> 2D iterations stop at the preset's face count (``default``: 4,000), coarser than
the 25k points. :func:`refine_mesh` subdivides that mesh (Loop subdivision, which keeps a closed
manifold closed) and moves every vertex of the result along the normal of the least-squares
plane of its nearest input points onto that plane (:func:`plane_projection`). Along the normal
only, so the vertices do not slide toward each other (a k-nearest mean would pull the
subdivided vertices, about three points each at 25k points, onto shared means). With
``fit="quadric"`` (``default``) the vertices go onto local quadratic fits instead, which do not sink
into a curved surface as a plane does (:mod:`dhsp_lite.quadric`). Where that pass shuts itself (its
cross-validation finds the points no better than the mesh: position noise) the mesh is painted as it
is: planes through ten noisy points put the noise back (at 2 % noise the plane-refined mesh scored
up to 1.7 F@1 points under the mesh it refined).

:func:`painted_mesh_and_atlas` refines the mesh only where its atlas has texels enough for the
points (o3d_sword's thin blade, at 0.41 texels per point, stays as it is) and makes the refined
mesh an atlas of its own. (Cutting the coarse atlas with the mesh instead, the same charts with
each new uv vertex at its chart edge's midpoint, scored 0–0.16 dB lower on 7 of 7 shapes.)
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from dhsp_lite.config import REFINE_FITS, TextureConfig
from dhsp_lite.prior2d.atlas import Atlas, make_atlas
from dhsp_lite.prior2d.uvmap import project_points
from dhsp_lite.quadric import quadric_pass
from dhsp_lite.texture.bake import texel_density

__all__ = ["painted_mesh_and_atlas", "plane_projection", "refine_mesh"]


def plane_projection(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, k: int = 10, max_move: float = 1.0
) -> tuple[np.ndarray, int]:
    """Each vertex onto the least-squares plane of its ``k`` nearest input points, along that plane's normal.

    A point counts only if the mesh face its closest surface point lies on faces the vertex's way
    (positive dot product of that face's normal and the vertex normal), so that the points on the
    far side of a thin wall do not pull the plane into the wall: the plane is fitted to the ``k``
    nearest such points among the ``2 k`` nearest. A vertex with fewer than three, or whose move
    would be longer than ``max_move`` mean edge lengths, stays.

    Args:
        vertices: (V, 3) mesh vertices.
        faces: (F, 3) mesh faces.
        points: (N, 3) input points, the same frame, N ≥ 3.
        k: neighbours of each vertex (at most N).
        max_move: the longest move, in mean edge lengths of the mesh.

    Returns:
        The moved vertices (V, 3) and how many of them moved.

    Raises:
        ValueError: malformed arrays, fewer than three points, ``k`` < 3 or ``max_move`` ≤ 0.
    """
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"need (V, 3) vertices and (F, 3) faces, got {vertices.shape} and {faces.shape}")
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 3 or not np.isfinite(points).all():
        raise ValueError(f"need at least 3 finite (N, 3) points, got {points.shape}")
    if k < 3:
        raise ValueError(f"k must be >= 3 (a plane needs three points), got {k}")
    if not max_move > 0:
        raise ValueError(f"max_move must be > 0 (mean edge lengths), got {max_move}")
    k = min(int(k), len(points))
    wide = min(2 * k, len(points))  # candidates: the nearest k of them on the vertex's side count
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    face_normals = np.asarray(mesh.face_normals)
    vertex_normals = np.asarray(mesh.vertex_normals)
    point_face = project_points(vertices, faces, points)[0]
    _, idx = cKDTree(points).query(vertices, k=wide, workers=2)
    idx = np.asarray(idx).reshape(len(vertices), wide)
    facing = np.einsum("vkd,vd->vk", face_normals[point_face[idx]], vertex_normals) > 0.0
    weight = (facing & (np.cumsum(facing, axis=1) <= k)).astype(np.float64)
    count = weight.sum(axis=1)
    neighbours = points[idx]
    centre = np.einsum("vk,vkd->vd", weight, neighbours) / np.maximum(count, 1.0)[:, None]
    spread = neighbours - centre[:, None]
    cov = np.einsum("vk,vki,vkj->vij", weight, spread, spread)
    normal = np.linalg.eigh(cov)[1][:, :, 0]  # the direction of least spread
    step = np.einsum("vd,vd->v", centre - vertices, normal)
    edges = mesh.edges_unique_length
    limit = max_move * float(edges.mean())
    ok = (count >= 3) & (np.abs(step) <= limit)
    moved = vertices.copy()
    moved[ok] += step[ok, None] * normal[ok]
    return moved, int(ok.sum())


def refine_mesh(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, subdivisions: int = 1, k: int = 10,
    fit: str = "plane",
) -> tuple[np.ndarray, np.ndarray]:
    """The mesh Loop-subdivided ``subdivisions`` times, then each vertex laid onto the points.

    Args:
        vertices: (V, 3) mesh vertices (a closed manifold stays one).
        faces: (F, 3) mesh faces.
        points: (N, 3) input points, the same frame.
        subdivisions: Loop subdivisions (each one quadruples the faces); 0 returns the mesh as it is.
        k: neighbours of each vertex's plane.
        fit: ``"plane"``: :func:`plane_projection` with ``k`` neighbours; ``"quadric"``:
            :func:`dhsp_lite.quadric.quadric_pass` (its own neighbour count, by cross-validation);
            where that pass does not open (the points predict the surface no better than the mesh
            does: noise, or too few points) the mesh comes back as it is, not subdivided.

    Returns:
        vertices (V', 3) float64 and faces (4^s F, 3) int64, or the mesh as given (see ``fit``).

    Raises:
        ValueError: a negative ``subdivisions``, an unknown ``fit``, or what the projection refuses.
    """
    if subdivisions < 0:
        raise ValueError(f"subdivisions must be >= 0, got {subdivisions}")
    if fit not in REFINE_FITS:
        raise ValueError(f"unknown refine fit {fit!r}: choose from {', '.join(REFINE_FITS)}")
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    if subdivisions == 0:
        return vertices, faces
    v, f = trimesh.remesh.subdivide_loop(vertices, faces, iterations=int(subdivisions))
    v, f = np.ascontiguousarray(v, dtype=np.float64), np.ascontiguousarray(f, dtype=np.int64)
    if fit == "quadric":
        moved, record = quadric_pass(v, f, np.asarray(points, dtype=np.float64))
        if record["quadric"]:
            return np.ascontiguousarray(moved, dtype=np.float64), f
        return vertices, faces
    return plane_projection(v, f, points, k)[0], f


def painted_mesh_and_atlas(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, cfg: TextureConfig
) -> tuple[np.ndarray, np.ndarray, Atlas, bool]:
    """The mesh the texture stage paints and its atlas.

    The atlas of the mesh as it is first (:func:`~dhsp_lite.prior2d.atlas.make_atlas`); if it holds at
    least ``cfg.refine_min_texels`` chart texels per input point, and there are at least
    ``cfg.refine_min_points`` input points per vertex of the refined mesh, the mesh is refined
    (:func:`refine_mesh`, ``cfg.subdivide`` times, laid onto the points as ``cfg.refine_fit`` says) and
    given an atlas of its own (unless the quadric fit shuts, which leaves the mesh and its atlas as they
    are). With fewer texels the texture's texels, not the mesh, limit the colours, and the refined
    mesh's smaller charts would pack fewer texels still (o3d_sword's thin blade: 0.41 texels per point
    at 4,000 faces, 0.24 at 16,000); with fewer points the planes are fitted over more than the
    vertices' own neighbourhoods.

    Args:
        vertices: (V, 3) the final mesh's vertices.
        faces: (F, 3) its faces.
        points: (N, 3) input points, the same frame.
        cfg: the texture settings (``resolution``, ``padding`` and the refinement's).

    Returns:
        vertices (V', 3), faces (F', 3), their atlas, and whether the mesh was refined.
    """
    atlas = make_atlas(vertices, faces, cfg.resolution, cfg.padding, min_coverage=cfg.min_coverage)
    n_vertices, n_faces = len(vertices), len(faces)
    for _ in range(cfg.subdivide):  # a closed triangle mesh gains a vertex per edge (3F / 2), and F becomes 4F
        n_vertices, n_faces = n_vertices + n_faces * 3 // 2, 4 * n_faces
    too_sparse = len(points) < cfg.refine_min_points * n_vertices
    if (cfg.subdivide == 0 or too_sparse
            or texel_density(atlas, len(points))["texels_per_point"] < cfg.refine_min_texels):
        return np.ascontiguousarray(vertices, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int64), atlas, False
    v, f = refine_mesh(vertices, faces, points, cfg.subdivide, cfg.refine_neighbors, cfg.refine_fit)
    if len(f) == len(faces):  # the quadric fit did not open: the points are too noisy to lay a finer mesh on
        return v, f, atlas, False
    return v, f, make_atlas(v, f, cfg.resolution, cfg.padding, min_coverage=cfg.min_coverage), True
