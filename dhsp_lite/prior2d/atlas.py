"""UV atlases: making them, measuring them, rasterising them, subdividing them with their mesh.

Convention (whole project): uv in [0, 1]^2, u to the right, v up. An image of
shape (H, W, C) (NumPy) or (C, H, W) (torch) has row 0 at the top (v = 1);
pixel (row i, col j) has its centre at u = (j + 0.5) / W, v = 1 - (i + 0.5) / H.
In *pixel coordinates* used below, x = u W - 0.5 = j and y = (1 - v) H - 0.5 = i
at pixel centres.

* :func:`make_atlas` -- xatlas charts, repacked until they fit the requested
  resolution with the requested gutter, then rescaled explicitly.
* :func:`pixels_per_triangle`, :func:`resolution_for`, :func:`min_chart_gap` -- how many
  texels a face gets, the side that gives it enough, the gutter actually left.
* :func:`rasterize_atlas` (and :func:`face_id_image`, :func:`chart_mask`) -- the face and
  barycentrics of every pixel centre, computed once per atlas.
* :func:`subdivide_with_atlas` -- midpoint subdivision of the mesh and its atlas together.

Reading and writing maps on an atlas is :mod:`dhsp_lite.prior2d.uvmap`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import xatlas

from dhsp_lite.meshcheck import check_mesh
from dhsp_lite.prior2d.xatlas_handle import atlas_object

__all__ = [
    "Atlas",
    "CHART_AREA_SPLITS",
    "chart_mask",
    "coverage",
    "face_id_image",
    "make_atlas",
    "min_chart_gap",
    "pixels_per_triangle",
    "rasterize_atlas",
    "resolution_for",
    "subdivide_with_atlas",
    "triangle_barycentrics",
    "uv_to_pixel",
]


#: Caps on a chart's area (the mesh's area over each) that :func:`make_atlas` tries below ``min_coverage``.
CHART_AREA_SPLITS: tuple[int, ...] = (8, 16, 32)


@dataclass
class Atlas:
    """A UV atlas of a triangle mesh.

    Attributes:
        vmapping: (Va,) int64, mesh-vertex index of every atlas vertex (a mesh
            vertex on a chart seam has several atlas copies).
        faces: (F, 3) int64 atlas-vertex indices; face ``k`` and its corner
            order are those of the mesh face ``k``
            (``vmapping[faces] == mesh_faces``).
        uv: (Va, 2) float64 uv in [0, 1] (v up).
        resolution: side of the square image the atlas was laid out for.

    The rasterisation (:func:`rasterize_atlas`) is computed once per atlas and kept, read-only:
    treat an atlas as fixed once made (a changed layout is a new :class:`Atlas`).
    """

    vmapping: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    resolution: int
    _raster: tuple[np.ndarray, np.ndarray] | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def n_charts(self) -> int:
        """Number of charts (connected components of the atlas faces)."""
        return int(_chart_labels(self.faces, len(self.uv)).max() + 1) if len(self.faces) else 0

    def face_charts(self) -> np.ndarray:
        """Chart index of every face (connected components of the atlas faces), shape (F,) int64."""
        return _chart_labels(self.faces, len(self.uv))[self.faces[:, 0]].astype(np.int64)


# --------------------------------------------------------------------------- helpers


def _chart_labels(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Connected-component label of every atlas vertex, shape (Va,)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rows = faces[:, [0, 1, 2]].reshape(-1)
    cols = faces[:, [1, 2, 0]].reshape(-1)
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_vertices, n_vertices))
    _, labels = connected_components(graph, directed=False)
    return labels


def uv_to_pixel(uv: np.ndarray, resolution: int) -> np.ndarray:
    """uv (N, 2) -> pixel coordinates (x, y) (N, 2) of a ``resolution``² image, pixel centres at integers."""
    return np.stack([uv[:, 0] * resolution - 0.5, (1.0 - uv[:, 1]) * resolution - 0.5], axis=1)


def _pack(
    uv_px: np.ndarray, faces: np.ndarray, padding: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Repack charts given in texel units at scale 1 (xatlas ``add_uv_mesh``)."""
    with atlas_object() as packer:
        packer.add_uv_mesh(uv_px.astype(np.float32), faces.astype(np.uint32))
        opts = xatlas.PackOptions()
        opts.padding = int(padding)
        opts.bilinear = True
        opts.resolution = 0
        opts.texels_per_unit = 1.0
        packer.generate(xatlas.ChartOptions(), opts)
        vmap, pfaces, puv = packer[0]
        return (
            vmap.astype(np.int64),
            pfaces.astype(np.int64),
            puv.astype(np.float64) * [packer.width, packer.height],
            int(packer.width),
            int(packer.height),
        )


