"""Bake the points' colors into a UV atlas: the texture a DIP correction starts from.

Every texel whose centre lies inside a uv triangle is a point on the surface
(the barycentric mix of its face's corners). Its baked color is a weighted
mean of the colors of the input points nearest to it in 3D (the points where
they are, not their projections: on a mesh that is off the true surface the
nearest input point is the best guess of the true color there). The weights are Gaussian in the distance, with a width
``bandwidth`` times the mean point spacing ``h = sqrt(area / N)``
(``bandwidth = 0``: the nearest point only; ``None``: the width whose
leave-one-out prediction of the points' own colours has the smallest mean
absolute error, :func:`choose_bandwidth`, which picks narrow kernels for clean
colours with sharp edges and wide ones for noisy colours); a neighbour whose surface point
lies on a face facing the other way (the far side of a thin wall) gets no
weight. Texels outside the charts are left at zero here (the caller fills the
gutter).

Two estimators (``order``):

* ``0``: the weighted mean of the neighbours' colours (a Nadaraya-Watson estimate). A narrow
  kernel makes it the nearest point's colour, with a colour step halfway between two points.
* ``1``: a weighted least-squares plane in the texel's tangent plane (local-linear regression, a
  moving-least-squares fit of order 1): ``colour ≈ a + b · (u, v)``, the neighbours' offsets
  ``(u, v)`` in spacings, the texel's colour ``a``. It reproduces a linear colour ramp exactly and
  turns the nearest-point step between two differently coloured points into a ramp, so a squared
  error (a render's PSNR) is smaller at the same absolute error. A small ridge
  (:data:`LOCAL_LINEAR_RIDGE`) on the slope ``b`` keeps it a mean where the neighbours do not span
  the plane (the slope then goes to zero).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from dhsp_lite.prior2d.atlas import Atlas, chart_mask, rasterize_atlas
from dhsp_lite.prior2d.uvmap import face_normals, project_points, tangent_frame

__all__ = [
    "BANDWIDTHS", "LOCAL_LINEAR_RIDGE", "BakedTexture", "bake_at", "bake_side", "bake_texture", "choose_bandwidth",
    "leave_one_out_errors", "local_estimate", "texel_density",
]

#: Kernel widths (in mean point spacings) that :func:`choose_bandwidth` tries.
BANDWIDTHS: tuple[float, ...] = (0.25, 0.35, 0.5, 0.75, 1.0, 1.5, 2.0)

#: Ridge on the slope of the ``order=1`` estimate, relative to the sum of the weights (offsets in
#: spacings): a slope of one colour unit per spacing costs a tenth of what a unit misfit at every
#: neighbour costs.
LOCAL_LINEAR_RIDGE = 0.1


def _check_order(order: int) -> None:
    if order not in (0, 1):
        raise ValueError(f"order must be 0 (weighted mean) or 1 (local-linear), got {order}")


def _plane_design(offsets: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(M, K, 3) rows ``(1, u, v)``: the (M, K, 3) ``offsets`` in the tangent plane of each of the (M, 3) ``normals``."""
    t1, t2 = tangent_frame(normals)
    u, v = np.einsum("mkd,md->mk", offsets, t1), np.einsum("mkd,md->mk", offsets, t2)
    return np.stack([np.ones(u.shape), u, v], axis=-1)


def _plane_value(weight: np.ndarray, design: np.ndarray, colors: np.ndarray) -> np.ndarray:
    """(M, C) value ``a`` of the weighted, slope-ridged least-squares plane ``a + b · (u, v)`` of each place."""
    gram = np.einsum("mk,mki,mkj->mij", weight, design, design)
    ridge = LOCAL_LINEAR_RIDGE * weight.sum(axis=1)
    gram[:, 1, 1] += ridge
    gram[:, 2, 2] += ridge
    return np.linalg.solve(gram, np.einsum("mk,mki,mkc->mic", weight, design, colors))[:, 0, :]


