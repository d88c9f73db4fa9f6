"""Tests of dhsp_lite.prior2d.atlas and dhsp_lite.prior2d.uvmap: atlas layout, rasterisation, projection, sparse / dense UV maps."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from dhsp_lite.prior2d.atlas import (
    Atlas,
    chart_mask,
    coverage,
    face_id_image,
    make_atlas,
    min_chart_gap,
    pixels_per_triangle,
    rasterize_atlas,
    resolution_for,
    subdivide_with_atlas,
)
from dhsp_lite.prior2d.uvmap import (
    SparseMap,
    map_to_subdivided_mesh,
    map_to_vertices,
    mesh_to_map,
    points_uv,
    project_points,
    rasterize_sparse,
    sample_map,
)


def _sphere(sub: int = 3) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=sub)


def _torus() -> trimesh.Trimesh:
    return trimesh.creation.torus(1.0, 0.35, major_sections=40, minor_sections=16)


def _size(v: np.ndarray) -> float:
    return float(np.linalg.norm(v.max(0) - v.min(0)))


def _half_triangle_atlas(res: int) -> Atlas:
    """One triangle covering the lower-left half of the uv square."""
    return Atlas(
        vmapping=np.arange(3),
        faces=np.array([[0, 1, 2]]),
        uv=np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]),
        resolution=res,
    )


# --------------------------------------------------------------------------- atlas


@pytest.mark.parametrize("res,pad", [(64, 2), (128, 4)])
def test_make_atlas_fits_requested_resolution_and_gutter(res: int, pad: int) -> None:
    mesh = _torus()
    atlas = make_atlas(mesh.vertices, mesh.faces, res, pad)
    assert atlas.resolution == res
    # Same faces and corner order as the mesh.
    np.testing.assert_array_equal(atlas.vmapping[atlas.faces], mesh.faces)
    # All uvs inside the border gutter, and the layout fills the image along one axis.
    lo, hi = pad / res, 1 - pad / res
    assert atlas.uv.min() >= lo - 1e-9 and atlas.uv.max() <= hi + 1e-9
    extent = atlas.uv.max(0) - atlas.uv.min(0)
    assert extent.max() == pytest.approx(hi - lo, abs=1e-9)
    # Gaps between charts of at least `pad` pixels after the rescale.
    assert atlas.n_charts > 1
    assert min_chart_gap(atlas) >= pad
    # Charts do not overlap: total uv area equals the area of their union (pixel count, 5 % tolerance).
    covered = chart_mask(atlas).sum()
    assert covered == pytest.approx(pixels_per_triangle(atlas) * len(mesh.faces), rel=0.05)


def test_face_charts_label_faces_by_connected_chart() -> None:
    mesh = _torus()
    atlas = make_atlas(mesh.vertices, mesh.faces, 128, 4)
    charts = atlas.face_charts()
    assert charts.shape == (len(mesh.faces),) and charts.dtype == np.int64
    assert len(np.unique(charts)) == atlas.n_charts > 1
    # Faces sharing an atlas vertex are in the same chart; faces of different charts share none.
    for c in np.unique(charts)[:5]:
        inside = np.unique(atlas.faces[charts == c])
        outside = np.unique(atlas.faces[charts != c])
        assert np.intersect1d(inside, outside).size == 0


def test_make_atlas_rejects_bad_input() -> None:
    mesh = _sphere(1)
    with pytest.raises(ValueError, match="too small"):
        make_atlas(mesh.vertices, mesh.faces, 16, 8)
    with pytest.raises(ValueError, match="faces"):
        make_atlas(mesh.vertices, mesh.faces[:, :2], 64, 2)


def test_pixels_per_triangle_and_resolution_for_closed_form() -> None:
    atlas = _half_triangle_atlas(10)
    assert pixels_per_triangle(atlas) == pytest.approx(50.0)
    # sqrt(1000 * 10 / 0.5) = 141.4 -> next multiple of 32 is 160.
    assert resolution_for(1000, 10.0, utilization=0.5, multiple=32) == 160
    with pytest.raises(ValueError):
        resolution_for(0, 10.0)


def test_pixels_per_triangle_grows_with_resolution_squared() -> None:
    mesh = _sphere(3)
    p128 = pixels_per_triangle(make_atlas(mesh.vertices, mesh.faces, 128, 2))
    p256 = pixels_per_triangle(make_atlas(mesh.vertices, mesh.faces, 256, 2))
    # Ideal ratio 4; gutters take a larger share at 128 px, so the ratio is a bit above it.
    assert 3.2 < p256 / p128 < 5.5


# --------------------------------------------------------------------------- rasterisation


def test_face_id_image_matches_pixel_centre_convention() -> None:
    res = 8
    atlas = _half_triangle_atlas(res)
    i, j = np.mgrid[0:res, 0:res]
    u, v = (j + 0.5) / res, 1 - (i + 0.5) / res
    expected = u + v <= 1 + 1e-9
    np.testing.assert_array_equal(face_id_image(atlas) == 0, expected)
    np.testing.assert_array_equal(chart_mask(atlas), expected)
    face_id, bary = rasterize_atlas(atlas)
    # Barycentrics reproduce the pixel-centre uv.
    uv_rec = np.einsum("hwk,kd->hwd", bary, atlas.uv)
    np.testing.assert_allclose(uv_rec[expected], np.stack([u, v], -1)[expected], atol=1e-12)


def test_rasterisation_is_computed_once_per_atlas_and_read_only() -> None:
    atlas = _half_triangle_atlas(8)
    face_id, bary = rasterize_atlas(atlas)
    assert rasterize_atlas(atlas)[0] is face_id and rasterize_atlas(atlas)[1] is bary
    with pytest.raises(ValueError, match="read-only"):
        face_id[0, 0] = 5
    other = _half_triangle_atlas(8)  # the same layout, made again: its own cache
    assert rasterize_atlas(other)[0] is not face_id
    np.testing.assert_array_equal(rasterize_atlas(other)[0], face_id)


def test_rasterize_sparse_means_and_counts() -> None:
    res = 4
    uv = np.array([[0.1, 0.9], [0.2, 0.95], [0.9, 0.1], [0.6, 0.4]])  # pixels (0,0), (0,0), (3,3), (2,2)
    values = np.array([[1.0], [3.0], [5.0], [7.0]])
    image, count = rasterize_sparse(SparseMap(uv, values), res)
    assert image.shape == (4, 4, 1) and count.shape == (4, 4)
    assert count[0, 0] == 2 and count[3, 3] == 1 and count[2, 2] == 1 and count.sum() == 4
    assert image[0, 0, 0] == pytest.approx(2.0) and image[3, 3, 0] == 5.0 and image[2, 2, 0] == 7.0


# --------------------------------------------------------------------------- projection


def test_project_points_barycentric_convention() -> None:
    mesh = _sphere(2)
    rng = np.random.default_rng(0)
    fid = rng.integers(0, len(mesh.faces), 300)
    b = rng.dirichlet([2.0, 2.0, 2.0], 300)
    on_surface = np.einsum("nk,nkd->nd", b, mesh.vertices[mesh.faces[fid]])
    points = on_surface + 0.01 * mesh.face_normals[fid]
    face_index, bary, closest = project_points(mesh.vertices, mesh.faces, points)
    np.testing.assert_array_equal(face_index, fid)
    np.testing.assert_allclose(bary, b, atol=1e-6)
    np.testing.assert_allclose(closest, on_surface, atol=1e-6)
    # Against trimesh's closest point for arbitrary points (distances agree).
    far = rng.normal(size=(100, 3))
    _, _, closest2 = project_points(mesh.vertices, mesh.faces, far)
    _, dist, _ = trimesh.proximity.closest_point(mesh, far)
    np.testing.assert_allclose(np.linalg.norm(far - closest2, axis=1), dist, atol=1e-6)


def test_project_points_skips_faces_of_zero_area() -> None:
    mesh = _sphere(2)
    # one more face, far out and collapsed to a segment (two corners on one point): the nearest face of
    # the points around it, but without an interior to hold barycentrics
    v = np.vstack([mesh.vertices, [[3.0, 0.0, 0.0], [3.0, 0.0, 0.0], [3.0, 1.0, 0.0]]])
    n = len(mesh.vertices)
    faces = np.vstack([mesh.faces, [[n, n + 1, n + 2]]])
    rng = np.random.default_rng(1)
    points = np.array([3.0, 0.5, 0.0]) + rng.normal(0.0, 0.05, (200, 3))
    fid, bary, closest = project_points(v, faces, points)
    assert np.isfinite(bary).all() and np.isfinite(closest).all() and (fid < len(mesh.faces)).all()
    _, dist, _ = trimesh.proximity.closest_point(mesh, points)  # the sphere's nearest points
    np.testing.assert_allclose(np.linalg.norm(points - closest, axis=1), dist, atol=1e-6)
    with pytest.raises(ValueError, match="zero area"):
        project_points(v, np.array([[n, n + 1, n + 2]]), points)


def test_points_uv_at_corners_and_centroid() -> None:
    mesh = _sphere(2)
    atlas = make_atlas(mesh.vertices, mesh.faces, 64, 2)
    fid = np.arange(len(mesh.faces))
    for k in range(3):
        bary = np.zeros((len(fid), 3))
        bary[:, k] = 1
        np.testing.assert_allclose(points_uv(atlas, fid, bary), atlas.uv[atlas.faces[:, k]])
    cen = points_uv(atlas, fid, np.full((len(fid), 3), 1 / 3))
    np.testing.assert_allclose(cen, atlas.uv[atlas.faces].mean(1), atol=1e-12)


# --------------------------------------------------------------------------- map lookup


def test_sample_map_reads_linear_function_exactly() -> None:
    h = w = 16
    i, j = torch.meshgrid(
        torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij"
    )
    u, v = (j + 0.5) / w, 1 - (i + 0.5) / h
    image = torch.stack([2 * u - 3 * v + 1, 0.5 * u + v]).float()  # (2, H, W), linear in uv at pixel centres
    gen = torch.Generator().manual_seed(0)
    uv = 0.5 / w + torch.rand(500, 2, generator=gen) * (1 - 1.0 / w)  # away from the outer half pixel
    got = sample_map(image, uv)
    expected = torch.stack([2 * uv[:, 0] - 3 * uv[:, 1] + 1, 0.5 * uv[:, 0] + uv[:, 1]], 1)
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=0)
    assert sample_map(image[None], uv).shape == (500, 2)


def test_sample_map_one_hot_pixel_at_its_centre() -> None:
    h, w = 8, 12
    image = torch.zeros(1, h, w)
    image[0, 2, 7] = 1.0
    centre = torch.tensor([[(7 + 0.5) / w, 1 - (2 + 0.5) / h]])
    assert float(sample_map(image, centre)) == pytest.approx(1.0, abs=1e-6)
    half_right = centre + torch.tensor([[0.5 / w, 0.0]])
    assert float(sample_map(image, half_right)) == pytest.approx(0.5, abs=1e-6)
    with pytest.raises(ValueError):
        sample_map(image, torch.zeros(3, 3))


# --------------------------------------------------------------------------- dense maps


def test_map_to_vertices_averages_seam_copies() -> None:
    # Two atlas copies of mesh vertex 0 at two pixel centres with different values.
    res = 4
    image = torch.zeros(1, res, res)
    image[0, 0, 0] = 2.0
    image[0, 3, 3] = 4.0
    image[0, 1, 2] = 9.0
    uv = np.array([[0.125, 0.875], [0.875, 0.125], [0.625, 0.625]])
    atlas = Atlas(vmapping=np.array([0, 0, 1]), faces=np.array([[0, 1, 2]]), uv=uv, resolution=res)
    out = map_to_vertices(image, atlas, n_vertices=3)
    torch.testing.assert_close(out[:, 0], torch.tensor([3.0, 9.0, 0.0]))


@pytest.mark.parametrize("mesh_fn,res", [(_sphere, 256), (_torus, 512)])
def test_mesh_to_map_round_trip_keeps_mesh(mesh_fn, res: int) -> None:
    mesh = mesh_fn()
    v = mesh.vertices
    atlas = make_atlas(v, mesh.faces, res, 4)
    assert pixels_per_triangle(atlas) > 15  # resolution matched to the face count
    image = torch.as_tensor(mesh_to_map(v, atlas)).permute(2, 0, 1)
    back = map_to_vertices(image, atlas, len(v)).numpy()
    assert np.abs(back - v).max() < 1e-3 * _size(v)


def test_mesh_to_map_fills_inside_and_gutter() -> None:
    mesh = _sphere(2)
    atlas = make_atlas(mesh.vertices, mesh.faces, 64, 4)
    face_id, bary = rasterize_atlas(atlas)
    inside = face_id >= 0
    for fill in ("extrapolate", "nearest"):
        img = mesh_to_map(mesh.vertices, atlas, fill=fill)
        ref = np.einsum("nk,nkd->nd", bary[inside], mesh.vertices[mesh.faces[face_id[inside]]])
        np.testing.assert_allclose(img[inside], ref, atol=1e-12)
        assert np.isfinite(img).all()
    # "nearest": a gutter pixel equals a chart pixel at the smallest distance.
    img = mesh_to_map(mesh.vertices, atlas, fill="nearest")
    iy, ix = np.nonzero(inside)
    for oy, ox in [(0, 0), (63, 63), (0, 40)]:
        d = np.hypot(iy - oy, ix - ox)
        nearest = np.flatnonzero(d == d.min())
        assert any(np.allclose(img[oy, ox], img[iy[k], ix[k]]) for k in nearest)
    with pytest.raises(ValueError, match="fill"):
        mesh_to_map(mesh.vertices, atlas, fill="zero")


def test_extrapolated_gutter_beats_nearest_at_seams() -> None:
    mesh = _torus()
    atlas = make_atlas(mesh.vertices, mesh.faces, 128, 4)
    errs = {}
    for fill in ("extrapolate", "nearest"):
        image = torch.as_tensor(mesh_to_map(mesh.vertices, atlas, fill=fill)).permute(2, 0, 1)
        errs[fill] = np.abs(map_to_vertices(image, atlas, len(mesh.vertices)).numpy() - mesh.vertices).max()
    assert errs["extrapolate"] < 0.5 * errs["nearest"]


def test_subdivide_with_atlas_structure() -> None:
    mesh = _torus()
    v, f = mesh.vertices, mesh.faces
    atlas = make_atlas(v, f, 128, 2)
    v2, f2, a2 = subdivide_with_atlas(v, f, atlas, levels=2)
    n_edges = len(mesh.edges_unique)
    assert len(f2) == 16 * len(f)
    # Closed genus-1 mesh: V' = V + E after one level, Euler characteristic stays 0.
    v1, f1, a1 = subdivide_with_atlas(v, f, atlas, levels=1)
    assert len(v1) == len(v) + n_edges
    assert len(v2) - len(trimesh.Trimesh(v2, f2, process=False).edges_unique) + len(f2) == 0
    np.testing.assert_array_equal(a2.vmapping[a2.faces], f2)
    np.testing.assert_array_equal(a1.faces[0::4, 0], atlas.faces[:, 0])  # corner a stays first
    # New atlas vertices sit at uv midpoints, and the uv layout maps to the 3D midpoints linearly.
    assert a2.uv.min() >= atlas.uv.min() - 1e-12 and a2.uv.max() <= atlas.uv.max() + 1e-12
    area = trimesh.Trimesh(v2, f2, process=False).area
    assert area == pytest.approx(mesh.area, rel=1e-9)  # midpoints lie on the flat faces


def test_map_to_subdivided_mesh_round_trip() -> None:
    mesh = _sphere(3)
    atlas = make_atlas(mesh.vertices, mesh.faces, 256, 4)
    image = torch.as_tensor(mesh_to_map(mesh.vertices, atlas)).permute(2, 0, 1)
    v_ref, f_ref, _ = subdivide_with_atlas(mesh.vertices, mesh.faces, atlas, levels=2)
    v_sub, f_sub = map_to_subdivided_mesh(image, atlas, mesh.vertices, mesh.faces, levels=2)
    np.testing.assert_array_equal(f_sub, f_ref)
    assert np.abs(v_sub - v_ref).max() < 1e-3 * _size(mesh.vertices)


def test_min_coverage_splits_the_long_charts_of_a_thin_part_and_leaves_a_sphere_alone() -> None:
    sphere = _sphere(3)
    needle = trimesh.Trimesh(sphere.vertices * [1.0, 1.0, 30.0], sphere.faces, process=False)
    plain = make_atlas(needle.vertices, needle.faces, 128, 2)
    split = make_atlas(needle.vertices, needle.faces, 128, 2, min_coverage=0.3)
    # measured: 0.090 -> 0.145 (xatlas's charts of a 30:1 ellipsoid are long strips no square packs well)
    assert coverage(plain) < 0.12 and coverage(split) > 1.4 * coverage(plain)
    assert min_chart_gap(split) >= 2 and (split.vmapping[split.faces] == needle.faces).all()
    a = make_atlas(sphere.vertices, sphere.faces, 128, 2)
    b = make_atlas(sphere.vertices, sphere.faces, 128, 2, min_coverage=0.3)
    assert coverage(a) > 0.3 and np.array_equal(a.uv, b.uv)  # covered enough: xatlas's own charts
    with pytest.raises(ValueError, match="min_coverage"):
        make_atlas(sphere.vertices, sphere.faces, 128, 2, min_coverage=1.0)
