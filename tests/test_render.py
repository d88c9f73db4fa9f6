"""Renderer: silhouette area, UV convention, colour sources, cameras and texture metrics."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
import trimesh
from PIL import Image

from dhsp_lite.evaluation.render import (
    Camera,
    bilinear_lookup,
    camera_distance,
    render_albedo,
    sphere_cameras,
    texture_metrics,
)
from dhsp_lite.shared_data import data_dir, shared_file

SPOT = shared_file("kc_spot")


def _quad(half: float = 0.5) -> trimesh.Trimesh:
    """Square [-half, half]^2 in the plane z = 0, uv (0, 0) at (-half, -half) and (1, 1) at (half, half)."""
    v = np.array([[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]])
    return trimesh.Trimesh(vertices=v, faces=[[0, 1, 2], [0, 2, 3]], process=False)


def _top_camera(distance: float = 2.0, half: float = 0.5) -> Camera:
    """Looks down -z with +y up; its field of view spans exactly [-half, half]^2 at z = 0."""
    fov = 2.0 * math.degrees(math.atan(half / distance))
    return Camera(
        position=np.array([0.0, 0.0, distance]), target=np.zeros(3), up=np.array([0.0, 1.0, 0.0]), fov_deg=fov
    )


def _textured_sphere(seed: int = 0, tex_size: int = 64) -> trimesh.Trimesh:
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    x, y, z = sphere.vertices.T / 0.5
    uv = np.stack([np.arctan2(y, x) / (2 * np.pi) + 0.5, 1.0 - np.arccos(np.clip(z, -1, 1)) / np.pi], axis=1)
    tex = (np.random.default_rng(seed).random((tex_size, tex_size, 3)) * 255).astype(np.uint8)
    sphere.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(tex))
    return sphere


def test_sphere_silhouette_area():
    # a sphere of radius r seen from distance d subtends a cone of half-angle asin(r / d); centred on
    # the axis its image is a disc of radius f tan(asin(r / d)), f = (size / 2) / tan(fov / 2) pixels
    r, d, fov, size = 0.5, 2.0, 40.0, 256
    cams = sphere_cameras(3, distance=d, fov_deg=fov)
    _, masks = render_albedo(trimesh.creation.icosphere(subdivisions=5, radius=r), cams, size)
    f = (size / 2) / math.tan(math.radians(fov / 2))
    expected = math.pi * (f * math.tan(math.asin(r / d))) ** 2  # 25903 px
    for m in masks:
        assert m.sum() == pytest.approx(expected, rel=0.02)


def test_quad_renders_its_texture_pixel_for_pixel():
    # pixel (i, j) sees u = (j + 0.5) / W, v = 1 - (i + 0.5) / H: the centre of texel (i, j)
    rng = np.random.default_rng(0)
    tex = (rng.random((32, 32, 3)) * 255).astype(np.uint8)
    quad = _quad()
    quad.visual = trimesh.visual.TextureVisuals(
        uv=[[0, 0], [1, 0], [1, 1], [0, 1]], image=Image.fromarray(tex)
    )
    img, mask = render_albedo(quad, [_top_camera()], size=32)
    assert mask.all()
    assert np.abs(img[0] - tex / 255.0).max() < 1e-3


def test_quad_bilinear_between_texels():
    # 2x2 texture, render 4x4: pixel centres sit a quarter texel inside the texel centres or on the edge clamp
    tex = np.array([[[0, 0, 0], [200, 200, 200]], [[100, 100, 100], [40, 40, 40]]], dtype=np.uint8)
    quad = _quad()
    quad.visual = trimesh.visual.TextureVisuals(
        uv=[[0, 0], [1, 0], [1, 1], [0, 1]], image=Image.fromarray(tex)
    )
    img, _ = render_albedo(quad, [_top_camera()], size=4)
    t = tex[..., 0] / 255.0
    # pixel (1, 1): u = v' = 0.375 -> x = y = 0.25 texels from texel (0, 0)
    expect = 0.75 * 0.75 * t[0, 0] + 0.75 * 0.25 * t[0, 1] + 0.25 * 0.75 * t[1, 0] + 0.25 * 0.25 * t[1, 1]
    assert img[0, 1, 1, 0] == pytest.approx(expect, abs=1e-4)
    assert img[0, 0, 0, 0] == pytest.approx(t[0, 0], abs=1e-4)  # corner pixel: clamped to texel (0, 0)
    assert img[0, 3, 3, 0] == pytest.approx(t[1, 1], abs=1e-4)


def test_bilinear_lookup_closed_form():
    tex = np.arange(12, dtype=float).reshape(2, 2, 3)
    out = bilinear_lookup(tex, np.array([[0.25, 0.75], [0.5, 0.5], [0.75, 0.25], [1.25, 0.75]]))
    assert np.allclose(out[0], tex[0, 0])  # top-left texel centre (v = 0.75 is the upper row)
    assert np.allclose(out[1], tex.reshape(4, 3).mean(axis=0))
    assert np.allclose(out[2], tex[1, 1])
    assert np.allclose(out[3], tex[0, 0])  # u = 1.25 wraps to 0.25


def test_vertex_and_face_colors():
    quad = _quad()
    # black on the left (x = -0.5), white on the right: gray level = u = (j + 0.5) / W
    quad.visual = trimesh.visual.ColorVisuals(
        quad, vertex_colors=[[0, 0, 0, 255], [255] * 4, [255] * 4, [0, 0, 0, 255]]
    )
    img, _ = render_albedo(quad, [_top_camera()], size=16)
    assert np.allclose(img[0, :, :, 0], (np.arange(16) + 0.5) / 16, atol=1e-4)
    quad = _quad()
    quad.visual = trimesh.visual.ColorVisuals(quad, face_colors=[[255, 0, 0, 255], [0, 0, 255, 255]])
    img, _ = render_albedo(quad, [_top_camera()], size=16)
    # face 0 = (v0, v1, v2) is the lower-right half (below the diagonal x = y)
    assert np.allclose(img[0, 15, 12], [1, 0, 0]) and np.allclose(img[0, 2, 3], [0, 0, 1])
    plain = _quad()
    img, mask = render_albedo(plain, [_top_camera(half=1.0)], size=16, background=0.25)
    assert np.allclose(img[0][mask[0]], 0.5) and np.allclose(img[0][~mask[0]], 0.25)
    assert mask[0].sum() == 64  # the quad covers the middle half of each axis


def test_sphere_cameras():
    cams = sphere_cameras(16, distance=2.5, fov_deg=30.0)
    pos = np.array([c.position for c in cams])
    assert len(cams) == 16 and np.allclose(np.linalg.norm(pos, axis=1), 2.5)
    assert np.allclose(pos.mean(axis=0), 0.0, atol=0.2)  # spread around the object
    cosines = (pos @ pos.T) / 2.5**2
    np.fill_diagonal(cosines, -1)
    assert np.degrees(np.arccos(cosines.max())) > 20.0  # no two views closer than 20 degrees
    again = sphere_cameras(16, distance=2.5, fov_deg=30.0)
    assert all(np.array_equal(a.position, b.position) for a, b in zip(cams, again, strict=True))
    turned = sphere_cameras(16, distance=2.5, seed=1)
    assert not np.allclose([c.position for c in turned], pos)
    assert np.allclose(np.linalg.norm([c.position for c in turned], axis=1), 2.5)
    with pytest.raises(ValueError, match="n_views"):
        sphere_cameras(0)


def test_texture_metrics_self_and_perturbed():
    sphere = _textured_sphere()
    same = texture_metrics(sphere, sphere, size=192, n_views=3)
    assert same["psnr"] == float("inf") and same["iou"] == 1.0 and same["ssim"] == pytest.approx(1.0)
    assert same["niqe"] == pytest.approx(same["niqe_gt"])
    other = _textured_sphere(seed=1)  # same geometry, another texture
    diff = texture_metrics(other, sphere, size=192, n_views=3)
    assert diff["iou"] == 1.0 and diff["psnr"] < 15.0 and diff["ssim"] < 0.5
    shrunk = sphere.copy()
    shrunk.vertices = sphere.vertices * 0.9  # disc area ratio about 0.81
    assert texture_metrics(shrunk, sphere, size=192, n_views=3)["iou"] == pytest.approx(0.81, abs=0.03)


def test_camera_distance_keeps_a_cube_in_view():
    cube = trimesh.creation.box(extents=(1.0, 1.0, 1.0))  # bounding sphere radius sqrt(3) / 2
    assert camera_distance(trimesh.creation.icosphere(radius=0.5)) == 2.0
    d = camera_distance(cube)
    assert d == pytest.approx(1.05 * math.sqrt(3) / 2 / math.sin(math.radians(20)))
    _, masks = render_albedo(cube, sphere_cameras(8, distance=d), size=64)
    border = masks[:, 0].any() or masks[:, -1].any() or masks[:, :, 0].any() or masks[:, :, -1].any()
    assert not border
    _, masks = render_albedo(cube, sphere_cameras(8, distance=2.0), size=64)
    assert masks[:, 0].any() or masks[:, -1].any() or masks[:, :, 0].any() or masks[:, :, -1].any()


def test_fallback_without_embree(monkeypatch):
    monkeypatch.setitem(sys.modules, "trimesh.ray.ray_pyembree", None)  # import now raises ImportError
    with pytest.warns(UserWarning, match="embreex"):
        _, masks = render_albedo(_quad(), [_top_camera(half=1.0)], size=16)
    assert masks[0].sum() == 64


@pytest.mark.skipif(SPOT is None, reason=f"the shared mesh kc_spot is not in {data_dir()} (set $DHSP_DATA)")
def test_spot_self_render():
    from dhsp_lite.io import read_mesh

    spot = read_mesh(SPOT)
    out = texture_metrics(spot, spot, size=192, n_views=2)
    assert out["psnr"] == float("inf") and out["iou"] == 1.0
