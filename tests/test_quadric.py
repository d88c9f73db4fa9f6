"""The final quadric projection: it pulls a clean cloud's mesh onto the points, keeps thin walls apart,
and shuts itself on noise and on sparse clouds."""

import numpy as np
import pytest
import trimesh

from dhsp_lite.denoise import final_denoise
from dhsp_lite.quadric import choose_neighbours, quadric_heights, quadric_pass, quadric_projection


def _sphere_points(n: int, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    return p + noise * rng.normal(size=p.shape)


def test_quadric_heights_recovers_a_paraboloid():
    rng = np.random.default_rng(1)
    uv = rng.uniform(-1, 1, size=(1, 40, 2))
    h = 0.3 + 0.5 * uv[..., 0] ** 2 - 0.2 * uv[..., 0] * uv[..., 1] + 0.1 * uv[..., 1]
    pts = np.concatenate([uv, h[..., None]], axis=2)
    c0, ok = quadric_heights(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), pts, np.ones((1, 40)))
    assert ok[0]
    assert c0[0] == pytest.approx(0.3, abs=1e-9)
    # fewer than eight weighted points: not a fit
    few = np.zeros((1, 40))
    few[0, :7] = 1.0
    assert not quadric_heights(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), pts, few)[1][0]


def test_clean_cloud_pulls_a_shrunken_mesh_onto_the_sphere():
    mesh = trimesh.creation.icosphere(subdivisions=3)
    vertices = 0.97 * mesh.vertices  # a fit that stopped 3 % inside
    points = _sphere_points(6000)
    out, rec = quadric_pass(vertices, mesh.faces, points)
    assert rec["quadric"] and rec["quadric_ratio"] < 0.5 and rec["quadric_k"] in (12, 16, 24, 32, 48, 64)
    before = np.abs(np.linalg.norm(vertices, axis=1) - 1).mean()
    after = np.abs(np.linalg.norm(out, axis=1) - 1).mean()
    assert before == pytest.approx(0.03, rel=1e-6)
    assert after < 0.002
    np.testing.assert_array_equal(out, quadric_pass(vertices, mesh.faces, points)[0])  # deterministic


def test_noisy_cloud_shuts_the_pass():
    mesh = trimesh.creation.icosphere(subdivisions=3)
    points = _sphere_points(6000, noise=0.02)
    out, rec = quadric_pass(mesh.vertices, mesh.faces, points)
    assert not rec["quadric"] and rec["quadric_k"] is None
    assert rec["quadric_ratio"] > 1.0
    assert out is not None and np.array_equal(out, mesh.vertices)
    choice = choose_neighbours(mesh.vertices, mesh.faces, points)
    assert choice.neighbours is None and min(choice.errors.values()) > choice.mesh_error


def test_sparse_cloud_is_left_alone():
    mesh = trimesh.creation.icosphere(subdivisions=3)  # 642 vertices
    points = _sphere_points(1000)  # 1.6 points per vertex
    out, rec = quadric_pass(0.97 * mesh.vertices, mesh.faces, points)
    assert rec == {"quadric": False, "quadric_k": None}
    np.testing.assert_array_equal(out, 0.97 * mesh.vertices)


def test_thin_plate_keeps_its_two_sides():
    thickness = 0.02
    plate = trimesh.creation.box(extents=(1.0, 1.0, thickness))
    mesh = plate.subdivide().subdivide().subdivide().subdivide()  # midpoints: the faces stay flat
    points = np.asarray(trimesh.sample.sample_surface_even(plate, 8000, seed=0)[0])
    moved = quadric_projection(mesh.vertices, mesh.faces, points, neighbours=32)
    inner = (np.abs(mesh.vertices[:, :2]) < 0.4).all(axis=1)
    top, bottom = inner & (mesh.vertices[:, 2] > 0), inner & (mesh.vertices[:, 2] < 0)
    assert top.sum() > 50 and bottom.sum() > 50
    gap = moved[top, 2].mean() - moved[bottom, 2].mean()
    assert gap == pytest.approx(thickness, rel=0.05)  # a mean over both sides would close it


def test_bad_input_is_refused():
    mesh = trimesh.creation.icosphere(subdivisions=1)
    with pytest.raises(ValueError, match="points must have shape"):
        quadric_pass(mesh.vertices, mesh.faces, np.zeros((5, 3)))
    with pytest.raises(ValueError, match="faces must be"):
        quadric_pass(mesh.vertices, np.zeros((0, 3), dtype=int), _sphere_points(100))
    with pytest.raises(ValueError, match="vertices contain NaN"):
        bad = mesh.vertices.copy()
        bad[0, 0] = np.nan
        quadric_pass(bad, mesh.faces, _sphere_points(100))
    with pytest.raises(ValueError, match="points must be finite"):
        bad = _sphere_points(100)
        bad[0, 0] = np.inf
        quadric_pass(mesh.vertices, mesh.faces, bad)
    with pytest.raises(ValueError, match="neighbours must be"):
        quadric_projection(mesh.vertices, mesh.faces, _sphere_points(100), neighbours=4)
    with pytest.raises(ValueError, match="candidates"):
        choose_neighbours(mesh.vertices, mesh.faces, _sphere_points(100), candidates=(4,))


def test_final_denoise_runs_it_after_the_knn_mean():
    mesh = trimesh.creation.icosphere(subdivisions=3)
    points = _sphere_points(6000)
    with pytest.raises(ValueError, match="needs the mesh's faces"):
        final_denoise(0.97 * mesh.vertices, points, gauge=0.72, quadric=True)
    out, rec = final_denoise(0.97 * mesh.vertices, points, gauge=0.72, knn=10, faces=mesh.faces, quadric=True)
    assert rec["knn"] and rec["quadric"] and not rec["denoised"]
    knn_only, _ = final_denoise(0.97 * mesh.vertices, points, gauge=0.72, knn=10)
    expected, _ = quadric_pass(knn_only, mesh.faces, points)
    np.testing.assert_array_equal(out, expected)
