"""Heavy-noise denoising: a final pass that pulls the mesh onto the local mean of the points, gated by the noise.

The self-priors stop where the networks stop: at 5 % and 10 % noise (of the longest side) the
fitted surface still follows the noise, and a final average of the input points around each
vertex doubles the F-score (docs/FINAL_PASS.md). The same average costs a clean or lightly noisy
scan its detail, so it runs only when the cloud itself says the noise is heavy, with a ball sized
by the noise it measures:

- :func:`noise_gauge`: how thick the cloud is at a fixed scale (at 25k points, ≤ 0.69 at 2 % noise
  or less and ≥ 0.747 at 5 % and up, on 14 shapes and 3 seeds: docs/NOISE_GAUGE.md);
- :func:`noise_sigma`: the noise σ estimated from the thickness of local plane fits;
- :func:`ball_mean`: each vertex toward the mean of the points within a radius, damped where few;
- :func:`final_denoise`: the pipeline's pass, ``ball_mean`` with a radius of C × σ̂ (quadric fit) when the gauge
  reaches a threshold (``Prior2DConfig.denoise_gauge``; off in the paper), else, when asked
  (``Prior2DConfig.final_knn``: 10 at ``ci`` and ``default``, off in the paper) and the cloud is dense enough, each vertex to the mean
  of its k nearest points, and then, at moderate noise on a cloud without thin walls
  (``Prior2DConfig.wide_knn``: 30 at ``default``), to the mean of more of them, and then, where a
  cross-validation on the points opens it (clean clouds), onto local quadric fits of the points
  (``Prior2DConfig.final_quadric``, :mod:`dhsp_lite.quadric`); else nothing;
- :func:`two_sheets` and :func:`wall_ratio`: the cloud's balls read as two noisy sheets, and how far
  apart the sheets are in noise σ (thin walls; the wider mean's gate).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def as_cloud(points: np.ndarray) -> np.ndarray:
    """``points`` as a float (N, 3) array with N ≥ 1.

    Raises:
        ValueError: another shape, or no point.
    """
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

    def quadric_fits(self, radius: float) -> list[np.ndarray]:
        """Residuals of a quadratic height field fitted over each ball of ``radius`` (≥ 20 points).

        The height is measured along the ball's smallest principal axis; the fit
        ``h = a + b u + c v + d u² + e uv + f v²`` takes the curvature out of the thickness, which a
        plane fit counts as noise.
        """
        out = []
        for ball in self.tree.query_ball_point(self.probes, r=radius):
            if len(ball) < 20:
                continue
            q = self.points[ball] - self.points[ball].mean(axis=0)
            axes = np.linalg.eigh(q.T @ q)[1]
            u, v, h = q @ axes[:, 2], q @ axes[:, 1], q @ axes[:, 0]
            design = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=1)
            out.append(h - design @ np.linalg.lstsq(design, h, rcond=None)[0])
        return out

    def quadric_residuals(self, radius: float) -> list[float]:
        """Residual variance of the quadratic fit (:meth:`quadric_fits`) over each ball of ``radius``."""
        return [float(r @ r) / (len(r) - 6) for r in self.quadric_fits(radius)]


def noise_gauge(points: np.ndarray, scale: float = 0.06, n_probes: int = 400, seed: int = 0) -> float:
    """How thick the cloud is at a fixed scale: about 0.1 for clean scans, 0.8 and up for heavy noise.

    The median, over ``n_probes`` points, of √(λ_min / λ_max) of the covariance of the points within
    ``scale`` × the longest side of the box (balls with fewer than 10 points are skipped). A flat
    clean patch gives 0 and an isotropic blob of noise about 0.9; thin parts (a table's top seen
    from both sides in one ball) read high even when clean. Measured on 14 shapes × 3 seeds at 25k
    points (docs/NOISE_GAUGE.md): ≤ 0.69 at 2 % noise or less, ≥ 0.747 at 5 % and 10 %. Sparser
    clouds read lower (fewer points per ball): the blob at 5 % noise 0.80 at 25k points, 0.52 at 1.5k.

    Args:
        points: the input points (N, 3).
        scale: ball radius as a fraction of the longest side.
        n_probes: points whose balls are measured (all when fewer).
        seed: which points are probed.

    Returns:
        The gauge, NaN when no ball holds 10 points (a very sparse cloud).
    """
    points = as_cloud(points)
    if not scale > 0 or n_probes < 1:
        raise ValueError(f"noise_gauge needs scale > 0 and n_probes >= 1, got scale={scale}, n_probes={n_probes}")
    balls = _Balls(points, n_probes, seed)
    ratios = [np.sqrt(max(eig[0], 0.0) / eig[2]) if eig[2] > 0 else 0.0 for eig in balls.spectra(scale * balls.extent)]
    return float(np.median(ratios)) if ratios else float("nan")


#: Most radius updates of :func:`noise_sigma` (its default).
SIGMA_ITERATIONS = 8


def noise_sigma(
    points: np.ndarray, n_probes: int = 400, seed: int = 0, iterations: int = SIGMA_ITERATIONS, fit: str = "plane"
) -> float:
    """An estimate of the cloud's position noise σ (its units), from the thickness of local plane fits.

    At a ball radius ρ well above the noise, the smallest covariance eigenvalue of the points in a
    ball is about σ² (plus a curvature term). Starting at ρ = 6 % of the longest side, the estimate
    is the square root of the median smallest eigenvalue over ``n_probes`` balls, and ρ is set to
    four times it (at least 3 % of the longest side) until it settles. Measured on 14 shapes at
    25k points (docs/FINAL_PASS.md): σ̂ / σ = 0.86–1.32 at 2 % noise (the mug 2.1: its thin walls),
    but at 5 % it overshoots where the surface curves within the grown ball (torus 2.0, kc_bob 2.0,
    ut_knot 2.8; others 0.92–1.7), and thin parts (two sides of a plate in one ball) read a floor of
    their thickness. ``fit="quadric"`` measures the thickness as the residual of a quadratic height
    field instead (balls of ≥ 20 points), which takes the curvature out: at 5 % noise σ̂ / σ =
    0.90–1.67 but for ut_knot (1.95), at 2 % 0.86–1.30 but for the mug (2.0).

    Args:
        points: the input points (N, 3).
        n_probes: balls measured (centred on that many points, all when fewer).
        seed: which points are probed.
        iterations: most radius updates.
        fit: ``"plane"`` (smallest covariance eigenvalue) or ``"quadric"`` (residual of a quadratic fit).

    Returns:
        σ̂ (≥ 0), NaN when no ball holds enough points (a very sparse cloud).
    """
    if fit not in ("plane", "quadric"):
        raise ValueError(f"fit must be 'plane' or 'quadric', got {fit!r}")
    return _sigma_of(_Balls(as_cloud(points), n_probes, seed), iterations, fit)


def _sigma_of(balls: _Balls, iterations: int, fit: str) -> float:
    """:func:`noise_sigma` on balls already drawn (the same probes, no second KD-tree)."""
    extent = balls.extent
    rho, sigma = 0.06 * extent, float("nan")
    for _ in range(iterations):
        if fit == "plane":
            smallest = [eig[0] for eig in balls.spectra(rho)]
        else:
            smallest = balls.quadric_residuals(rho)
        if not smallest:
            return float("nan")
        sigma = float(np.sqrt(max(np.median(smallest), 0.0)))
        new = max(4.0 * sigma, 0.03 * extent)
        if abs(new - rho) < 0.002 * extent:
            break
        rho = new
    return sigma


def two_sheets(points: np.ndarray, scale: float | None = None, n_probes: int = 400, seed: int = 0) -> tuple[float, float]:
    """The cloud's balls read as two parallel sheets: their noise σ and their half-distance μ.

    In each ball (≥ 20 points) the residuals of a quadratic height field (:func:`noise_sigma`'s
    ``"quadric"`` fit) are modelled as a symmetric mixture of two sheets at ±μ, each with noise σ:
    from their second and fourth moments, μ⁴ = (3 m₂² − m₄) / 2 (0 when m₄ ≥ 3 m₂², as for one
    noisy sheet) and σ² = m₂ − μ². A plate thinner than the ball (a table's top seen from both sides)
    reads its half-thickness as μ and its noise as σ, where a single σ̂ would count the thickness as
    noise. The sample moments of one ball are rough: on a surface without thin parts the median μ̂
    reads 0.5–0.8 σ̂, not 0.

    Args:
        points: the input points (N, 3).
        scale: ball radius as a fraction of the longest side (None: the quadric σ̂'s own ball,
            max(4 σ̂, 3 %)).
        n_probes: balls measured (centred on that many points, all when fewer).
        seed: which points are probed.

    Returns:
        (σ̂, μ̂), the medians over the balls (the points' units), NaN when no ball holds 20 points.
    """
    points = as_cloud(points)
    if scale is not None and not scale > 0:
        raise ValueError(f"two_sheets needs scale > 0 or None, got {scale}")
    balls = _Balls(points, n_probes, seed)
    if scale is None:
        sigma = _sigma_of(balls, SIGMA_ITERATIONS, "quadric")  # noise_sigma(..., fit="quadric") on these balls
        if np.isnan(sigma):
            return float("nan"), float("nan")
        radius = max(4.0 * sigma, 0.03 * balls.extent)
    else:
        radius = scale * balls.extent
    variances, halves = [], []
    for r in balls.quadric_fits(radius):
        m2, m4 = float(np.mean(r * r)), float(np.mean(r**4))
        half2 = np.sqrt(max(3.0 * m2 * m2 - m4, 0.0) / 2.0)  # μ²
        variances.append(max(m2 - half2, 0.0))
        halves.append(np.sqrt(half2))
    if not variances:
        return float("nan"), float("nan")
    return float(np.sqrt(np.median(variances))), float(np.median(halves))


def wall_ratio(points: np.ndarray, n_probes: int = 400, seed: int = 0) -> float:
    """How far apart the two sheets of the cloud's balls are, in noise σ: μ̂ / σ̂ of :func:`two_sheets`.

    Walls thinner than the quadric σ̂'s ball (a table's top, a mug's sides) read high, a surface
    without them about 0.5–0.8. Measured on 11 shapes × 3 seeds at 25k points (docs/NOISE_GAUGE.md):
    at 2 % noise 0.46–0.73 but for the table (0.95) and the mug (1.55).

    Args:
        points: the input points (N, 3).
        n_probes: balls measured.
        seed: which points are probed.

    Returns:
        The ratio; inf when the balls read two sheets without noise (a clean plate), NaN when the
        cloud is too sparse.
    """
    sigma, half = two_sheets(points, n_probes=n_probes, seed=seed)
    if np.isnan(sigma):
        return float("nan")
    return float("inf") if sigma == 0 else half / sigma


def ball_mean(vertices: np.ndarray, points: np.ndarray, radius: float, prior: float = 5.0) -> np.ndarray:
    """Each vertex toward the mean of the points within ``radius``, damped where its ball holds few.

    A vertex with ``n`` points in its ball moves the fraction ``n / (n + prior)`` of the way to
    their mean (not at all when the ball is empty), so on a sparse cloud the mesh stays.

    Args:
        vertices: (V, 3) mesh vertices.
        points: (N, 3) input points, the same frame.
        radius: ball radius (> 0), the points' units.
        prior: pseudo-count that damps vertices with few points (≥ 0).

    Returns:
        The moved vertices (V, 3), a new array.

    Raises:
        ValueError: a bad shape, ``radius`` ≤ 0 or ``prior`` < 0.
    """
    points = as_cloud(points)
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {vertices.shape}")
    if not radius > 0 or not prior >= 0:
        raise ValueError(f"ball_mean needs radius > 0 and prior >= 0, got radius={radius}, prior={prior}")
    balls = cKDTree(points).query_ball_point(vertices, r=radius, workers=2)
    counts = np.fromiter((len(b) for b in balls), dtype=np.int64, count=len(balls))
    flat = np.fromiter((i for b in balls for i in b), dtype=np.int64, count=int(counts.sum()))
    owner = np.repeat(np.arange(len(vertices)), counts)
    sums = np.zeros_like(vertices)
    np.add.at(sums, owner, points[flat])
    has = counts > 0
    means = np.where(has[:, None], sums / np.maximum(counts, 1)[:, None], vertices)
    weight = np.divide(counts, counts + prior, out=np.zeros(len(counts)), where=has)  # 0 for an empty ball
    return vertices + weight[:, None] * (means - vertices)


#: Input points per mesh vertex below which :func:`final_denoise`'s k-nearest mean does not run: the
#: mean of 30 neighbours of a sparse cloud reaches across the surface and pulls it inward (at 1k
#: points it collapsed every shape measured, docs/RESULTS.md's ``3d_knn`` rows).
KNN_MIN_POINTS_PER_VERTEX = 4.0


def _knn_inputs(vertices: np.ndarray, points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, bool]:
    """The checked ``(vertices (V, 3), points (N, 3))`` of a k-nearest pass, and whether the cloud is dense
    enough for it (at least ``k`` points and :data:`KNN_MIN_POINTS_PER_VERTEX` per vertex).

    Raises:
        ValueError: a bad shape or ``k`` < 1.
    """
    points = as_cloud(points)
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {vertices.shape}")
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    return vertices, points, len(points) >= max(k, KNN_MIN_POINTS_PER_VERTEX * len(vertices))


def knn_pass(vertices: np.ndarray, points: np.ndarray, k: int) -> tuple[np.ndarray, bool]:
    """Each vertex to the mean of its ``k`` nearest points, where the cloud has enough points per vertex.

    The mean depends only on which ``k`` points are nearest, so two vertices with the same neighbours
    (either side of a thin plate, or where the cloud is sparse for the mesh) would land on the very
    same position (up to the rounding of the sum) and collapse the faces between them to zero area.
    Such vertices keep their positions: the pass moves a vertex only to a mean of points that no other
    vertex shares.

    Args:
        vertices: (V, 3) mesh vertices.
        points: (N, 3) input points, the same frame.
        k: neighbours averaged (≥ 1).

    Returns:
        The moved vertices (V, 3) and True, or the input array itself and False when the cloud has
        fewer than :data:`KNN_MIN_POINTS_PER_VERTEX` points per vertex (or fewer than ``k``).

    Raises:
        ValueError: a bad shape or ``k`` < 1.
    """
    vertices, points, dense = _knn_inputs(vertices, points, k)
    if not dense:
        return vertices, False
    idx = nearest_indices(vertices, points, k)
    moved = points[idx].mean(axis=1)
    # the same neighbours (in any order, so a rounding difference of the sums does not hide a tie)
    _, group, size = np.unique(np.sort(idx, axis=1), axis=0, return_inverse=True, return_counts=True)
    tied = size[group.reshape(-1)] > 1
    moved[tied] = vertices[tied]
    return moved, True


def project_along_normals(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, k: int = 30, iterations: int = 3
) -> tuple[np.ndarray, bool]:
    """Move each vertex along its normal onto the mean of its ``k`` nearest points, ``iterations`` times.

    A start mesh that wraps a noisy cloud lies outside it (the alpha wrap follows the outermost points
    and keeps an offset): at 2 % noise its F@1 is about 0 and the 3D prior spends most of its first
    stage's steps only travelling inward. One pass moves each vertex by the normal component of
    (k-nearest mean − vertex); the nearest points of a vertex outside the cloud are its outer ones, so
    one pass stops short, and a few passes, each from inside the cloud, settle in its middle. Moving
    only along the normal keeps the triangles' spacing (a plain mean would bunch the vertices).

    Args:
        vertices: (V, 3) mesh vertices.
        faces: (F, 3) faces (for the vertex normals).
        points: (N, 3) input points, the same frame.
        k: neighbours averaged (≥ 1).
        iterations: passes (≥ 0).

    Returns:
        The moved vertices (V, 3) and True, or the input vertices and False when the cloud has fewer than
        :data:`KNN_MIN_POINTS_PER_VERTEX` points per vertex (or fewer than ``k``): a sparse cloud's
        k nearest points reach across the surface and would pull it inward.

    Raises:
        ValueError: bad shapes, ``k`` < 1 or ``iterations`` < 0.
    """
    import trimesh

    vertices, points, dense = _knn_inputs(vertices, points, k)
    if iterations < 0:
        raise ValueError(f"iterations must be >= 0, got {iterations}")
    if iterations == 0 or not dense:
        return vertices, False
    moved = vertices
    for _ in range(iterations):
        normals = trimesh.Trimesh(moved, faces, process=False).vertex_normals
        moved = moved + ((nearest_mean(moved, points, k) - moved) * normals).sum(axis=1, keepdims=True) * normals
    return moved, True


def nearest_indices(vertices: np.ndarray, points: np.ndarray, k: int) -> np.ndarray:
    """(V, k) indices of the ``k`` input points nearest to each vertex, nearest first (no checks)."""
    _, idx = cKDTree(points).query(vertices, k=k, workers=2)
    return np.asarray(idx).reshape(len(vertices), -1)


def nearest_mean(vertices: np.ndarray, points: np.ndarray, k: int) -> np.ndarray:
    """The mean of the ``k`` input points nearest to each vertex (no gate, no checks).

    Args:
        vertices: (V, 3) mesh vertices.
        points: (N, 3) float input points, N ≥ k ≥ 1.
        k: neighbours averaged.

    Returns:
        (V, 3) the neighbour means.
    """
    return points[nearest_indices(vertices, points, k)].mean(axis=1)


#: The noise gauge from which :func:`final_denoise`'s wider k-nearest mean may run (2 % noise reads 0.52
#: and more, 1 % noise 0.46 and less, on 11 shapes × 3 seeds at 25k points: docs/NOISE_GAUGE.md).
WIDE_KNN_GAUGE = 0.5
#: The :func:`wall_ratio` from which the cloud is taken to have thin walls, which a wider mean would pull
#: together (at 2 % noise the table 0.95, the mug 1.55; other shapes 0.73 and less).
WIDE_KNN_WALLS = 0.85


def wide_knn_gate(points: np.ndarray, reading: float) -> tuple[float | None, bool]:
    """Whether :func:`final_denoise`'s wider k-nearest mean opens, given the cloud's :func:`noise_gauge` ``reading``.

    The wall ratio is read only where the gauge reaches :data:`WIDE_KNN_GAUGE` (its cost is a
    :func:`noise_sigma`); the heavy-noise gate, which runs before, and the density gate, in
    :func:`knn_pass`, are the caller's.

    Returns:
        The :func:`wall_ratio` (None when not read) and whether the gate opens (gauge ≥
        :data:`WIDE_KNN_GAUGE` and ratio < :data:`WIDE_KNN_WALLS`).
    """
    if not reading >= WIDE_KNN_GAUGE:  # NaN: too sparse to tell
        return None, False
    walls = wall_ratio(points)
    return walls, bool(walls < WIDE_KNN_WALLS)


def final_denoise(
    vertices: np.ndarray, points: np.ndarray, gauge: float | None, radius: float = 1.75, prior: float = 5.0,
    knn: int | None = None, wide_knn: int | None = None, faces: np.ndarray | None = None, quadric: bool = False,
    heavy_knn: int | None = None,
) -> tuple[np.ndarray, dict]:
    """The pipeline's last geometry pass: :func:`ball_mean` of ``radius`` × σ̂ on heavy noise, else optionally kNN means.

    Args:
        vertices: (V, 3) the final mesh's vertices.
        points: (N, 3) the input points, the same frame.
        gauge: run the ball mean when :func:`noise_gauge` of the points is at least this (None: never, the paper).
        radius: the ball, in multiples of :func:`noise_sigma` of the points (``fit="quadric"``: the plane
            fit's σ̂ overshoots twofold on curved tubes at 5 % noise, and a ball that wide sinks into them).
        prior: :func:`ball_mean`'s damping.
        knn: where the ball mean does not run, :func:`knn_pass` with this many neighbours (None: nothing).
        wide_knn: after that, a second :func:`knn_pass` with this many neighbours where the cloud reads
            moderate noise (:func:`noise_gauge` ≥ :data:`WIDE_KNN_GAUGE`) and no thin walls
            (:func:`wall_ratio` < :data:`WIDE_KNN_WALLS`) (None: never).
        faces: (F, 3) the mesh's faces (needed by ``quadric``).
        quadric: after the kNN means, :func:`dhsp_lite.quadric.quadric_pass`, which projects the
            vertices onto local quadric fits of the points where a cross-validation on the points
            says that predicts them better than the mesh does (clean and sparse-but-clean clouds).
        heavy_knn: where the ball mean ran, a :func:`knn_pass` with this many neighbours after it
            (None: nothing; the ball mean is then the last pass, as before this setting existed).

    Returns:
        The vertices (V, 3) (the input array itself when no pass runs) and a record:
        ``gauge`` (the reading, absent when neither ``gauge`` nor ``wide_knn`` is set), ``sigma``,
        ``denoised`` (bool: the ball mean ran), with ``knn`` ``knn`` (bool: the kNN mean ran) and with
        ``wide_knn`` ``wide_knn`` (bool: the wider mean ran) and ``walls`` (the wall ratio, when read),
        with ``quadric`` the record of :func:`~dhsp_lite.quadric.quadric_pass`, and where the ball mean
        ran with ``heavy_knn`` ``heavy_knn`` (bool: the kNN mean after it ran).

    Raises:
        ValueError: ``quadric`` without ``faces``.
    """
    if quadric and faces is None:
        raise ValueError("final_denoise(quadric=True) needs the mesh's faces")
    record: dict = {"denoised": False}
    reading = float("nan")
    if gauge is not None or wide_knn is not None:
        record["gauge"] = reading = noise_gauge(points)
    if gauge is not None and reading >= gauge:  # not when NaN: too sparse to tell
        sigma = noise_sigma(points, fit="quadric")
        record["sigma"] = sigma
        if sigma > 0:
            record["denoised"] = True
            out = ball_mean(vertices, points, radius * sigma, prior)
            if heavy_knn is not None:
                out, record["heavy_knn"] = knn_pass(out, points, heavy_knn)
            return out, record
    if knn is not None:
        vertices, record["knn"] = knn_pass(vertices, points, knn)
    if wide_knn is not None:
        record["wide_knn"] = False
        walls, opens = wide_knn_gate(points, reading)
        if walls is not None:
            record["walls"] = walls
        if opens:
            vertices, record["wide_knn"] = knn_pass(vertices, points, wide_knn)
    if quadric:
        from dhsp_lite.quadric import quadric_pass

        vertices, quad = quadric_pass(vertices, faces, points)
        record.update(quad)
    return vertices, record
