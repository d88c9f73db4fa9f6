"""Meshes for the 3D self-prior: hull or alpha-wrap init, watertight remesh, decimation.

Every function returns a closed 2-manifold triangle mesh (each edge on exactly
two faces, checked with :func:`dhsp_lite.prior3d.meshnet.build_edge_topology`) or
raises ``RuntimeError`` after its repair attempts fail. Libraries: trimesh
(convex hull), pymeshlab (isotropic remeshing, quadric edge-collapse
decimation, repairs, CGAL's alpha wrapping) and point-cloud-utils (``make_mesh_watertight``, the
Manifold algorithm of Huang et al. 2018).
"""

from __future__ import annotations

import warnings

import numpy as np
import point_cloud_utils as pcu
import pymeshlab
import trimesh
from scipy.spatial import cKDTree

from dhsp_lite.config import INIT_KINDS
from dhsp_lite.meshcheck import check_mesh
from dhsp_lite.prior3d.meshnet import build_edge_topology

__all__ = [
    "check_points",
    "is_closed_manifold",
    "target_edge_length",
    "convex_hull_mesh",
    "alpha_wrap_mesh",
    "drop_nested_shells",
    "initial_mesh",
    "isotropic_remesh",
    "decimate",
    "watertight_remesh",
    "refine_remesh",
]


def check_points(points: np.ndarray) -> np.ndarray:
    """``points`` as a finite (N, 3) float64 array with N >= 4; ``ValueError`` otherwise."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 4:
        raise ValueError(f"points must be (N, 3) with N >= 4, got shape {points.shape}")
    if not np.isfinite(points).all():
        raise ValueError("points contain NaN or infinite values")
    return points


def is_closed_manifold(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """Whether every edge lies on exactly two faces and no face is degenerate.

    Args:
        vertices: (V, 3) positions.
        faces: (F, 3) vertex indices.

    Returns:
        True for a closed 2-manifold (trimesh ``is_watertight`` and the edge
        topology builder both agree).
    """
    try:
        build_edge_topology(faces, len(vertices))
    except ValueError:
        return False
    return bool(trimesh.Trimesh(vertices, faces, process=False).is_watertight)


def target_edge_length(area: float, n_faces: int) -> float:
    """Edge length of equilateral triangles that tile ``area`` with ``n_faces`` faces.

    Args:
        area: surface area.
        n_faces: wanted face count.

    Returns:
        ``sqrt(4 area / (sqrt(3) n_faces))``.
    """
    return float(np.sqrt(4.0 * area / (np.sqrt(3.0) * n_faces)))


def _meshset(vertices: np.ndarray, faces: np.ndarray) -> pymeshlab.MeshSet:
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int32)))
    return ms


def _current(ms: pymeshlab.MeshSet) -> tuple[np.ndarray, np.ndarray]:
    m = ms.current_mesh()
    # pymeshlab returns column-major arrays; C order is what every other library here expects
    return (
        np.ascontiguousarray(m.vertex_matrix(), dtype=np.float64),
        np.ascontiguousarray(m.face_matrix(), dtype=np.int64),
    )


def _clean(ms: pymeshlab.MeshSet, min_component_faces: int = 0) -> None:
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_remove_duplicate_faces()
    ms.meshing_remove_null_faces()
    if min_component_faces > 0:
        ms.meshing_remove_connected_component_by_face_number(mincomponentsize=min_component_faces)
    ms.meshing_remove_unreferenced_vertices()


def _repair(ms: pymeshlab.MeshSet) -> None:
    """Fix non-manifold edges/vertices and close the holes that leaves."""
    _clean(ms)
    ms.meshing_repair_non_manifold_edges(method=0)
    ms.meshing_repair_non_manifold_vertices()
    ms.meshing_close_holes(maxholesize=1000, newfaceselected=False)
    _clean(ms)
    ms.meshing_re_orient_faces_coherently()


def isotropic_remesh(
    vertices: np.ndarray, faces: np.ndarray, n_faces: int, iterations: int = 10
) -> tuple[np.ndarray, np.ndarray]:
    """Remesh to roughly uniform triangles, about ``n_faces`` of them.

    pymeshlab ``meshing_isotropic_explicit_remeshing`` with the target edge
    length of :func:`target_edge_length` for the mesh's area. The count lands
    within about 10 % of ``n_faces``.

    Args:
        vertices: (V, 3) positions of a closed mesh.
        faces: (F, 3) vertex indices.
        n_faces: wanted face count (>= 20).
        iterations: remeshing iterations.

    Returns:
        (vertices (V', 3) float64, faces (F', 3) int64), closed and manifold.

    Raises:
        ValueError: on bad input.
        RuntimeError: if the result is not a closed manifold after a repair.
    """
    vertices, faces = check_mesh(vertices, faces, min_size=4)
    if n_faces < 20:
        raise ValueError(f"n_faces must be >= 20, got {n_faces}")
    area = float(trimesh.Trimesh(vertices, faces, process=False).area)
    length = target_edge_length(area, n_faces)
    ms = _meshset(vertices, faces)
    ms.meshing_isotropic_explicit_remeshing(iterations=iterations, targetlen=pymeshlab.PureValue(length))
    _clean(ms)
    v, f = _current(ms)
    if not is_closed_manifold(v, f):
        _repair(ms)
        v, f = _current(ms)
    if not is_closed_manifold(v, f):
        raise RuntimeError("isotropic remeshing did not give a closed 2-manifold mesh")
    return v, f


def decimate(vertices: np.ndarray, faces: np.ndarray, n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric edge-collapse decimation to ``n_faces`` faces, keeping a closed manifold.

    Uses pymeshlab ``meshing_decimation_quadric_edge_collapse`` with
    ``preservetopology=True``. If the result is not a closed manifold it is
    repaired (non-manifold edges/vertices removed, holes closed) and, failing
    that, decimation is retried with a stricter quality threshold. A mesh with
    at most ``n_faces`` faces is returned unchanged (after a check).

    Args:
        vertices: (V, 3) positions of a closed manifold mesh.
        faces: (F, 3) vertex indices.
        n_faces: target face count (>= 20).

    Returns:
        (vertices float64, faces int64).

    Raises:
        ValueError: on bad input.
        RuntimeError: if no attempt gives a closed manifold.
    """
    vertices, faces = check_mesh(vertices, faces, min_size=4)
    if n_faces < 20:
        raise ValueError(f"n_faces must be >= 20, got {n_faces}")
    if faces.shape[0] <= n_faces and is_closed_manifold(vertices, faces):
        return vertices, faces
    for quality in (0.3, 0.6, 0.9):
        ms = _meshset(vertices, faces)
        ms.meshing_decimation_quadric_edge_collapse(
            targetfacenum=int(n_faces),
            qualitythr=quality,
            preservetopology=True,
            preservenormal=True,
            optimalplacement=True,
            planarquadric=True,
            autoclean=True,
        )
        _clean(ms)
        v, f = _current(ms)
        if is_closed_manifold(v, f):
            return v, f
        try:
            _repair(ms)
        except pymeshlab.PyMeshLabException:  # e.g. faces it cannot orient: try the next quality threshold
            continue
        v, f = _current(ms)
        if is_closed_manifold(v, f):
            return v, f
    raise RuntimeError(f"decimation to {n_faces} faces did not give a closed 2-manifold mesh")