# --------------------------------------------------------------------------- making an atlas


def make_atlas(
    vertices: np.ndarray,
    faces: np.ndarray,
    resolution: int,
    padding: int = 4,
    max_repacks: int = 8,
    chart_options: xatlas.ChartOptions | None = None,
    min_coverage: float = 0.0,
) -> Atlas:
    """Build a UV atlas whose charts fit a ``resolution`` x ``resolution`` image.

    xatlas segments the mesh into charts and packs them, but the atlas it
    returns is rarely the size asked for (often 1.3-2.5x larger at low
    resolution), so gutters shrink when it is scaled down. Here the charts
    are repacked (``xatlas`` ``add_uv_mesh``, fast: no re-segmentation) at a
    chart scale adjusted until the packed atlas, gutters included, fits in
    ``resolution - 2 * padding`` texels; the result is then mapped to this
    image explicitly (one scale for u and v, so aspect ratio is kept, scale
    >= 1 whenever a fitting pack was found, so gutters stay >= ``padding``
    pixels) and centred, leaving a ``padding``-pixel border: every uv lies in
    [padding / res, 1 - padding / res]. The gap between two charts is at
    least ``padding`` pixels (checked by :func:`min_chart_gap`); xatlas's own
    per-chart padding is set to about half of it.

    xatlas grows charts as large as its flatness criteria allow; a long thin part (a sword's
    blade) then becomes one long chart that no square packs well (o3d_sword's charts cover 8 % of
    the image, other shapes' 37-49 %). With ``min_coverage`` > 0 and xatlas's default chart options,
    an atlas whose charts cover less than that share of the image is made again with the charts'
    area capped at 1/8, 1/16 and 1/32 of the mesh's (:data:`CHART_AREA_SPLITS`), and the atlas
    with the largest coverage is kept (o3d_sword: 0.08 -> 0.31; capping lowers the coverage of the
    other shapes, which is why it is only a fallback).

    Args:
        vertices: (V, 3) mesh vertex positions.
        faces: (F, 3) mesh triangles (vertex indices).
        resolution: side of the square map in pixels.
        padding: gutter in pixels between charts and around the border.
        max_repacks: repacking attempts to hit the size.
        chart_options: xatlas chart segmentation options (default: xatlas's).
        min_coverage: share of the image the charts should cover, in [0, 1); below it the charts
            are capped in area and the best of the tries is kept (only with the default
            ``chart_options``). 0: xatlas's charts as they are.

    Returns:
        The atlas; face order and corner order are those of ``faces``.

    Raises:
        ValueError: on malformed input, a resolution too small for the padding, or a
            ``min_coverage`` outside [0, 1).
    """
    vertices, faces = check_mesh(vertices, faces)
    if resolution < 8 or padding < 0 or resolution - 2 * padding < 4:
        raise ValueError(
            f"resolution {resolution} is too small for padding {padding} (need res - 2*pad >= 4)"
        )
    if not 0.0 <= min_coverage < 1.0:
        raise ValueError(f"min_coverage must lie in [0, 1), got {min_coverage}")
    atlas = _make_atlas(vertices, faces, resolution, padding, max_repacks, chart_options)
    if min_coverage <= 0.0 or chart_options is not None:
        return atlas
    best, best_cover = atlas, coverage(atlas)
    if best_cover >= min_coverage:
        return atlas
    tri = vertices[faces]
    area = 0.5 * float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    for split in CHART_AREA_SPLITS:
        options = xatlas.ChartOptions()
        options.max_chart_area = area / split
        candidate = _make_atlas(vertices, faces, resolution, padding, max_repacks, options)
        cover = coverage(candidate)
        if cover > best_cover:
            best, best_cover = candidate, cover
    return best


def coverage(atlas: Atlas) -> float:
    """Share of the atlas image whose texel centres lie inside a uv triangle."""
    return float(chart_mask(atlas).mean())


