"""Tests of dhsp_lite.texture.vertex_color: the MeshCNN vertex-color baseline."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from dhsp_lite.texture.vertex_color import fit_vertex_colors, vertex_colored_mesh


def _color(p: np.ndarray) -> np.ndarray:
    """A smooth color field on the unit sphere, within [0.15, 0.85]."""
    return 0.5 + 0.35 * np.stack([np.sin(2 * p[:, 0]), p[:, 1] * p[:, 2], np.cos(1.5 * p[:, 2] + p[:, 0])], 1)


@pytest.fixture(scope="module")
def sphere_fit() -> tuple[trimesh.Trimesh, np.ndarray, np.ndarray, np.ndarray]:
    mesh = trimesh.creation.icosphere(subdivisions=2)  # 162 vertices, 320 faces
    points, _ = trimesh.sample.sample_surface(mesh, 3000, seed=0)
    colors = _color(points)
    vc = fit_vertex_colors(mesh.vertices, mesh.faces, points, colors, steps=100, seed=0, progress=False)
    return mesh, points, colors, vc


def test_fit_reaches_smooth_field(sphere_fit) -> None:
    mesh, _, colors, vc = sphere_fit
    assert vc.shape == (len(mesh.vertices), 3) and vc.min() >= 0.0 and vc.max() <= 1.0
    err = np.abs(vc - _color(mesh.vertices))
    # Measured mean 0.014; the field's own std per channel is 0.09-0.27, a constant color scores ~0.15.
    assert err.mean() < 0.03, err.mean()
    assert np.abs(colors.mean(axis=0) - _color(mesh.vertices)).mean() > 0.1  # the bar is not trivial


def test_fit_is_deterministic_for_a_seed(sphere_fit) -> None:
    mesh, points, colors, vc = sphere_fit
    again = fit_vertex_colors(mesh.vertices, mesh.faces, points, colors, steps=100, seed=0, progress=False)
    np.testing.assert_array_equal(again, vc)
    other = fit_vertex_colors(mesh.vertices, mesh.faces, points, colors, steps=5, seed=1, progress=False)
    assert not np.array_equal(other, vc)


def test_zero_steps_give_the_mean_color() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=1)
    points, _ = trimesh.sample.sample_surface(mesh, 500, seed=0)
    colors = _color(points)
    vc = fit_vertex_colors(mesh.vertices, mesh.faces, points, colors, steps=0, progress=False)
    # The last layer starts at 1e-3 of its initial scale: the output is the mean color to ~1e-3.
    np.testing.assert_allclose(vc, np.broadcast_to(colors.mean(axis=0), vc.shape), atol=2e-3)


def test_vertex_colored_mesh_and_bad_input() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=1)
    colors = np.random.default_rng(0).random((len(mesh.vertices), 3))
    out = vertex_colored_mesh(mesh.vertices, mesh.faces, colors)
    assert out.visual.kind == "vertex" and len(out.vertices) == len(mesh.vertices)
    np.testing.assert_array_equal(out.visual.vertex_colors[:, :3], np.round(colors * 255).astype(np.uint8))
    np.testing.assert_array_equal(out.faces, mesh.faces)
    with pytest.raises(ValueError, match="shape"):
        vertex_colored_mesh(mesh.vertices, mesh.faces, colors[:-1])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        vertex_colored_mesh(mesh.vertices, mesh.faces, colors * 2)
    pts = np.zeros((4, 3))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        fit_vertex_colors(mesh.vertices, mesh.faces, pts, np.full((4, 3), 1.5), steps=1, progress=False)
    with pytest.raises(ValueError, match="shape"):
        fit_vertex_colors(mesh.vertices, mesh.faces, pts, np.zeros((3, 3)), steps=1, progress=False)
