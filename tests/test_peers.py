"""Peers (pymeshlab screened Poisson, MC-APSS, MC-RIMLS) and smoothing baselines on a unit sphere.

Scored with ``geometry_metrics`` at 100k samples: against an exact sampling of itself a sphere of
diameter 1 scores F@1 % = 100 (1 - e^-10) = 99.995, so the thresholds below measure the methods.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from dhsp_lite.evaluation.metrics import geometry_metrics, sample_with_normals
from dhsp_lite.evaluation.peers import (
    POISSON_SETTINGS,
    estimate_normals,
    mc_apss,
    mc_rimls,
    screened_poisson,
    trim_low_density,
)
from dhsp_lite.evaluation.smoothing import (
    hc_laplacian,
    knn_mean,
    projection_mean,
    radius_mean,
    taubin,
)
from dhsp_lite.io import PointCloud

SPHERE = trimesh.creation.icosphere(subdivisions=5, radius=0.5)


def _cloud(n: int = 5000, noise: float = 0.0, seed: int = 1) -> PointCloud:
    pts, _ = sample_with_normals(SPHERE, n, seed)
    pts = pts + np.random.default_rng(seed).normal(0.0, noise, pts.shape)
    colors = 0.5 + 0.5 * pts / np.linalg.norm(pts, axis=1, keepdims=True)  # smooth: a colour per direction
    return PointCloud(pts, colors)


def _f1(mesh: trimesh.Trimesh) -> float:
    return geometry_metrics(mesh, SPHERE, n_samples=100_000, emd_samples=0)["f1"]


def _boundary_edge_share(mesh: trimesh.Trimesh) -> float:
    _, counts = np.unique(np.sort(mesh.edges, axis=1), axis=0, return_counts=True)
    return float(np.mean(counts == 1))


@pytest.fixture(scope="module")
def poisson():
    pc = _cloud()
    return pc, screened_poisson(pc, k_normals=10, depth=6)


def test_normals_point_outward():
    pc = _cloud()
    n = estimate_normals(pc, k=10)
    radial = pc.points / np.linalg.norm(pc.points, axis=1, keepdims=True)
    assert np.mean(np.sum(n * radial, axis=1) > 0.9) > 0.99


def test_poisson_clean_sphere_fits_and_carries_colors(poisson):
    pc, mesh = poisson
    assert mesh.is_watertight
    assert _f1(mesh) > 95.0
    assert mesh.visual.kind == "vertex"
    vc = mesh.visual.vertex_colors[:, :3] / 255.0
    _, idx = cKDTree(pc.points).query(mesh.vertices)
    assert np.abs(vc - pc.colors[idx]).mean() < 0.02  # colour range is 1; neighbours differ by ~0.01


def test_poisson_trim_removes_the_requested_share(poisson):
    pc, mesh = poisson
    density = np.random.default_rng(0).random(len(mesh.vertices))
    trimmed = trim_low_density(mesh, density, 0.1)
    assert 0.85 * len(mesh.vertices) < len(trimmed.vertices) < 0.91 * len(mesh.vertices)
    assert trimmed.visual.kind == "vertex" and len(trimmed.visual.vertex_colors) == len(trimmed.vertices)
    assert len(trim_low_density(mesh, density, 0.0).vertices) == len(mesh.vertices)
    with pytest.raises(ValueError, match="trim fraction"):
        trim_low_density(mesh, density, 1.0)


def test_poisson_trim_uses_density_on_sparse_input():
    # the Poisson surface overshoots where points are missing (a cap cut off): trimming removes that part first
    pc = _cloud()
    keep = pc.points[:, 2] < 0.3
    pc = pc.subset(keep)
    full = screened_poisson(pc, depth=6)
    trimmed = screened_poisson(pc, depth=6, trim_fraction=0.1)
    cap = lambda m: np.mean(m.vertices[:, 2] > 0.3)  # noqa: E731
    assert cap(trimmed) < 0.5 * cap(full)


def test_poisson_settings_are_sane():
    assert (10, 0.0) in POISSON_SETTINGS
    assert any(k >= 60 and trim > 0 for k, trim in POISSON_SETTINGS)
    assert all(k >= 3 and 0.0 <= t < 1.0 for k, t in POISSON_SETTINGS)


@pytest.mark.parametrize("method", [mc_apss, mc_rimls])
def test_mls_marching_cubes(method):
    pc = _cloud()
    mesh = method(pc, resolution=64)
    assert _boundary_edge_share(mesh) < 0.01  # closed up to a few marching-cubes cracks
    assert _f1(mesh) > 90.0
    assert mesh.visual.kind == "vertex"


def test_finite_mesh_drops_nan_vertices_and_their_faces():
    from dhsp_lite.evaluation.peers import _finite_mesh

    sphere = trimesh.creation.icosphere(subdivisions=2)
    v = sphere.vertices.copy()
    v[[3, 7]] = np.nan
    pc = PointCloud(sphere.vertices, np.tile([0.2, 0.4, 0.6], (len(sphere.vertices), 1)))
    out = _finite_mesh(v, sphere.faces, pc, "test")
    assert np.isfinite(out.vertices).all()
    n_bad_faces = np.isin(sphere.faces, [3, 7]).any(axis=1).sum()
    assert len(out.faces) == len(sphere.faces) - n_bad_faces
    assert len(out.vertices) == len(sphere.vertices) - 2
    assert out.visual.kind == "vertex"
    np.testing.assert_allclose(out.visual.vertex_colors[:, :3] / 255.0, np.tile([0.2, 0.4, 0.6], (len(out.vertices), 1)), atol=0.003)


# ----------------------------------------------------------------------------- smoothing


def _noisy_sphere(sigma: float = 0.01, seed: int = 0) -> trimesh.Trimesh:
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    mesh.vertices = mesh.vertices + np.random.default_rng(seed).normal(0.0, sigma, mesh.vertices.shape)
    return mesh


def _radial_error(mesh: trimesh.Trimesh) -> float:
    return float(np.abs(np.linalg.norm(mesh.vertices, axis=1) - 1.0).mean())


@pytest.mark.parametrize(
    "smooth",
    [
        lambda m: hc_laplacian(m, 1),
        lambda m: taubin(m, 10),
        lambda m: knn_mean(m, _cloud_on_unit_sphere(), k=30),
        lambda m: radius_mean(m, _cloud_on_unit_sphere(), edges=1.0),
    ],
    ids=["hc_laplacian", "taubin", "knn_mean", "radius_mean"],
)
def test_smoothing_reduces_noise_and_keeps_input(smooth):
    noisy = _noisy_sphere()
    before = noisy.vertices.copy()
    out = smooth(noisy)
    assert np.array_equal(noisy.vertices, before)  # input untouched
    assert len(out.vertices) == len(noisy.vertices) and np.array_equal(out.faces, noisy.faces)
    assert _radial_error(out) < 0.75 * _radial_error(noisy)  # noisy: 0.8 sigma = 0.008


def _cloud_on_unit_sphere(n: int = 20_000, sigma: float = 0.01) -> np.ndarray:
    pts, _ = sample_with_normals(trimesh.creation.icosphere(subdivisions=4), n, 2)
    return pts + np.random.default_rng(2).normal(0.0, sigma, pts.shape)


def test_smoothing_input_checks():
    mesh = _noisy_sphere()
    with pytest.raises(ValueError, match="iterations"):
        taubin(mesh, -1)
    with pytest.raises(ValueError, match="mu < 0"):
        taubin(mesh, 2, mu=0.5)
    with pytest.raises(ValueError, match="k must"):
        knn_mean(mesh, np.zeros((5, 3)), k=10)
    with pytest.raises(ValueError, match="edges > 0"):
        radius_mean(mesh, np.zeros((5, 3)), edges=0.0)
    with pytest.raises(ValueError, match="rings"):
        projection_mean(mesh, np.zeros((5, 3)), rings=0)
    with pytest.raises(ValueError, match="points must"):
        projection_mean(mesh, np.zeros((5, 2)))


def test_projection_mean_undoes_a_shrink_and_keeps_its_input():
    # a smooth sphere 3 % too small moves back onto the noisy cloud of the unit sphere
    small = trimesh.creation.icosphere(subdivisions=4, radius=0.97)
    before = small.vertices.copy()
    out = projection_mean(small, _cloud_on_unit_sphere(), rings=2, iterations=2)
    assert np.array_equal(small.vertices, before) and np.array_equal(out.faces, small.faces)
    assert _radial_error(small) > 0.029
    assert _radial_error(out) < 0.002


def test_projection_mean_keeps_a_thin_wall_that_the_knn_mean_collapses():
    # a closed box 1 x 1 x 0.02 sampled on its surface: the 30 nearest points of a vertex on one face
    # reach the opposite face, the points that project near it do not
    box = trimesh.creation.box(extents=(1.0, 1.0, 0.02)).subdivide().subdivide().subdivide().subdivide()
    pts, _ = sample_with_normals(box, 20_000, 3)
    top = box.vertices[:, 2] > 0.0099
    knn = knn_mean(box, pts, k=30)
    proj = projection_mean(box, pts, rings=2)
    assert np.abs(knn.vertices[top, 2]).mean() < 0.008  # pulled toward the middle plane
    assert np.abs(proj.vertices[top, 2] - 0.01).max() < 0.001  # stays on its face


def test_radius_mean_leaves_vertices_with_an_empty_ball_and_damps_sparse_ones():
    mesh = _noisy_sphere()
    far = np.full((3, 3), 10.0)  # no point near any vertex
    assert np.array_equal(radius_mean(mesh, far).vertices, mesh.vertices)
    one = mesh.vertices[:1] + 0.001  # one point beside vertex 0: it moves 1 / (1 + prior) of the way
    moved = radius_mean(mesh, one, edges=0.5, prior=3.0).vertices
    assert np.allclose(moved[0], mesh.vertices[0] + 0.25 * 0.001)
    radius = 0.5 * mesh.edges_unique_length.mean()
    outside = np.linalg.norm(mesh.vertices - one[0], axis=1) > radius
    assert outside.sum() > len(mesh.vertices) - 10 and np.array_equal(moved[outside], mesh.vertices[outside])


def test_radius_mean_takes_an_absolute_ball():
    clean = _cloud_on_unit_sphere(sigma=0.0)
    mesh = _noisy_sphere()
    edge = mesh.edges_unique_length.mean()
    np.testing.assert_array_equal(radius_mean(mesh, clean, radius=2 * edge).vertices,
                                  radius_mean(mesh, clean, edges=2.0).vertices)
    with pytest.raises(ValueError, match="radius > 0"):
        radius_mean(mesh, clean, radius=-1.0)