def local_estimate(
    weight: np.ndarray,
    colors: np.ndarray,
    order: int = 0,
    offsets: np.ndarray | None = None,
    normals: np.ndarray | None = None,
) -> np.ndarray:
    """The colour at M places from the weighted colours of their K neighbours.

    Args:
        weight: (M, K) non-negative weights, each row with a positive sum.
        colors: (M, K, C) the neighbours' colours.
        order: 0, the weighted mean; 1, the value at the place of a weighted least-squares plane
            ``a + b · (u, v)`` in its tangent plane (ridge :data:`LOCAL_LINEAR_RIDGE` on ``b``).
        offsets: (M, K, 3) neighbour positions minus the place's, in mean point spacings (``order=1``).
        normals: (M, 3) unit normals of the places' tangent planes (``order=1``).

    Returns:
        (M, C) estimates (not clipped).

    Raises:
        ValueError: an ``order`` other than 0 or 1, or ``order=1`` without offsets and normals.
    """
    _check_order(order)
    if order == 0:
        return np.einsum("mk,mkc->mc", weight, colors) / weight.sum(axis=1, keepdims=True)
    if offsets is None or normals is None:
        raise ValueError("order=1 needs the neighbours' offsets and the places' normals")
    return _plane_value(weight, _plane_design(offsets, normals), colors)


@dataclass
class BakedTexture:
    """Outcome of :func:`bake_texture`.

    Attributes:
        image: (H, W, 3) float64 colors in [0, 1], zero outside the charts.
        mask: (H, W) bool, True where the texel centre lies inside a uv triangle.
        spacing: mean point spacing ``h = sqrt(area / N)`` on the mesh.
        bandwidth: the kernel width used, in mean point spacings.
        distance: (H, W) distance from each chart texel's surface point to the nearest
            point's closest surface point (inf outside the charts).
        face_index: (N,) face of each point's closest surface point.
        bary: (N, 3) barycentrics of that closest point.
        closest: (N, 3) the closest surface points.
    """

    image: np.ndarray
    mask: np.ndarray
    spacing: float
    bandwidth: float
    distance: np.ndarray
    face_index: np.ndarray
    bary: np.ndarray
    closest: np.ndarray


def leave_one_out_errors(
    points: np.ndarray,
    colors: np.ndarray,
    spacing: float,
    neighbors: int = 16,
    candidates: tuple[float, ...] = BANDWIDTHS,
    order: int = 0,
    normals: np.ndarray | None = None,
) -> dict[float, tuple[float, float]]:
    """Each kernel width's error when every point's colour is predicted from its neighbours.

    For every point, its colour is predicted from its ``neighbors`` nearest other points with the
    bake's Gaussian weights and estimator: ``order=0``, their weighted mean (without the facing
    check); ``order=1``, the local-linear estimate in the tangent plane of the point's ``normals``,
    with the bake's facing check (a neighbour whose normal points the other way gets no weight).
    Estimates are clipped to [0, 1] as the bake's texels are.

    Args:
        points: (N, 3) points, N >= 2.
        colors: (N, 3) their colours.
        spacing: mean point spacing ``h``.
        neighbors: neighbours per prediction.
        candidates: widths to try, in spacings (> 0).
        order: the estimator, 0 or 1 (:func:`local_estimate`).
        normals: (N, 3) unit surface normals at the points (``order=1``; e.g. the normals of their
            closest faces).

    Returns:
        width -> (mean absolute, mean squared) error over points and channels.

    Raises:
        ValueError: fewer than two points, a non-positive spacing or candidate, an ``order`` other
            than 0 or 1, or ``order=1`` without (N, 3) normals.
    """
    points = np.asarray(points, dtype=np.float64)
    colors = np.asarray(colors, dtype=np.float64)
    if len(points) < 2 or not spacing > 0 or not candidates or min(candidates) <= 0:
        raise ValueError(f"the leave-one-out colour error needs >= 2 points (got {len(points)}), a spacing > 0 "
                         f"(got {spacing}) and candidates > 0 (got {tuple(candidates)})")
    _check_order(order)
    if order == 1 and (normals is None or np.shape(normals) != points.shape):
        raise ValueError(f"order=1 needs (N, 3) normals for the {len(points)} points, got "
                         f"{None if normals is None else np.shape(normals)}")
    k = min(int(neighbors), len(points) - 1)
    dist, idx = cKDTree(points).query(points, k=k + 1)
    dist, idx = dist.reshape(len(points), k + 1)[:, 1:], idx.reshape(len(points), k + 1)[:, 1:]  # leave the point out
    facing = design = None
    if order == 1:  # the same tangent coordinates for every width
        normals = np.asarray(normals, dtype=np.float64)
        facing = np.einsum("nd,nkd->nk", normals, normals[idx]) > 0.0
        facing[~facing.any(axis=1), 0] = True  # no neighbour faces its way: the nearest one
        design = _plane_design((points[idx] - points[:, None, :]) / spacing, normals)
    errors: dict[float, tuple[float, float]] = {}
    for bw in candidates:
        sigma = bw * spacing
        weight = np.exp(-0.5 * ((dist / sigma) ** 2 - (dist[:, :1] / sigma) ** 2))
        if design is None:
            pred = local_estimate(weight, colors[idx])
        else:
            pred = np.clip(_plane_value(weight * facing, design, colors[idx]), 0.0, 1.0)
        errors[float(bw)] = (float(np.mean(np.abs(pred - colors))), float(np.mean((pred - colors) ** 2)))
    return errors


