"""Smoothing baselines that every comparison should include (measured before the project started: they are hard to beat).

All take a trimesh mesh, return a new one with the same faces and visuals and moved vertices,
and leave the input unchanged.
"""

from __future__ import annotations

import numpy as np
import pymeshlab
import trimesh
from scipy.spatial import cKDTree


def _with_vertices(mesh: trimesh.Trimesh, vertices: np.ndarray) -> trimesh.Trimesh:
    out = mesh.copy()
    out.vertices = np.asarray(vertices, dtype=np.float64)
    return out


def _check_iterations(iterations: int) -> None:
    if iterations < 0:
        raise ValueError(f"iterations must be non-negative, got {iterations}")


def _cloud(points: np.ndarray) -> np.ndarray:
    """``points`` as a float (N, 3) array with N ≥ 1, else a ValueError."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"points must have shape (N, 3) with N >= 1, got {points.shape}")
    return points


class _Balls:
    """Balls around ``n_probes`` of the points (drawn with ``seed``): the local covariance spectra."""

    def __init__(self, points: np.ndarray, n_probes: int, seed: int) -> None:
        self.points = points
        self.extent = float(np.ptp(points, axis=0).max()) or 1.0
        chosen = np.random.default_rng(seed).choice(len(points), min(n_probes, len(points)), replace=False)
        self.probes = points[chosen]
        self.tree = cKDTree(points)

    def spectra(self, radius: float) -> list[np.ndarray]:
        """Covariance eigenvalues (3,), ascending, of each ball of ``radius`` holding at least 10 points."""
        return [np.linalg.eigvalsh(np.cov(self.points[ball].T, bias=True))
                for ball in self.tree.query_ball_point(self.probes, r=radius) if len(ball) >= 10]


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
    _, idx = cKDTree(points).query(mesh.vertices, k=k, workers=2)
    idx = idx.reshape(len(mesh.vertices), -1)
    return _with_vertices(mesh, points[idx].mean(axis=1))


def radius_mean(
    mesh: trimesh.Trimesh, points: np.ndarray, edges: float = 1.0, prior: float = 5.0, radius: float | None = None
) -> trimesh.Trimesh:
    """Move each vertex toward the mean of the input points within ``edges`` mean edge lengths.

    The radius follows the mesh, not the cloud: on a sparse cloud a ball holds few points and the
    vertex moves little, where a fixed k-neighbour mean reaches across the surface. A vertex with
    ``n`` points in its ball moves the fraction ``n / (n + prior)`` of the way to their mean (none
    when the ball is empty).

    Args:
        mesh: the mesh (V vertices).
        points: the input points (N, 3).
        edges: ball radius in mean edge lengths of ``mesh`` (> 0).
        prior: pseudo-count that damps vertices with few points (≥ 0).
        radius: the ball radius in the points' units instead (> 0; ``edges`` is then unused).

    Returns:
        A copy with vertices (V, 3) moved.
    """
    points = _cloud(points)
    if not edges > 0 or not prior >= 0 or (radius is not None and not radius > 0):
        raise ValueError(f"radius_mean needs edges > 0, radius > 0 and prior >= 0, got edges={edges}, "
                         f"radius={radius}, prior={prior}")
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if radius is None:
        radius = edges * float(mesh.edges_unique_length.mean())
    balls = cKDTree(points).query_ball_point(vertices, r=radius, workers=2)
    counts = np.fromiter((len(b) for b in balls), dtype=np.int64, count=len(balls))
    flat = np.fromiter((i for b in balls for i in b), dtype=np.int64, count=int(counts.sum()))
    owner = np.repeat(np.arange(len(vertices)), counts)
    sums = np.zeros_like(vertices)
    np.add.at(sums, owner, points[flat])
    has = counts > 0
    means = np.where(has[:, None], sums / np.maximum(counts, 1)[:, None], vertices)
    weight = np.divide(counts, counts + prior, out=np.zeros(len(counts)), where=has)  # 0 for an empty ball
    return _with_vertices(mesh, vertices + weight[:, None] * (means - vertices))


def noise_gauge(points: np.ndarray, scale: float = 0.06, n_probes: int = 400, seed: int = 0) -> float:
    """How thick the cloud is at a fixed scale: about 0.1 for clean scans, 0.8 and up for heavy noise.

    The median, over ``n_probes`` points, of √(λ_min / λ_max) of the covariance of the points within
    ``scale`` × the longest side of the box (balls with fewer than 10 points are skipped). A flat
    clean patch gives 0 and an isotropic blob of noise about 0.9; thin parts (a table's top seen
    from both sides in one ball) read high even when clean. Measured on seven shapes
    (docs/FINAL_PASS.md): ≤ 0.69 at 2 % noise or less, ≥ 0.79 at 5 % and 10 %.

    Args:
        points: the input points (N, 3).
        scale: ball radius as a fraction of the longest side.
        n_probes: points whose balls are measured (all when fewer).
        seed: which points are probed.

    Returns:
        The gauge, NaN when no ball holds 10 points (a very sparse cloud).
    """
    points = _cloud(points)
    if not scale > 0 or n_probes < 1:
        raise ValueError(f"noise_gauge needs scale > 0 and n_probes >= 1, got scale={scale}, n_probes={n_probes}")
    balls = _Balls(points, n_probes, seed)
    ratios = [np.sqrt(max(eig[0], 0.0) / eig[2]) if eig[2] > 0 else 0.0 for eig in balls.spectra(scale * balls.extent)]
    return float(np.median(ratios)) if ratios else float("nan")


def noise_sigma(points: np.ndarray, n_probes: int = 400, seed: int = 0, iterations: int = 8) -> float:
    """An estimate of the cloud's position noise σ (its units), from the thickness of local plane fits.

    At a ball radius ρ well above the noise, the smallest covariance eigenvalue of the points in a
    ball is about σ² (plus a curvature term). Starting at ρ = 6 % of the longest side, the estimate
    is the square root of the median smallest eigenvalue over ``n_probes`` balls, and ρ is set to
    four times it (at least 3 % of the longest side) until it settles. Measured on seven shapes at
    σ = 0.5–10 % of the longest side (docs/FINAL_PASS.md) it follows σ within about a factor 1.5;
    thin parts (two sides of a plate in one ball) read a floor of their thickness.

    Args:
        points: the input points (N, 3).
        n_probes: balls measured (centred on that many points, all when fewer).
        seed: which points are probed.
        iterations: most radius updates.

    Returns:
        σ̂ (≥ 0), NaN when no ball holds 10 points (a very sparse cloud).
    """
    balls = _Balls(_cloud(points), n_probes, seed)
    extent = balls.extent
    rho, sigma = 0.06 * extent, float("nan")
    for _ in range(iterations):
        smallest = [eig[0] for eig in balls.spectra(rho)]
        if not smallest:
            return float("nan")
        sigma = float(np.sqrt(max(np.median(smallest), 0.0)))
        new = max(4.0 * sigma, 0.03 * extent)
        if abs(new - rho) < 0.002 * extent:
            break
        rho = new
    return sigma