def _make_atlas(
    vertices: np.ndarray,
    faces: np.ndarray,
    resolution: int,
    padding: int,
    max_repacks: int,
    chart_options: xatlas.ChartOptions | None,
) -> Atlas:
    """:func:`make_atlas` for checked input and one set of chart options."""
    target = resolution - 2 * padding
    # xatlas pads every chart on each side, and bilinear=True adds one texel more: the gap between two
    # charts is about 2 * q + 2 texels (measured 2 q + 1.7 after conservative rasterisation), so this
    # q gives gaps >= `padding`.
    q = max(0, math.ceil((padding - 1) / 2))

    with atlas_object() as seg:
        seg.add_mesh(vertices.astype(np.float32), faces.astype(np.uint32))
        opts = xatlas.PackOptions()
        opts.resolution = int(resolution)
        opts.padding = q
        opts.bilinear = True
        seg.generate(chart_options if chart_options is not None else xatlas.ChartOptions(), opts)
        vmap1, faces1, uv1 = seg[0]
        vmap1 = vmap1.astype(np.int64)
        faces1 = faces1.astype(np.int64)
        px1 = uv1.astype(np.float64) * [seg.width, seg.height]
        seg_side = max(seg.width, seg.height)

    # Repack at a chart scale s until the packed atlas fits `target` texels; keep the largest fit.
    best = None
    scale = target / seg_side
    lo, hi = 0.0, math.inf
    for _ in range(max_repacks):
        vmap2, faces2, px2, w, h = _pack(px1 * scale, faces1, q)
        side = max(w, h)
        if side <= target:
            if best is None or scale > best[0]:
                best = (scale, vmap2, faces2, px2)
            lo = max(lo, scale)
            if side >= target - 1:
                break
        else:
            hi = min(hi, scale)
        proposal = scale * target / side
        if not lo < proposal < hi:
            proposal = 0.5 * (lo + hi) if math.isfinite(hi) else proposal
        scale = proposal
    if best is None:  # could not fit: shrink the last pack explicitly (gutters drop below `padding`)
        best = (scale, vmap2, faces2, px2)
    _, vmap2, faces2, px2 = best
    vmapping = vmap1[vmap2]
    # Faces of the repack are in the same order; restore the mesh corner order if it changed.
    atlas_faces = _match_corners(faces2, vmapping, faces)

    # Explicit placement: uniform scale into [padding, res - padding] pixels, centred.
    lo_px, hi_px = px2.min(axis=0), px2.max(axis=0)
    extent = np.maximum(hi_px - lo_px, 1e-12)
    fit = float(np.min(target / extent))
    offset = padding + 0.5 * (target - extent * fit)
    tex = (px2 - lo_px) * fit + offset  # texel units, y as xatlas (down or up does not matter: a layout)
    uv = tex / resolution
    uv = np.clip(uv, padding / resolution, 1.0 - padding / resolution)
    return Atlas(vmapping=vmapping, faces=atlas_faces, uv=uv, resolution=int(resolution))


def _match_corners(atlas_faces: np.ndarray, vmapping: np.ndarray, mesh_faces: np.ndarray) -> np.ndarray:
    """Rotate the corners of each atlas face so that ``vmapping[faces] == mesh_faces``."""
    mapped = vmapping[atlas_faces]
    if np.array_equal(mapped, mesh_faces):
        return atlas_faces
    out = atlas_faces.copy()
    done = np.zeros(len(mesh_faces), dtype=bool)
    for shift in range(3):
        rolled = np.roll(atlas_faces, -shift, axis=1)
        ok = ~done & np.all(vmapping[rolled] == mesh_faces, axis=1)
        out[ok] = rolled[ok]
        done |= ok
    if not done.all():
        raise ValueError("xatlas changed the faces of the mesh (degenerate or duplicate faces?)")
    return out


def pixels_per_triangle(atlas: Atlas) -> float:
    """Mean uv area of a face in pixels of the atlas resolution.

    Args:
        atlas: the atlas.

    Returns:
        Mean over faces of the uv triangle area times ``resolution**2``.
    """
    a, b, c = (atlas.uv[atlas.faces[:, k]] for k in range(3))
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    return float(np.mean(0.5 * np.abs(cross)) * atlas.resolution**2)


