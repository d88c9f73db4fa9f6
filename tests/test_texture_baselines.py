"""Tests of the texture baselines and measures: surface colour error, nearest-point colours, the bake."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.spatial import cKDTree

from dhsp_lite.evaluation.render import color_error, sample_surface_points, surface_colors
from dhsp_lite.prior2d.atlas import make_atlas, rasterize_atlas
from dhsp_lite.texture.bake import bake_at, bake_texture, texel_density
from dhsp_lite.texture.vertex_color import nearest_point_colors, vertex_colored_mesh


def _square(n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """The unit square [0, 1]^2 at z = 0 as an n x n grid of quads (2 n^2 triangles)."""
    xs = np.linspace(0.0, 1.0, n + 1)
    xx, yy = np.meshgrid(xs, xs, indexing="ij")
    v = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return v, f


def test_color_error_closed_form() -> None:
    v, f = _square()
    # GT: gray level = x, exact under linear interpolation (vertices at x = k/8, stored as 8 bits).
    gray = np.repeat(v[:, :1], 3, axis=1)
    gt = vertex_colored_mesh(v, f, gray)
    # A constant 0.5 gray: E|x - 0.5| = 1/4 and sqrt(E (x - 0.5)^2) = sqrt(1/12) for x uniform in [0, 1].
    flat = vertex_colored_mesh(v, f, np.full_like(gray, 128 / 255))
    err = color_error(flat, gt, n_samples=50_000, seed=0)
    assert err["mae"] == pytest.approx(0.25, abs=0.004)
    assert err["rmse"] == pytest.approx(math.sqrt(1 / 12), abs=0.004)
    # The same colours 0.1 above the GT plane read the GT straight below: only the 8-bit rounding remains.
    lifted = vertex_colored_mesh(v + [0.0, 0.0, 0.1], f, gray)
    assert color_error(lifted, gt, n_samples=20_000)["mae"] < 2e-3
    # A texture mesh: uv = (x, y) over an 8-bit gradient in u, read bilinearly.
    ramp = np.tile(np.linspace(0, 255, 64).round().astype(np.uint8), (64, 1))
    tex = trimesh.Trimesh(
        v, f, visual=trimesh.visual.TextureVisuals(uv=v[:, :2], image=Image.fromarray(ramp).convert("RGB")),
        process=False,
    )
    # Texel centres run from u = 0.5/64 to 1 - 0.5/64 and clamp beyond: compare with x where it is linear.
    pts, face, bary = sample_surface_points(tex, 5000, seed=1)
    got = surface_colors(tex, face, bary)[:, 0]
    inner = (pts[:, 0] > 1 / 64) & (pts[:, 0] < 1 - 1 / 64)
    np.testing.assert_allclose(got[inner], (pts[inner, 0] * 64 - 0.5) / 63, atol=3e-3)
    assert color_error(tex, tex, n_samples=5000)["mae"] < 1e-9


def test_sample_surface_points_uniform_and_checked() -> None:
    v, f = _square(4)
    mesh = trimesh.Trimesh(v, f, process=False)
    pts, face, bary = sample_surface_points(mesh, 40_000, seed=3)
    np.testing.assert_allclose(np.einsum("nk,nkd->nd", bary, v[f[face]]), pts, atol=1e-12)
    assert bary.min() >= 0 and np.allclose(bary.sum(1), 1)
    hist, _, _ = np.histogram2d(pts[:, 0], pts[:, 1], bins=4, range=[[0, 1], [0, 1]])
    assert hist.min() > 0.9 * 2500 and hist.max() < 1.1 * 2500  # uniform by area
    again = sample_surface_points(mesh, 100, seed=3)[0]
    np.testing.assert_array_equal(again, sample_surface_points(mesh, 100, seed=3)[0])
    with pytest.raises(ValueError, match="n must"):
        sample_surface_points(mesh, 0)
    with pytest.raises(ValueError, match="face_index"):
        surface_colors(mesh, np.array([len(f)]), np.array([[1.0, 0.0, 0.0]]))


def test_nearest_point_colors() -> None:
    rng = np.random.default_rng(0)
    points = rng.random((500, 3))
    colors = rng.random((500, 3))
    vertices = rng.random((200, 3))
    got = nearest_point_colors(vertices, points, colors)
    brute = np.argmin(((vertices[:, None] - points[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_array_equal(got, colors[brute])
    np.testing.assert_array_equal(nearest_point_colors(points[:7], points, colors), colors[:7])
    with pytest.raises(ValueError, match="colors must lie"):
        nearest_point_colors(vertices, points, colors + 1.0)
    with pytest.raises(ValueError, match="shape"):
        nearest_point_colors(vertices, points, colors[:10])


def test_bake_nearest_point_and_density() -> None:
    v, f = _square(6)
    atlas = make_atlas(v, f, 64, 2)
    rng = np.random.default_rng(1)
    points = np.concatenate([rng.random((300, 2)), np.zeros((300, 1))], axis=1)
    colors = rng.random((300, 3))
    baked = bake_texture(v, f, atlas, points, colors, neighbors=1, bandwidth=0.0)
    face_id, bary = rasterize_atlas(atlas)
    assert np.array_equal(baked.mask, face_id >= 0)
    texel_pos = np.einsum("nk,nkd->nd", bary[baked.mask], v[f[face_id[baked.mask]]])
    _, near = cKDTree(points).query(texel_pos)
    np.testing.assert_allclose(baked.image[baked.mask], colors[near])
    assert not baked.image[~baked.mask].any()
    assert baked.spacing == pytest.approx(math.sqrt(1.0 / 300))
    # Gaussian weights: every texel is a convex mix of its neighbours' colours.
    smooth = bake_texture(v, f, atlas, points, colors, neighbors=8, bandwidth=1.0).image[baked.mask]
    assert smooth.min() >= colors.min() - 1e-12 and smooth.max() <= colors.max() + 1e-12
    assert smooth.std() < baked.image[baked.mask].std()
    dens = texel_density(atlas, 300)
    assert dens["chart_texels"] == baked.mask.sum()
    assert dens["texels_per_point"] == pytest.approx(baked.mask.sum() / 300)
    assert dens["texels_per_face"] == pytest.approx(baked.mask.sum() / len(f))
    with pytest.raises(ValueError, match="neighbors"):
        bake_texture(v, f, atlas, points, colors, neighbors=0)
    with pytest.raises(ValueError, match="bandwidth"):
        bake_texture(v, f, atlas, points, colors, bandwidth=-1.0)


def test_bake_at_gives_the_bakes_colour_at_any_surface_point() -> None:
    """bake_at at the texel centres is the bake's image there, for every estimator and width choice;
    between texels it is the estimator's own value, not the image's."""
    v, f = _square(6)
    atlas = make_atlas(v, f, 48, 2)
    rng = np.random.default_rng(3)
    points = np.concatenate([rng.random((400, 2)), np.zeros((400, 1))], axis=1)
    colors = np.clip(np.c_[points[:, 0], points[:, 1], rng.random(400)], 0.0, 1.0)
    face_id, bary = rasterize_atlas(atlas)
    mask = face_id >= 0
    centres = np.einsum("nk,nkd->nd", bary[mask], v[f[face_id[mask]]])
    for kw in ({"neighbors": 1, "bandwidth": 0.0}, {"neighbors": 16, "bandwidth": None, "order": 1},
               {"neighbors": 8, "bandwidth": 0.75, "order": 0}):
        baked = bake_texture(v, f, atlas, points, colors, **kw)
        at, width = bake_at(v, f, centres, face_id[mask], points, colors, **kw)
        np.testing.assert_array_equal(at, baked.image[mask])
        assert width == baked.bandwidth
    places = np.c_[rng.random((50, 2)), np.zeros(50)]
    near, _ = bake_at(v, f, places, np.zeros(50, dtype=np.int64), points, colors, neighbors=1, bandwidth=0.0)
    np.testing.assert_array_equal(near, colors[cKDTree(points).query(places)[1]])  # the nearest point's colour
    with pytest.raises(ValueError, match="place_faces"):
        bake_at(v, f, places, np.zeros(49, dtype=np.int64), points, colors)
    with pytest.raises(ValueError, match="index"):
        bake_at(v, f, places, np.full(50, len(f)), points, colors)


def test_bake_keeps_the_two_sides_of_a_thin_wall_apart() -> None:
    v, f = _square(6)
    top = v + [0.0, 0.0, 0.002]
    bottom = v - [0.0, 0.0, 0.002]
    verts = np.concatenate([top, bottom])
    faces = np.concatenate([f, f[:, ::-1] + len(v)])  # the bottom faces down
    atlas = make_atlas(verts, faces, 128, 2)
    rng = np.random.default_rng(2)
    xy = rng.random((2000, 2))
    points = np.concatenate([np.c_[xy[:1000], np.full(1000, 0.002)], np.c_[xy[1000:], np.full(1000, -0.002)]])
    colors = np.zeros((2000, 3))
    colors[:1000, 0] = 1.0  # red on top, blue below; the wall (0.004) is thinner than the spacing (0.03)
    colors[1000:, 2] = 1.0
    baked = bake_texture(verts, faces, atlas, points, colors, neighbors=8, bandwidth=1.0)
    face_id, _ = rasterize_atlas(atlas)
    on_top = face_id[baked.mask] < len(f)
    img = baked.image[baked.mask]
    np.testing.assert_allclose(img[on_top], [[1.0, 0.0, 0.0]] * on_top.sum(), atol=1e-12)
    np.testing.assert_allclose(img[~on_top], [[0.0, 0.0, 1.0]] * (~on_top).sum(), atol=1e-12)


def test_choose_bandwidth_narrow_for_sharp_clean_colours_wide_for_noise() -> None:
    from dhsp_lite.texture.bake import BANDWIDTHS, choose_bandwidth

    rng = np.random.default_rng(4)
    points = np.concatenate([rng.random((3000, 2)), np.zeros((3000, 1))], axis=1)
    spacing = math.sqrt(1.0 / 3000)
    step = np.repeat((points[:, :1] > 0.5).astype(float), 3, axis=1)  # a sharp edge, no noise
    bw, errors = choose_bandwidth(points, step, spacing)
    assert bw == min(BANDWIDTHS) and set(errors) == set(BANDWIDTHS)
    noisy = np.clip(0.5 + 0.1 * rng.standard_normal((3000, 3)), 0, 1)  # a flat colour with noise
    bw, errors = choose_bandwidth(points, noisy, spacing)
    assert bw == max(BANDWIDTHS)
    assert errors[max(BANDWIDTHS)] < errors[min(BANDWIDTHS)]
    with pytest.raises(ValueError, match=r"needs >= 2 points \(got 1\)"):
        choose_bandwidth(points[:1], step[:1], spacing)
    with pytest.raises(ValueError, match=r"a spacing > 0 \(got 0.0\)"):
        choose_bandwidth(points, step, 0.0)


def test_local_linear_bake_follows_a_colour_ramp_the_mean_blurs() -> None:
    """order=1 is exact on a linear ramp up to its small ridge bias; the weighted mean is not, at the same width."""
    v, f = _square(6)
    atlas = make_atlas(v, f, 96, 2)
    rng = np.random.default_rng(5)
    points = np.concatenate([rng.random((1500, 2)), np.zeros((1500, 1))], axis=1)
    ramp = np.stack([points[:, 0], 1.0 - points[:, 1], 0.5 * points[:, 0] + 0.25], axis=1)  # linear in x, y
    face_id, bary = rasterize_atlas(atlas)
    inside = face_id >= 0
    pos = np.einsum("nk,nkd->nd", bary[inside], v[f[face_id[inside]]])
    truth = np.stack([pos[:, 0], 1.0 - pos[:, 1], 0.5 * pos[:, 0] + 0.25], axis=1)
    mean = bake_texture(v, f, atlas, points, ramp, neighbors=16, bandwidth=1.0, order=0)
    plane = bake_texture(v, f, atlas, points, ramp, neighbors=16, bandwidth=1.0, order=1)
    assert np.array_equal(plane.mask, inside)
    err_mean = np.abs(mean.image[inside] - truth)
    err_plane = np.abs(plane.image[inside] - truth)
    # the mean is biased wherever its neighbours are lopsided (the square's borders above all)
    assert err_plane.mean() < 0.3 * err_mean.mean(), (err_plane.mean(), err_mean.mean())
    assert err_plane.max() < 0.5 * err_mean.max()
    assert plane.image.min() >= 0.0 and plane.image.max() <= 1.0
    # no width at all: both are the nearest point's colour
    near0 = bake_texture(v, f, atlas, points, ramp, neighbors=16, bandwidth=0.0, order=0)
    near1 = bake_texture(v, f, atlas, points, ramp, neighbors=16, bandwidth=0.0, order=1)
    np.testing.assert_array_equal(near0.image, near1.image)
    with pytest.raises(ValueError, match="order must be 0"):
        bake_texture(v, f, atlas, points, ramp, order=2)


def test_local_linear_predicts_smooth_colours_and_ramps_colour_steps() -> None:
    """Leave-one-out: the plane predicts a smooth field far better, and a step with a smaller squared error."""
    from dhsp_lite.texture.bake import leave_one_out_errors

    rng = np.random.default_rng(6)
    points = np.concatenate([rng.random((3000, 2)), np.zeros((3000, 1))], axis=1)
    spacing = math.sqrt(1.0 / 3000)
    normals = np.tile([0.0, 0.0, 1.0], (3000, 1))
    smooth = np.repeat(0.5 + 0.4 * np.sin(6.0 * points[:, :1]), 3, axis=1)  # a smooth colour field
    loo0 = leave_one_out_errors(points, smooth, spacing, 16, (0.5, 1.0))
    loo1 = leave_one_out_errors(points, smooth, spacing, 16, (0.5, 1.0), order=1, normals=normals)
    for bw in (0.5, 1.0):  # (absolute, squared) errors; measured ratios 0.46 / 0.26 at 0.5, 0.30 / 0.07 at 1.0
        assert loo1[bw][0] < 0.6 * loo0[bw][0] and loo1[bw][1] < 0.4 * loo0[bw][1], (bw, loo0[bw], loo1[bw])
    step = np.repeat((points[:, :1] > 0.5).astype(float), 3, axis=1)
    loo0 = leave_one_out_errors(points, step, spacing, 16, (0.25, 0.35))
    loo1 = leave_one_out_errors(points, step, spacing, 16, (0.25, 0.35), order=1, normals=normals)
    for bw in (0.25, 0.35):  # the narrow widths a clean edge picks: ratios 1.01-1.03 absolute, 0.86 squared
        assert loo1[bw][0] < 1.05 * loo0[bw][0] and loo1[bw][1] < 0.9 * loo0[bw][1], (bw, loo0[bw], loo1[bw])
    with pytest.raises(ValueError, match=r"order=1 needs \(N, 3\) normals"):
        leave_one_out_errors(points, smooth, spacing, order=1)
    with pytest.raises(ValueError, match="order must be 0"):
        leave_one_out_errors(points, smooth, spacing, order=3)