def choose_bandwidth(
    points: np.ndarray,
    colors: np.ndarray,
    spacing: float,
    neighbors: int = 16,
    candidates: tuple[float, ...] = BANDWIDTHS,
    order: int = 0,
    normals: np.ndarray | None = None,
) -> tuple[float, dict[float, float]]:
    """The kernel width that predicts each point's colour best from its neighbours (leave-one-out).

    The width with the smallest mean absolute error of :func:`leave_one_out_errors` wins (ties:
    the narrower). Arguments and errors: as :func:`leave_one_out_errors`.

    Returns:
        The chosen width and the mean absolute error of every candidate.
    """
    loo = leave_one_out_errors(points, colors, spacing, neighbors, candidates, order, normals)
    errors = {bw: mae for bw, (mae, _) in loo.items()}
    best = min(sorted(errors), key=lambda b: errors[b])
    return best, errors


@dataclass
class _BakeInputs:
    """What every place of a bake reads: the checked arrays, the points' projection, the face normals
    and the spacing and width in use."""

    vertices: np.ndarray
    faces: np.ndarray
    points: np.ndarray
    colors: np.ndarray
    face_index: np.ndarray
    bary: np.ndarray
    closest: np.ndarray
    normals: np.ndarray
    spacing: float
    bandwidth: float


def _bake_inputs(
    vertices: np.ndarray,
    faces: np.ndarray,
    points: np.ndarray,
    colors: np.ndarray,
    neighbors: int,
    bandwidth: float | None,
    projection: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
    order: int,
) -> _BakeInputs:
    """Check a bake's inputs, project the points, and choose the width where ``bandwidth`` is None."""
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    colors = np.asarray(colors, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0 or colors.shape != points.shape:
        raise ValueError(f"points and colors must both be (N, 3) with N > 0, got {points.shape} and {colors.shape}")
    if not (np.isfinite(points).all() and np.isfinite(colors).all()):
        raise ValueError("points and colors must be finite")
    if colors.min() < 0.0 or colors.max() > 1.0:
        raise ValueError("colors must lie in [0, 1]")
    if neighbors < 1:
        raise ValueError(f"neighbors must be >= 1, got {neighbors}")
    if bandwidth is not None and not bandwidth >= 0:
        raise ValueError(f"bandwidth must be >= 0, got {bandwidth}")
    _check_order(order)
    fid, bary, closest = projection if projection is not None else project_points(vertices, faces, points)
    normals = face_normals(vertices, faces)
    area = 0.5 * np.linalg.norm(
        np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]]),
        axis=1,
    ).sum()
    spacing = float(np.sqrt(area / len(points)))
    if bandwidth is None:
        bandwidth = (
            choose_bandwidth(points, colors, spacing, max(int(neighbors), 2), order=order, normals=normals[fid])[0]
            if len(points) > 1 else 0.0
        )
    return _BakeInputs(vertices, faces, points, colors, fid, bary, closest, normals, spacing, float(bandwidth))