def resolution_for(n_faces: int, pixels_per_face: float, utilization: float = 0.6, multiple: int = 32) -> int:
    """Smallest map side giving about ``pixels_per_face`` pixels per triangle.

    Args:
        n_faces: face count of the mesh.
        pixels_per_face: wanted mean uv area of a face in pixels.
        utilization: fraction of the image covered by charts (xatlas with the
            gutters used here gives about 0.5-0.7).
        multiple: the side is rounded up to a multiple of this (``2**depth``
            of the DIP network).

    Returns:
        The resolution.

    Raises:
        ValueError: for non-positive arguments.
    """
    if n_faces <= 0 or pixels_per_face <= 0 or not 0 < utilization <= 1 or multiple <= 0:
        raise ValueError("n_faces, pixels_per_face, multiple must be > 0 and utilization in (0, 1]")
    side = math.sqrt(n_faces * pixels_per_face / utilization)
    return int(math.ceil(side / multiple) * multiple)


def min_chart_gap(atlas: Atlas, samples_per_edge: int = 8) -> float:
    """Smallest distance in pixels between two different charts (inf for one chart).

    Samples the boundary edges of every chart and measures the closest
    sample of another chart (a k-d tree query; accurate to about one sample
    spacing along an edge).

    Args:
        atlas: the atlas.
        samples_per_edge: samples per boundary edge.

    Returns:
        The gap in pixels.
    """
    from scipy.spatial import cKDTree

    labels = _chart_labels(atlas.faces, len(atlas.uv))
    if labels.max() == 0:
        return math.inf
    edges = np.sort(atlas.faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    boundary = uniq[counts == 1]
    t = np.linspace(0.0, 1.0, samples_per_edge)[None, :, None]
    pts = atlas.uv[boundary[:, 0]][:, None] * (1 - t) + atlas.uv[boundary[:, 1]][:, None] * t
    pts = pts.reshape(-1, 2) * atlas.resolution
    lab = np.repeat(labels[boundary[:, 0]], samples_per_edge)
    tree = cKDTree(pts)
    best = math.inf
    k = 16
    dist, idx = tree.query(pts, k=min(k, len(pts)))
    other = lab[idx] != lab[:, None]
    if other.any():
        best = float(dist[other].min())
    if not math.isfinite(best) or best > dist[:, -1].min():  # fall back to an exact per-chart check
        for c in np.unique(lab):
            d, _ = cKDTree(pts[lab != c]).query(pts[lab == c])
            best = min(best, float(d.min()))
    return best


# --------------------------------------------------------------------------- rasterisation


def rasterize_atlas(atlas: Atlas) -> tuple[np.ndarray, np.ndarray]:
    """Face id and barycentrics of every pixel centre inside a uv triangle.

    Vectorised: every (triangle, pixel-in-its-bounding-box) pair is tested
    with one barycentric computation; computed once per atlas and kept (the arrays are
    read-only).

    Args:
        atlas: the atlas.

    Returns:
        face_id: (H, W) int64, face index of the triangle containing the pixel
            centre, -1 outside every chart.
        bary: (H, W, 3) float64 barycentrics of the pixel centre in that face
            (zeros outside).
    """
    if atlas._raster is None:
        atlas._raster = _rasterize(atlas)
    return atlas._raster


def _rasterize(atlas: Atlas) -> tuple[np.ndarray, np.ndarray]:
    res = atlas.resolution
    tri = uv_to_pixel(atlas.uv, res)[atlas.faces]  # (F, 3, 2) pixel coords
    lo = np.clip(np.ceil(tri.min(axis=1) - 1e-9), 0, res - 1).astype(np.int64)
    hi = np.clip(np.floor(tri.max(axis=1) + 1e-9), 0, res - 1).astype(np.int64)
    nx = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    ny = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    counts = nx * ny
    face = np.repeat(np.arange(len(tri)), counts)
    start = np.repeat(np.cumsum(counts) - counts, counts)
    local = np.arange(counts.sum()) - start
    x = lo[face, 0] + local % nx[face]
    y = lo[face, 1] + local // nx[face]
    bary = triangle_barycentrics(tri[face], np.stack([x, y], axis=1).astype(np.float64))
    inside = np.all(bary >= -1e-9, axis=1)
    face_id = np.full((res, res), -1, dtype=np.int64)
    bary_img = np.zeros((res, res, 3))
    face_id[y[inside], x[inside]] = face[inside]
    bary_img[y[inside], x[inside]] = bary[inside]
    face_id.flags.writeable = False
    bary_img.flags.writeable = False
    return face_id, bary_img


def triangle_barycentrics(tri: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Barycentrics (N, 3) of 2D points p (N, 2) in triangles tri (N, 3, 2); degenerate -> -1."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    ok = np.abs(den) > 1e-14
    den = np.where(ok, den, 1.0)
    w1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    w2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    out = np.stack([1.0 - w1 - w2, w1, w2], axis=1)
    out[~ok] = -1.0
    return out


def face_id_image(atlas: Atlas) -> np.ndarray:
    """(H, W) int64 image of the face whose uv triangle holds each pixel centre, -1 outside."""
    return rasterize_atlas(atlas)[0]


def chart_mask(atlas: Atlas) -> np.ndarray:
    """(H, W) bool, True where the pixel centre lies inside a uv triangle."""
    return face_id_image(atlas) >= 0


# --------------------------------------------------------------------------- subdivision


def _midpoint_subdivide(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One midpoint subdivision step of the connectivity.

    Returns:
        new_faces: (4F, 3), faces ``4k .. 4k+3`` replace face ``k``.
        edges: (E, 2) sorted vertex pairs; new vertex ``n_vertices + e`` is the midpoint of edge ``e``.
        face_edge: (F, 3) edge id of each face side (0-1, 1-2, 2-0).
    """
    sides = faces[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2)
    edges, inverse = np.unique(np.sort(sides, axis=1), axis=0, return_inverse=True)
    face_edge = inverse.reshape(-1, 3)
    m = n_vertices + face_edge  # mid 01, 12, 20
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    m01, m12, m20 = m[:, 0], m[:, 1], m[:, 2]
    new = np.stack(
        [
            np.stack([a, m01, m20], 1),
            np.stack([m01, b, m12], 1),
            np.stack([m20, m12, c], 1),
            np.stack([m01, m12, m20], 1),
        ],
        axis=1,
    ).reshape(-1, 3)
    return new, edges, face_edge


def subdivide_with_atlas(
    vertices: np.ndarray, faces: np.ndarray, atlas: Atlas, levels: int = 1
) -> tuple[np.ndarray, np.ndarray, Atlas]:
    """Midpoint-subdivide a mesh and its atlas together.

    The 3D subdivision is built from the mesh faces and the uv subdivision
    from the atlas faces, both in the same face order, so each new atlas
    vertex (a uv edge midpoint) maps to the 3D midpoint of the corresponding
    mesh edge; seam edges get one 3D midpoint and one atlas copy per side.

    Args:
        vertices: (V, 3) mesh vertices.
        faces: (F, 3) mesh faces (the faces the atlas was made for).
        atlas: the atlas.
        levels: number of subdivisions (each multiplies the faces by 4).

    Returns:
        vertices: (V', 3) subdivided mesh vertices (midpoints).
        faces: (4**levels F, 3) subdivided faces.
        atlas: the matching subdivided atlas.
    """
    vertices, faces = check_mesh(vertices, faces)
    if levels < 0:
        raise ValueError(f"levels must be >= 0, got {levels}")
    if not np.array_equal(atlas.vmapping[atlas.faces], faces):
        raise ValueError("the atlas does not belong to these faces (vmapping[atlas.faces] != faces)")
    v, f = vertices, faces
    vm, af, uv = atlas.vmapping, atlas.faces, atlas.uv
    for _ in range(levels):
        f_new, edges, face_edge = _midpoint_subdivide(f, len(v))
        af_new, aedges, aface_edge = _midpoint_subdivide(af, len(uv))
        v = np.concatenate([v, 0.5 * (v[edges[:, 0]] + v[edges[:, 1]])])
        uv = np.concatenate([uv, 0.5 * (uv[aedges[:, 0]] + uv[aedges[:, 1]])])
        vm_new = np.empty(len(aedges), dtype=np.int64)
        vm_new[aface_edge.reshape(-1)] = (len(v) - len(edges)) + face_edge.reshape(-1)
        vm = np.concatenate([vm, vm_new])
        f, af = f_new, af_new
    return v, f, Atlas(vmapping=vm, faces=af, uv=uv, resolution=atlas.resolution)