def decimate_any(
    vertices: np.ndarray, faces: np.ndarray, n_faces: int, planar: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Quadric edge-collapse decimation of any mesh (open or not manifold), with no repair.

    For meshes that are only looked at or scored (ground truths, benchmark meshes);
    :func:`decimate` is the one that keeps a closed manifold for the fit.

    Args:
        vertices: (V, 3) positions.
        faces: (F, 3) vertex indices.
        n_faces: target face count.
        planar: pymeshlab's ``planarquadric`` (extra quadrics that keep flat regions flat).

    Returns:
        (vertices float64, faces int64).
    """
    ms = _meshset(vertices, faces)
    ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(n_faces), preservenormal=True, planarquadric=planar)
    return _current(ms)


def _even_outward(vertices: np.ndarray, faces: np.ndarray, n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """A start mesh remeshed to about ``n_faces`` even triangles (decimated when 10 % over), facing out."""
    v, f = isotropic_remesh(vertices, faces, n_faces)
    if len(f) > 1.1 * n_faces:
        v, f = decimate(v, f, n_faces)
    if trimesh.Trimesh(v, f, process=False).volume < 0:
        f = f[:, ::-1].copy()
    return v, f


def convex_hull_mesh(points: np.ndarray, n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull of the points, remeshed to about ``n_faces`` even triangles.

    Args:
        points: (N, 3) points (N >= 4, not all coplanar).
        n_faces: wanted face count (>= 20); the result is within about 10 %.

    Returns:
        (vertices (V, 3) float64, faces (F, 3) int64), closed, manifold and
        outward-oriented.

    Raises:
        ValueError: on bad or degenerate (flat) input.
        RuntimeError: if remeshing fails to give a closed manifold.
    """
    points = check_points(points)
    try:
        with np.errstate(invalid="ignore", divide="ignore"):
            hull = trimesh.convex.convex_hull(points)
    except Exception as exc:  # scipy's QhullError for flat input
        raise ValueError(
            f"the convex hull of the points is degenerate (flat or too few points): {exc}"
        ) from exc
    with np.errstate(invalid="ignore", divide="ignore"):
        volume = float(hull.volume)
    if not volume > 1e-12 * float(np.ptp(points, axis=0).max()) ** 3:
        raise ValueError("the convex hull of the points has no volume (the points are coplanar)")
    return _even_outward(hull.vertices, hull.faces, n_faces)


def alpha_wrap_mesh(
    points: np.ndarray,
    n_faces: int,
    alpha: float | None = None,
    offset: float | None = None,
    spacing_factor: float = 4.0,
) -> tuple[np.ndarray, np.ndarray]:
    """A watertight wrap of the points that keeps their holes (genus), remeshed to ``n_faces``.

    CGAL's *alpha wrapping* (pymeshlab ``generate_alpha_wrap``) shrink-wraps the points from
    outside with a ball of size ``alpha`` that cannot pass between points closer than that, and
    leaves the surface ``offset`` outside them. Unlike the convex hull it opens tunnels (a torus's
    hole, a mug's handle) and cavities (the inside of a cup) wider than ``alpha``, so the 3D prior
    starts with the right topology instead of having to pull a genus-0 surface into them.
    The wrap is then remeshed isotropically to about ``n_faces`` triangles.

    Args:
        points: (N, 3) points (N >= 4).
        n_faces: wanted face count (>= 20).
        alpha: ball size in the points' units; None: the larger of 2 % of the bounding-box
            diagonal and ``spacing_factor`` times the mean nearest-neighbour spacing (so that
            sparse clouds are not wrapped point by point).
        offset: distance of the wrap outside the points; None: ``alpha / 4``.
        spacing_factor: see ``alpha``.

    Returns:
        (vertices (V, 3) float64, faces (F, 3) int64), closed, manifold, outward-oriented.

    Raises:
        ValueError: on bad input (shape, non-finite values, non-positive alpha or offset).
        RuntimeError: if the wrap or its remesh is not a closed manifold.
    """
    points = check_points(points)
    if n_faces < 20:
        raise ValueError(f"n_faces must be >= 20, got {n_faces}")
    diag = float(np.linalg.norm(np.ptp(points, axis=0)))
    if not diag > 0:
        raise ValueError("the points have no extent")
    if alpha is None:
        dist, _ = cKDTree(points).query(points, k=2)
        alpha = max(0.02 * diag, spacing_factor * float(dist[:, 1].mean()))
    if offset is None:
        offset = alpha / 4.0
    if not (alpha > 0 and offset > 0):
        raise ValueError(f"alpha and offset must be > 0, got {alpha} and {offset}")
    # pymeshlab's filter crashes on a mesh without faces: give every point a tiny triangle
    n = len(points)
    eps = 1e-6 * diag
    soup_v = np.concatenate([points, points + [eps, 0.0, 0.0], points + [0.0, eps, 0.0]])
    soup_f = np.stack([np.arange(n), np.arange(n) + n, np.arange(n) + 2 * n], axis=1)
    ms = _meshset(soup_v, soup_f)
    ms.generate_alpha_wrap(
        alpha=pymeshlab.PercentageValue(100.0 * alpha / diag),
        offset=pymeshlab.PercentageValue(100.0 * offset / diag),
    )
    _clean(ms)
    v, f = _current(ms)
    if not is_closed_manifold(v, f):
        raise RuntimeError("the alpha wrap is not a closed 2-manifold mesh")
    v, f = drop_nested_shells(v, f)
    return _even_outward(v, f, n_faces)


def drop_nested_shells(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Remove the closed components that lie inside another component.

    Where a sparse cloud leaves gaps wider than the wrap's ball, the ball gets inside the object
    and the wrap comes back as two shells, one just outside the points and one just inside
    (measured: a 5k-point sphere and fandisk). The inner shell is no part of the surface: keep
    only the components that no other component contains (tested at one vertex each, by
    ray parity with trimesh).

    Args:
        vertices: (V, 3) positions of a closed mesh.
        faces: (F, 3) vertex indices.

    Returns:
        (vertices (V', 3) float64, faces (F', 3) int64): the outer components, unreferenced
        vertices dropped; the input unchanged when it has one component.
    """
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    parts = mesh.split(only_watertight=False)
    if len(parts) <= 1:
        return np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    keep = []
    for i, part in enumerate(parts):
        probe = part.vertices[:1]
        inside = any(
            j != i and abs(other.volume) > abs(part.volume) and bool(other.contains(probe)[0])
            for j, other in enumerate(parts)
        )
        if not inside:
            keep.append(part)
    out = trimesh.util.concatenate(keep) if len(keep) > 1 else keep[0]
    return np.asarray(out.vertices, dtype=np.float64), np.asarray(out.faces, dtype=np.int64)


def initial_mesh(
    points: np.ndarray, n_faces: int, kind: str = "hull", wrap_spacing: float = 4.0, smooth: int = 0,
    project: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """The 3D prior's start mesh: ``"hull"`` (the paper's convex hull) or ``"wrap"`` (alpha wrap).

    Args:
        points: (N, 3) points.
        n_faces: wanted face count.
        kind: one of :data:`INIT_KINDS`.
        wrap_spacing: the wrap's ``spacing_factor`` (:func:`alpha_wrap_mesh`).
        smooth: Taubin iterations (λ 0.5, μ −0.53: no shrinking) applied to the mesh (0: none).
        project: passes of :func:`dhsp_lite.denoise.project_along_normals` (30 neighbours) that move
            the mesh into the middle of the cloud, after any smoothing (0: none; skipped on a cloud
            sparser than 4 points per vertex).

    Returns:
        (vertices (V, 3) float64, faces (F, 3) int64), closed and manifold.

    Raises:
        ValueError: on an unknown ``kind`` or bad points.
    """
    if smooth < 0:
        raise ValueError(f"smooth must be >= 0, got {smooth}")
    if project < 0:
        raise ValueError(f"project must be >= 0, got {project}")
    if kind == "hull":
        vertices, faces = convex_hull_mesh(points, n_faces)
    elif kind == "wrap":
        vertices, faces = alpha_wrap_mesh(points, n_faces, spacing_factor=wrap_spacing)
    else:
        raise ValueError(f"unknown init {kind!r}: choose from {', '.join(INIT_KINDS)}")
    if smooth:
        mesh = trimesh.Trimesh(vertices, faces, process=False)
        trimesh.smoothing.filter_taubin(mesh, lamb=0.5, nu=0.53, iterations=int(smooth))
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if project:
        from dhsp_lite.denoise import project_along_normals

        vertices, _ = project_along_normals(vertices, faces, points, k=30, iterations=project)
    return vertices, faces


def watertight_remesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    n_faces: int,
    resolution: int = 8000,
    isotropic: bool = False,
    seed: int = 0,
    project: bool = True,
    project_dense: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Watertight manifold remesh, then decimation to ``n_faces`` faces.

    point-cloud-utils ``make_mesh_watertight`` (Manifold, Huang et al. 2018;
    ~0.3 s at resolution 5000) removes self-intersections and fold-overs of the
    fitted mesh, :func:`decimate` brings it to ``n_faces``, and optionally
    :func:`isotropic_remesh` evens the triangles. Components smaller than 1 %
    of the faces (Manifold's debris) are dropped.

    Manifold returns an *outer shell* offset from the input by about one octree
    cell (measured: ~0.02 at resolution 3000 and ~0.01 at 8000 on a unit-size
    torus, enough to drop F-score@1 % from 77 to 6). With ``project`` (default)
    every output vertex is therefore moved to its closest point on the input
    mesh (point-cloud-utils ``closest_points_on_mesh``), which restores the
    surface (F-score 76 in that case); connectivity is unchanged.

    Args:
        vertices: (V, 3) positions (any triangle soup that roughly encloses a volume).
        faces: (F, 3) vertex indices.
        n_faces: wanted face count (>= 20).
        resolution: Manifold octree resolution (leaf count); must give more
            than ``n_faces`` faces for the decimation to have room.
        isotropic: finish with an isotropic remesh to about ``n_faces``.
        seed: Manifold's random seed (deterministic output).
        project: move the output vertices onto the input surface.
        project_dense: also move the shell's vertices onto the input surface *before* the decimation
            (then once more after it). The decimation then simplifies the fitted surface itself rather
            than the shell offset from it, which the projection after it cannot undo (measured on three
            stage-0 fits at 2,000 faces, to 4,000: F@1 of the start +0.1 to +3.4 at resolution 8000).
            Falls back to the plain order, with a warning, if the decimation of the projected shell
            gives no closed manifold.

    Returns:
        (vertices float64, faces int64), closed and manifold.

    Raises:
        ValueError: on bad input.
        RuntimeError: if no closed manifold results.
    """
    vertices, faces = check_mesh(vertices, faces, min_size=4)
    if resolution < 100:
        raise ValueError(f"resolution must be >= 100, got {resolution}")
    vw, fw = pcu.make_mesh_watertight(
        np.ascontiguousarray(vertices),
        np.ascontiguousarray(faces.astype(np.int32)),
        resolution=resolution,
        seed=seed,
    )
    ms = _meshset(vw, fw)
    _clean(ms, min_component_faces=max(4, len(fw) // 100))
    v, f = _current(ms)
    if not is_closed_manifold(v, f):
        _repair(ms)
        v, f = _current(ms)
    if project_dense:
        try:
            v, f = decimate(_project_onto(v, vertices, faces), f, n_faces)
        except RuntimeError as exc:
            warnings.warn(f"the projected shell did not decimate to a closed manifold ({exc}); "
                          "decimating the shell first", RuntimeWarning, stacklevel=2)
            project_dense = False
    if not project_dense:
        v, f = decimate(v, f, n_faces)
    if isotropic:
        v, f = isotropic_remesh(v, f, n_faces)
    if project or project_dense:
        v = _project_onto(v, vertices, faces)
    return v, f


def refine_remesh(vertices: np.ndarray, faces: np.ndarray, n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """The same surface with about ``n_faces`` faces: midpoint subdivision until there are at least
    ``n_faces`` faces, then :func:`decimate` to ``n_faces``. Each pass splits the edges longer than 1 % of
    the bounding box's diagonal (pymeshlab's default), or every edge once none is that long.

    Unlike :func:`watertight_remesh` nothing moves off the mesh (midpoint subdivision keeps every
    point of the surface; the quadric decimation moves vertices within it up to its small error), so
    a fitted surface enters the next stage as it left this one, and so do its self-intersections
    and fold-overs, which Manifold would have removed.

    Args:
        vertices: (V, 3) positions of a closed manifold mesh.
        faces: (F, 3) vertex indices.
        n_faces: wanted face count (>= 20).

    Returns:
        (vertices float64, faces int64), closed and manifold, ``n_faces`` faces (fewer only when the
        decimation cannot reach it without breaking the manifold).

    Raises:
        ValueError: on bad input (a mesh that is not closed and manifold included).
        RuntimeError: if no closed manifold results.
    """
    vertices, faces = check_mesh(vertices, faces, min_size=4)
    if n_faces < 20:
        raise ValueError(f"n_faces must be >= 20, got {n_faces}")
    if not is_closed_manifold(vertices, faces):
        raise ValueError("refine_remesh needs a closed 2-manifold mesh (use watertight_remesh for a soup)")
    v, f = vertices, faces
    threshold = None  # pymeshlab's default: split the edges longer than 1 % of the bounding box's diagonal
    while len(f) < n_faces:
        ms = _meshset(v, f)
        if threshold is None:
            ms.meshing_surface_subdivision_midpoint(iterations=1)
        else:
            ms.meshing_surface_subdivision_midpoint(iterations=1, threshold=threshold)
        before = len(f)
        v, f = _current(ms)
        if len(f) == before:  # every edge is under that length: split them all (else this would never end)
            threshold = pymeshlab.PercentageValue(0.0)
    return decimate(v, f, n_faces)


def _project_onto(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Closest points on the mesh (vertices, faces) of each point, (P, 3) float64."""
    f32 = np.ascontiguousarray(faces.astype(np.int32))
    v64 = np.ascontiguousarray(vertices, dtype=np.float64)
    _, fi, bc = pcu.closest_points_on_mesh(np.ascontiguousarray(points, dtype=np.float64), v64, f32)
    return np.asarray(pcu.interpolate_barycentric_coords(f32, fi, bc, v64), dtype=np.float64)
