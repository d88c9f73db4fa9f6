"""A final projection of the mesh onto local quadric fits of the points, sized and gated by cross-validation.

The networks stop short of the points: on a clean or sparse-but-clean scan the surface they leave is
smoother than the points say (at 5k points the default's mesh scores F@0.5 % 87.5 against 93.4 after
this pass, docs/FINAL_PASS.md). Each vertex is moved along its normal onto a least-squares quadratic
height field ``h(u, w) = c0 + c1 u + c2 w + c3 u² + c4 uw + c5 w²`` of its ``k`` nearest input points
in the vertex's tangent frame: unlike a k-nearest mean, a quadric does not sink into a curved surface,
and it keeps the vertex where it is along the surface (the triangles do not slide).

Two things make it safe to run after any fit:

- **Facing.** Each input point belongs to the side of the mesh nearest to it (its closest face); a
  neighbour whose face looks the other way (the far side of a thin wall, a table's top seen from
  below) gets no weight. Without it the fit averages both sides of the mug's wall and the table's top
  and pulls them together (F@1 95.0 → 51.8 on the mug at 5k points with 20 neighbours).
- **Cross-validation.** How many neighbours, and whether to move at all, is read off the cloud: on
  ``probes`` input points, each one's height is predicted from the quadric of its ``k`` nearest other
  points (taken around its closest surface point, so the probe's own noise does not choose its
  neighbours) and compared with its true height; the mesh itself predicts height 0. The ``k`` with the
  smallest mean squared error wins, and the pass runs only if that error is below the mesh's own
  (a fit that predicts held-out points better than the fitted mesh does in-sample). Noise in the
  points raises every prediction error by σ² while the mesh, fitted to those very points, keeps
  its in-sample error below it, so the pass shuts itself on noisy clouds: the ratio read 0.02–0.69
  on clean 25k- and 5k-point inputs of 11 shapes and 1.07–1.48 at 1 % and 2 % noise (30 cases).

The pipeline runs it after the k-nearest means and only where the heavy-noise pass did not run
(:func:`dhsp_lite.denoise.final_denoise`, ``Prior2DConfig.final_quadric``; off in the paper).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from dhsp_lite.meshcheck import check_mesh
from dhsp_lite.prior2d.uvmap import face_normals, project_points, tangent_frame

__all__ = [
    "QUADRIC_NEIGHBOURS",
    "QUADRIC_MIN_POINTS_PER_VERTEX",
    "QuadricChoice",
    "choose_neighbours",
    "quadric_heights",
    "quadric_pass",
    "quadric_projection",
]

#: Neighbour counts the cross-validation tries.
QUADRIC_NEIGHBOURS: tuple[int, ...] = (12, 16, 24, 32, 48, 64)
#: Input points per mesh vertex below which the pass does not run (the default's mesh at 1k points
#: has 0.5 per vertex: the cross-validation opened on one of four kept meshes there, and a fixed-size fit
#: lost on 3 of 4 at 300 points).
QUADRIC_MIN_POINTS_PER_VERTEX = 2.0
#: Fewest facing neighbours a fit needs (six coefficients, and some to spare); with fewer the
#: vertex (or probe) keeps its height.
MIN_FIT_POINTS = 8
#: A neighbour faces the vertex when the normals' cosine exceeds this.
FACING_COSINE = 0.5


@dataclass
class QuadricChoice:
    """What :func:`choose_neighbours` read.

    Attributes:
        neighbours: the chosen neighbour count, None when the pass should not run.
        ratio: the chosen (smallest) prediction error over the mesh's own; < 1 when it runs.
        errors: mean squared prediction error of every candidate count.
        mesh_error: mean squared height of the probes above the mesh.
    """

    neighbours: int | None
    ratio: float
    errors: dict[int, float] = field(default_factory=dict)
    mesh_error: float = float("nan")


def quadric_heights(
    origins: np.ndarray, normals: np.ndarray, neighbours: np.ndarray, weights: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Height at each origin of the weighted least-squares quadric of its neighbours.

    Args:
        origins: (M, 3) frame origins.
        normals: (M, 3) unit normals (the height axis).
        neighbours: (M, K, 3) points of each fit.
        weights: (M, K) their weights (0 leaves a point out).

    Returns:
        ``c0``: (M,) the fitted height at the origin along the normal, and ``ok``: (M,) bool, True
        where at least :data:`MIN_FIT_POINTS` points have weight (elsewhere ``c0`` is meaningless).
    """
    t1, t2 = tangent_frame(normals)
    rel = neighbours - origins[:, None, :]
    u = np.einsum("mkd,md->mk", rel, t1)
    w = np.einsum("mkd,md->mk", rel, t2)
    h = np.einsum("mkd,md->mk", rel, normals)
    count = weights.sum(axis=1, keepdims=True)
    # tangent coordinates in units of the fit's own radius: the normal equations stay well conditioned
    radius = np.sqrt((weights * (u * u + w * w)).sum(axis=1, keepdims=True) / np.maximum(count, 1.0))
    radius = np.where(radius > 0, radius, 1.0)
    u, w = u / radius, w / radius
    design = np.stack([np.ones_like(u), u, w, u * u, u * w, w * w], axis=2)
    normal_matrix = np.einsum("mki,mk,mkj->mij", design, weights, design) + 1e-9 * np.eye(6)
    rhs = np.einsum("mki,mk,mk->mi", design, weights, h)
    coef = np.linalg.solve(normal_matrix, rhs[..., None])[..., 0]
    return coef[:, 0], count[:, 0] >= MIN_FIT_POINTS