def _estimate_at(
    inp: _BakeInputs, places: np.ndarray, place_faces: np.ndarray, neighbors: int, order: int
) -> np.ndarray:
    """The bake's colour at M surface places (M, 3) on the faces ``place_faces`` (M,) of ``inp``'s mesh,
    from its points, colours and the normals of their closest faces: (M, 3), not clipped."""
    points, colors, spacing, bandwidth = inp.points, inp.colors, inp.spacing, inp.bandwidth
    place_normals, point_normals = inp.normals[place_faces], inp.normals[inp.face_index]
    k = min(int(neighbors) if bandwidth > 0 else 1, len(points))
    tree = cKDTree(points)
    dist, idx = tree.query(places, k=k)
    if k == 1:
        dist, idx = dist[:, None], idx[:, None]
    facing = np.einsum("nd,nkd->nk", place_normals, point_normals[idx]) > 0.0
    if bandwidth > 0:
        sigma = bandwidth * spacing
        weight = np.exp(-0.5 * (dist / sigma) ** 2 + 0.5 * (dist[:, :1] / sigma) ** 2)  # nearest has weight 1
    else:
        weight = np.ones_like(dist)
    weight = weight * facing
    mixed = np.zeros((len(places), 3))
    ok = weight.sum(axis=1) > 0
    if order == 1 and k > 1:
        offsets = (points[idx[ok]] - places[ok, None, :]) / spacing
        mixed[ok] = local_estimate(weight[ok], colors[idx[ok]], 1, offsets, place_normals[ok])
    else:
        mixed[ok] = local_estimate(weight[ok], colors[idx[ok]])
    if not ok.all():  # no neighbour faces the place's way: the nearest facing one of more, else the nearest
        rows = np.nonzero(~ok)[0]
        k2 = min(8 * max(k, 4), len(points))
        _, idx2 = tree.query(places[rows], k=k2)
        idx2 = idx2.reshape(len(rows), k2)
        facing2 = np.einsum("nd,nkd->nk", place_normals[rows], point_normals[idx2]) > 0.0
        first = np.where(facing2.any(axis=1), np.argmax(facing2, axis=1), 0)
        mixed[rows] = colors[idx2[np.arange(len(rows)), first]]
    return mixed


def bake_texture(
    vertices: np.ndarray,
    faces: np.ndarray,
    atlas: Atlas,
    points: np.ndarray,
    colors: np.ndarray,
    neighbors: int = 8,
    bandwidth: float | None = 0.5,
    projection: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    order: int = 0,
) -> BakedTexture:
    """Color every chart texel from the input points nearest to its surface point.

    Args:
        vertices: (V, 3) mesh vertices.
        faces: (F, 3) mesh faces (those of ``atlas``).
        atlas: the mesh's atlas.
        points: (N, 3) input points.
        colors: (N, 3) their colors in [0, 1].
        neighbors: points averaged per texel (k of the k-d tree query).
        bandwidth: Gaussian width in mean point spacings; 0 takes the nearest point only;
            None chooses it with :func:`choose_bandwidth`.
        projection: optional result of :func:`dhsp_lite.prior2d.uvmap.project_points` for these
            points (face index, barycentrics, closest points), to avoid computing it twice.
        order: the estimator: 0, the weighted mean; 1, local-linear in the texel's tangent plane
            (:func:`local_estimate`; the width choice then predicts with it too, each point in the
            plane of its closest face). With ``bandwidth=0`` both are the nearest point's colour.

    Returns:
        The :class:`BakedTexture`.

    Raises:
        ValueError: malformed inputs, colors outside [0, 1], ``neighbors`` < 1,
            a negative ``bandwidth`` or an ``order`` other than 0 or 1.
    """
    if not np.array_equal(atlas.vmapping[atlas.faces], np.asarray(faces)):
        raise ValueError("the atlas does not belong to these faces (vmapping[atlas.faces] != faces)")
    inp = _bake_inputs(vertices, faces, points, colors, neighbors, bandwidth, projection, order)
    face_img, bary_img = rasterize_atlas(atlas)
    mask = face_img >= 0
    tex_face = face_img[mask]
    tex_pos = np.einsum("nk,nkd->nd", bary_img[mask], inp.vertices[inp.faces[tex_face]])
    mixed = _estimate_at(inp, tex_pos, tex_face, neighbors, order)
    image = np.zeros(mask.shape + (3,))
    image[mask] = np.clip(mixed, 0.0, 1.0)
    distance = np.full(mask.shape, np.inf)
    distance[mask] = cKDTree(inp.closest).query(tex_pos)[0]
    return BakedTexture(
        image=image, mask=mask, spacing=inp.spacing, bandwidth=inp.bandwidth, distance=distance,
        face_index=inp.face_index, bary=inp.bary, closest=inp.closest,
    )


