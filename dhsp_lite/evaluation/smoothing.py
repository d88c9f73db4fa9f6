"""Smoothing baselines that every comparison should include (measured before the project started: they are hard to beat).

All take a trimesh mesh, return a new one with the same faces and visuals and moved vertices,
and leave the input unchanged.
"""

from __future__ import annotations

import numpy as np
import pymeshlab
import trimesh

from dhsp_lite.denoise import ball_mean, nearest_mean


def _with_vertices(mesh: trimesh.Trimesh, vertices: np.ndarray) -> trimesh.Trimesh:
    out = mesh.copy()
    out.vertices = np.asarray(vertices, dtype=np.float64)
    return out


def _check_iterations(iterations: int) -> None:
    if iterations < 0:
        raise ValueError(f"iterations must be non-negative, got {iterations}")


def hc_laplacian(mesh: trimesh.Trimesh, iterations: int = 1) -> trimesh.Trimesh:
    """HC-Laplacian smoothing (Vollmer et al. 1999), pymeshlab ``apply_coord_hc_laplacian_smoothing``.

    Args:
        mesh: the mesh (V vertices).
        iterations: number of passes.

    Returns:
        A copy with smoothed vertices (V, 3).
    """
    _check_iterations(iterations)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(
        pymeshlab.Mesh(
            vertex_matrix=np.ascontiguousarray(mesh.vertices, dtype=np.float64),
            face_matrix=np.ascontiguousarray(mesh.faces, dtype=np.int32),
        )
    )
    for _ in range(iterations):
        ms.apply_coord_hc_laplacian_smoothing()
    vertices = ms.current_mesh().vertex_matrix()
    if len(vertices) != len(mesh.vertices):
        raise RuntimeError("pymeshlab changed the vertex count while smoothing")
    return _with_vertices(mesh, vertices)


def taubin(
    mesh: trimesh.Trimesh, iterations: int = 10, lamb: float = 0.5, mu: float = -0.53
) -> trimesh.Trimesh:
    """Taubin λ|μ smoothing (shrink-free low-pass), ``trimesh.smoothing.filter_taubin``.

    Args:
        mesh: the mesh.
        iterations: number of passes, alternating λ (even passes) and μ (odd passes).
        lamb: positive shrink factor λ.
        mu: negative inflate factor μ (|μ| > λ).

    Returns:
        A copy with smoothed vertices.
    """
    _check_iterations(iterations)
    if not lamb > 0.0 or not mu < 0.0:
        raise ValueError(f"Taubin needs lamb > 0 and mu < 0, got lamb={lamb}, mu={mu}")
    work = trimesh.Trimesh(
        vertices=np.array(mesh.vertices, dtype=np.float64), faces=mesh.faces, process=False
    )
    trimesh.smoothing.filter_taubin(work, lamb=lamb, nu=-mu, iterations=iterations)
    return _with_vertices(mesh, work.vertices)


def knn_mean(mesh: trimesh.Trimesh, points: np.ndarray, k: int = 30) -> trimesh.Trimesh:
    """Move each vertex to the mean of its k nearest input points.

    Args:
        mesh: the mesh (V vertices).
        points: the input points (N, 3).
        k: neighbours (1 ≤ k ≤ N).

    Returns:
        A copy with vertices (V, 3) replaced by the neighbour means.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {points.shape}")
    if not 1 <= k <= len(points):
        raise ValueError(f"k must lie in [1, {len(points)}], got {k}")
    return _with_vertices(mesh, nearest_mean(np.asarray(mesh.vertices), points, k))


def radius_mean(
    mesh: trimesh.Trimesh, points: np.ndarray, edges: float = 1.0, prior: float = 5.0, radius: float | None = None
) -> trimesh.Trimesh:
    """Move each vertex toward the mean of the input points within ``edges`` mean edge lengths.

    The radius follows the mesh, not the cloud: on a sparse cloud a ball holds few points and the
    vertex moves little, where a fixed k-neighbour mean reaches across the surface. A vertex with
    ``n`` points in its ball moves the fraction ``n / (n + prior)`` of the way to their mean (none
    when the ball is empty): :func:`dhsp_lite.denoise.ball_mean` on a mesh.

    Args:
        mesh: the mesh (V vertices).
        points: the input points (N, 3).
        edges: ball radius in mean edge lengths of ``mesh`` (> 0).
        prior: pseudo-count that damps vertices with few points (≥ 0).
        radius: the ball radius in the points' units instead (> 0; ``edges`` is then unused).

    Returns:
        A copy with vertices (V, 3) moved.
    """
    if not edges > 0 or not prior >= 0 or (radius is not None and not radius > 0):
        raise ValueError(f"radius_mean needs edges > 0, radius > 0 and prior >= 0, got edges={edges}, "
                         f"radius={radius}, prior={prior}")
    if radius is None:
        radius = edges * float(mesh.edges_unique_length.mean())
    return _with_vertices(mesh, ball_mean(mesh.vertices, points, radius, prior))


def projection_mean(
    mesh: trimesh.Trimesh, points: np.ndarray, rings: int = 2, iterations: int = 2
) -> trimesh.Trimesh:
    """Move each vertex along its normal by the mean residual of the points that project near it.

    Each input point is projected onto its nearest surface point (face and barycentric
    coordinates, :func:`point_cloud_utils.closest_points_on_mesh`); its residual (point − surface
    point) goes to the face's three corners with the barycentric weights; the sums are spread over
    ``rings`` − 1 further rings of vertex neighbours, and each vertex moves by the normal component of
    its weighted mean residual. Unlike a k-nearest mean, the points of the far side of a thin wall
    project onto the far side's faces, so the wall keeps its thickness; a sheet thinner than the noise
    is the opposite case: the cloud's two halves pull its two sides apart (docs/FINAL_PASS.md).

    Args:
        mesh: the mesh (V vertices, F faces).
        points: the input points (N, 3).
        rings: vertex rings a residual reaches (≥ 1: the faces around the vertex only).
        iterations: passes, each projecting the points onto the moved mesh again (≥ 0).

    Returns:
        A copy with vertices (V, 3) moved (vertices that no point projects near stay).
    """
    import point_cloud_utils as pcu
    import scipy.sparse as sparse

    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"points must have shape (N, 3) with N >= 1, got {points.shape}")
    if rings < 1:
        raise ValueError(f"rings must be >= 1, got {rings}")
    _check_iterations(iterations)
    vertices, faces = np.array(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    n = len(vertices)
    edges = np.asarray(mesh.edges_unique)
    ring = sparse.coo_matrix((np.ones(2 * len(edges)), (edges.ravel(), edges[:, ::-1].ravel())), shape=(n, n))
    ring = (ring.tocsr() > 0).astype(np.float64) + sparse.identity(n, format="csr")
    for _ in range(iterations):
        _, face, bary = pcu.closest_points_on_mesh(points, vertices, faces)
        residual = points - np.einsum("nk,nkd->nd", bary, vertices[faces[face]])
        total, weight = np.zeros((n, 3)), np.zeros(n)
        for corner in range(3):
            np.add.at(total, faces[face, corner], bary[:, corner, None] * residual)
            np.add.at(weight, faces[face, corner], bary[:, corner])
        for _ in range(rings - 1):
            total, weight = ring @ total, ring @ weight
        mean = np.divide(total, weight[:, None], out=np.zeros_like(total), where=weight[:, None] > 0)
        normals = trimesh.Trimesh(vertices, faces, process=False).vertex_normals
        vertices = vertices + np.einsum("vd,vd->v", mean, normals)[:, None] * normals
    return _with_vertices(mesh, vertices)