def _check(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    vertices, faces = check_mesh(vertices, faces)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) <= MIN_FIT_POINTS:
        raise ValueError(f"points must have shape (N, 3) with N > {MIN_FIT_POINTS}, got {points.shape}")
    if not np.isfinite(points).all():
        raise ValueError("points must be finite")
    return vertices, faces, points


def choose_neighbours(
    vertices: np.ndarray,
    faces: np.ndarray,
    points: np.ndarray,
    candidates: tuple[int, ...] = QUADRIC_NEIGHBOURS,
    probes: int = 2000,
    seed: int = 0,
    projection: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> QuadricChoice:
    """Cross-validate the neighbour count of :func:`quadric_projection` on held-out input points.

    Args:
        vertices: (V, 3) mesh vertices.
        faces: (F, 3) mesh faces.
        points: (N, 3) input points, the same frame.
        candidates: neighbour counts to try (each ≥ :data:`MIN_FIT_POINTS`).
        probes: input points held out (all when fewer), drawn with ``seed``.
        seed: which points are probes.
        projection: :func:`dhsp_lite.prior2d.uvmap.project_points` of ``points`` on this mesh, if known.

    Returns:
        The :class:`QuadricChoice`.

    Raises:
        ValueError: malformed inputs or candidates.
    """
    vertices, faces, points = _check(vertices, faces, points)
    if not candidates or min(candidates) < MIN_FIT_POINTS:
        raise ValueError(f"candidates must be neighbour counts >= {MIN_FIT_POINTS}, got {tuple(candidates)}")
    fid, _, closest = projection if projection is not None else project_points(vertices, faces, points)
    normals = face_normals(vertices, faces)
    rng = np.random.default_rng(seed)
    held = rng.choice(len(points), size=min(int(probes), len(points)), replace=False)
    usable = sorted(k for k in set(candidates) if k + 1 <= len(points))
    if not usable:
        return QuadricChoice(None, float("nan"))
    _, idx = cKDTree(points).query(closest[held], k=max(usable) + 1)
    up = normals[fid[held]]
    height = np.einsum("md,md->m", points[held] - closest[held], up)
    mesh_error = float(np.mean(height**2))
    errors: dict[int, float] = {}
    for k in usable:
        near = idx[:, : k + 1]
        weight = (near != held[:, None]) & (np.einsum("mkd,md->mk", normals[fid[near]], up) > FACING_COSINE)
        c0, ok = quadric_heights(closest[held], up, points[near], weight.astype(np.float64))
        errors[k] = float(np.mean(np.where(ok, height - c0, height) ** 2))
    best = min(errors, key=lambda k: (errors[k], k))
    ratio = errors[best] / mesh_error if mesh_error > 0 else float("inf")
    return QuadricChoice(best if ratio < 1.0 else None, ratio, errors, mesh_error)


def quadric_projection(
    vertices: np.ndarray,
    faces: np.ndarray,
    points: np.ndarray,
    neighbours: int,
    projection: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Move every vertex along its normal onto the quadric of its ``neighbours`` nearest facing points.

    Args:
        vertices: (V, 3) mesh vertices.
        faces: (F, 3) mesh faces.
        points: (N, 3) input points, the same frame.
        neighbours: points per fit (≥ :data:`MIN_FIT_POINTS`).
        projection: :func:`dhsp_lite.prior2d.uvmap.project_points` of ``points`` on this mesh, if known.

    Returns:
        The moved vertices (V, 3); a vertex with fewer than :data:`MIN_FIT_POINTS` facing
        neighbours keeps its position.

    Raises:
        ValueError: malformed inputs, or ``neighbours`` too small.
    """
    vertices, faces, points = _check(vertices, faces, points)
    if not neighbours >= MIN_FIT_POINTS:
        raise ValueError(f"neighbours must be >= {MIN_FIT_POINTS}, got {neighbours}")
    fid = (projection if projection is not None else project_points(vertices, faces, points))[0]
    normals = face_normals(vertices, faces)
    up = np.asarray(trimesh.Trimesh(vertices, faces, process=False).vertex_normals, dtype=np.float64)
    _, idx = cKDTree(points).query(vertices, k=min(int(neighbours), len(points)))
    weight = np.einsum("vkd,vd->vk", normals[fid[idx]], up) > FACING_COSINE
    c0, ok = quadric_heights(vertices, up, points[idx], weight.astype(np.float64))
    return vertices + np.where(ok, c0, 0.0)[:, None] * up


def quadric_pass(
    vertices: np.ndarray,
    faces: np.ndarray,
    points: np.ndarray,
    candidates: tuple[int, ...] = QUADRIC_NEIGHBOURS,
    probes: int = 2000,
    seed: int = 0,
) -> tuple[np.ndarray, dict]:
    """The pipeline's quadric pass: :func:`choose_neighbours`, then :func:`quadric_projection` if it opens.

    Args:
        vertices: (V, 3) mesh vertices.
        faces: (F, 3) mesh faces.
        points: (N, 3) input points, the same frame.
        candidates: neighbour counts the cross-validation tries.
        probes: held-out points of the cross-validation.
        seed: which points are held out.

    Returns:
        The vertices (V, 3) (the input array itself when the pass does not run) and a record:
        ``quadric`` (bool: it ran), ``quadric_k`` (the neighbour count, or None) and
        ``quadric_ratio`` (the cross-validated error over the mesh's own; absent when the cloud
        is too sparse to read, under :data:`QUADRIC_MIN_POINTS_PER_VERTEX` points per vertex).
    """
    vertices, faces, points = _check(vertices, faces, points)
    record: dict = {"quadric": False, "quadric_k": None}
    if len(points) < QUADRIC_MIN_POINTS_PER_VERTEX * len(vertices):
        return vertices, record
    projection = project_points(vertices, faces, points)
    choice = choose_neighbours(vertices, faces, points, candidates, probes, seed, projection)
    record["quadric_ratio"] = choice.ratio
    if choice.neighbours is None:
        return vertices, record
    record.update(quadric=True, quadric_k=choice.neighbours)
    return quadric_projection(vertices, faces, points, choice.neighbours, projection), record