def bake_at(
    vertices: np.ndarray,
    faces: np.ndarray,
    places: np.ndarray,
    place_faces: np.ndarray,
    points: np.ndarray,
    colors: np.ndarray,
    neighbors: int = 8,
    bandwidth: float | None = 0.5,
    projection: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    order: int = 0,
) -> tuple[np.ndarray, float]:
    """The bake's colour at any surface points of the mesh: :func:`bake_texture` without an atlas.

    Every place gets the colour a texel centred on it would get (same neighbours, width, facing check
    and estimator), so this is the bake at an unbounded texture resolution: what the bake's
    estimator can do, apart from the texels' size.

    Args:
        vertices: (V, 3) mesh vertices.
        faces: (F, 3) mesh faces.
        places: (M, 3) points on the mesh's surface.
        place_faces: (M,) the face each place lies on.
        points, colors, neighbors, bandwidth, projection, order: as :func:`bake_texture`.

    Returns:
        (M, 3) colours in [0, 1], and the width used (in mean point spacings).

    Raises:
        ValueError: as :func:`bake_texture`, or places and place_faces of other shapes.
    """
    inp = _bake_inputs(vertices, faces, points, colors, neighbors, bandwidth, projection, order)
    places = np.ascontiguousarray(places, dtype=np.float64)
    place_faces = np.asarray(place_faces, dtype=np.int64)
    if places.ndim != 2 or places.shape[1] != 3 or place_faces.shape != (len(places),):
        raise ValueError(f"places must be (M, 3) and place_faces (M,), got {places.shape} and {place_faces.shape}")
    if len(place_faces) and not (0 <= place_faces.min() and place_faces.max() < len(inp.faces)):
        raise ValueError(f"place_faces must index the {len(inp.faces)} faces")
    mixed = _estimate_at(inp, places, place_faces, neighbors, order)
    return np.clip(mixed, 0.0, 1.0), inp.bandwidth


def texel_density(atlas: Atlas, n_points: int) -> dict[str, float]:
    """How many texels the atlas gives each triangle and each input point.

    Args:
        atlas: the atlas.
        n_points: number of input points.

    Returns:
        dict with ``chart_texels`` (texel centres inside a uv triangle), ``coverage`` (their share
        of the image), ``texels_per_face`` and ``texels_per_point``.

    Raises:
        ValueError: ``n_points`` < 1.
    """
    if n_points < 1:
        raise ValueError(f"n_points must be >= 1, got {n_points}")
    inside = int(chart_mask(atlas).sum())  # coverage(atlas) is inside / resolution²
    return {
        "chart_texels": float(inside),
        "coverage": inside / atlas.resolution**2,
        "texels_per_face": inside / len(atlas.faces),
        "texels_per_point": inside / n_points,
    }


def bake_side(atlas: Atlas, n_points: int, texels_per_point: float | None, multiple: int = 16, max_side: int = 2048) -> int:
    """Image side at which the atlas's charts hold at least ``texels_per_point`` texels per input point.

    The uvs stay as they are; only the image is made larger (never smaller), so the count of chart
    texels grows with the square of the side: side = ``atlas.resolution`` · sqrt(wanted / measured),
    rounded up to a multiple of ``multiple`` and at most ``max_side``.

    Args:
        atlas: the atlas at its own resolution.
        n_points: number of input points.
        texels_per_point: the wanted chart texels per point (None: the atlas's resolution).
        multiple: the side is a multiple of this.
        max_side: largest side returned.

    Returns:
        The side in pixels, >= ``atlas.resolution`` (or ``atlas.resolution`` itself, when that already
        holds enough texels or ``texels_per_point`` is None).

    Raises:
        ValueError: ``n_points`` < 1 or ``texels_per_point`` <= 0.
    """
    if texels_per_point is None:
        return atlas.resolution
    if not texels_per_point > 0:
        raise ValueError(f"texels_per_point must be > 0 or None, got {texels_per_point}")
    have = texel_density(atlas, n_points)["texels_per_point"]
    if have >= texels_per_point:
        return atlas.resolution
    side = atlas.resolution * np.sqrt(texels_per_point / max(have, 1e-12))  # > resolution: have < wanted
    return int(min(np.ceil(side / multiple) * multiple, max(max_side, atlas.resolution)))
