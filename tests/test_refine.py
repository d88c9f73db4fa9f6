"""Tests of dhsp_lite.texture.refine: the mesh the texture paints, subdivided and laid onto the points."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from dhsp_lite.config import TextureConfig
from dhsp_lite.texture.refine import plane_projection, refine_mesh


def _sphere_points(n: int, seed: int = 0) -> np.ndarray:
    p = np.random.default_rng(seed).normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def test_refine_lays_the_subdivided_sphere_onto_its_points() -> None:
    """Loop subdivision of a coarse sphere shrinks it; the plane projection puts it back on the points,
    keeps it closed and multiplies the faces by four per subdivision."""
    coarse = trimesh.creation.icosphere(subdivisions=2)  # 320 faces, radius 1
    points = _sphere_points(20_000)
    loop_v, loop_f = trimesh.remesh.subdivide_loop(coarse.vertices, coarse.faces)
    v, f = refine_mesh(coarse.vertices, coarse.faces, points, subdivisions=1, k=10)
    np.testing.assert_array_equal(f, loop_f)
    assert len(f) == 4 * len(coarse.faces) and trimesh.Trimesh(v, f, process=False).is_watertight
    off_loop = np.abs(np.linalg.norm(loop_v, axis=1) - 1.0)
    off = np.abs(np.linalg.norm(v, axis=1) - 1.0)
    assert off.mean() < 0.2 * off_loop.mean(), (off.mean(), off_loop.mean())
    assert off.max() < 2e-3
    same_v, same_f = refine_mesh(coarse.vertices, coarse.faces, points, subdivisions=0)
    np.testing.assert_array_equal(same_v, coarse.vertices)
    np.testing.assert_array_equal(same_f, coarse.faces)


def test_quadric_refine_does_not_sink_into_a_curved_surface() -> None:
    """A plane through points on a sphere lies inside it, so the plane fit leaves the refined sphere a
    little small; the quadric fit (fit="quadric") puts it on the sphere. On noisy points the quadric
    pass shuts itself and the mesh comes back as it was, not subdivided (planes would put the noise back)."""
    coarse = trimesh.creation.icosphere(subdivisions=2)
    points = _sphere_points(6_000)  # sparse enough that each plane spans a curved patch
    plane_v, f = refine_mesh(coarse.vertices, coarse.faces, points, subdivisions=1, k=10, fit="plane")
    quad_v, quad_f = refine_mesh(coarse.vertices, coarse.faces, points, subdivisions=1, k=10, fit="quadric")
    np.testing.assert_array_equal(quad_f, f)
    plane_r, quad_r = np.linalg.norm(plane_v, axis=1) - 1.0, np.linalg.norm(quad_v, axis=1) - 1.0
    assert plane_r.mean() < -1e-4, plane_r.mean()  # inside
    assert np.abs(quad_r).mean() < 0.5 * np.abs(plane_r).mean(), (np.abs(quad_r).mean(), np.abs(plane_r).mean())
    fine = trimesh.creation.icosphere(subdivisions=3)  # Loop-subdivided, already within 0.3 % of the sphere
    noisy = points + np.random.default_rng(3).normal(scale=0.05, size=points.shape)
    same_v, same_f = refine_mesh(fine.vertices, fine.faces, noisy, subdivisions=1, k=10, fit="quadric")
    np.testing.assert_array_equal(same_v, fine.vertices)
    np.testing.assert_array_equal(same_f, fine.faces)
    assert len(refine_mesh(fine.vertices, fine.faces, noisy, subdivisions=1, k=10, fit="plane")[1]) == 4 * len(fine.faces)


def test_refine_rejects_an_unknown_fit() -> None:
    coarse = trimesh.creation.icosphere(subdivisions=1)
    with pytest.raises(ValueError, match="refine fit"):
        refine_mesh(coarse.vertices, coarse.faces, _sphere_points(500), fit="cubic")
    with pytest.raises(ValueError, match="refine_fit"):
        TextureConfig(refine_fit="cubic")


def test_plane_projection_moves_along_the_normal_only() -> None:
    """A vertex above a flat patch of points drops straight onto it: no sliding toward the points' centre."""
    rng = np.random.default_rng(1)
    points = np.c_[rng.random((4000, 2)) * 2 - 1, np.zeros(4000)]
    box = trimesh.creation.box(extents=(1.0, 1.0, 0.2))  # top face at z = 0.1, facing up like the patch
    v = np.asarray(box.vertices) + [0.0, 0.0, -0.05]  # top at z = 0.05 above the points
    moved, n_moved = plane_projection(v, np.asarray(box.faces), points, k=12, max_move=5.0)
    top = v[:, 2] > 0
    np.testing.assert_allclose(moved[top, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(moved[top, :2], v[top, :2], atol=1e-12)
    assert n_moved >= top.sum()


def test_plane_projection_keeps_the_two_sides_of_a_thin_wall_apart() -> None:
    """Points on both sides of a wall thinner than their spacing: each side's vertices fit the plane of
    their own side's points, not the wall's middle."""
    rng = np.random.default_rng(2)
    half = 0.002
    xy = rng.random((2000, 2))
    points = np.concatenate([np.c_[xy[:1000], np.full(1000, half)], np.c_[xy[1000:], np.full(1000, -half)]])
    slab = trimesh.creation.box(extents=(1.0, 1.0, 2 * half))
    slab = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(slab.vertices, slab.faces, 0.1), process=True)
    v = np.asarray(slab.vertices) + [0.5, 0.5, 0.0]
    v[:, 2] *= 1.5  # both sides a little off their points
    moved, _ = plane_projection(v, np.asarray(slab.faces), points, k=10, max_move=1.0)
    inner = (np.abs(v[:, 0] - 0.5) < 0.4) & (np.abs(v[:, 1] - 0.5) < 0.4)  # away from the rim
    np.testing.assert_allclose(np.abs(moved[inner, 2]), half, atol=1e-9)


def test_plane_projection_leaves_a_vertex_that_would_move_too_far() -> None:
    points = np.c_[np.random.default_rng(3).random((500, 2)), np.zeros(500)]
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    v = np.asarray(box.vertices) + [0.5, 0.5, 3.0]  # far above the points: farther than one edge
    moved, n_moved = plane_projection(v, np.asarray(box.faces), points, k=10, max_move=1.0)
    np.testing.assert_array_equal(moved, v)
    assert n_moved == 0


def test_refine_and_its_settings_refuse_bad_input() -> None:
    box = trimesh.creation.box()
    pts = np.random.default_rng(0).random((50, 3))
    with pytest.raises(ValueError, match="subdivisions"):
        refine_mesh(box.vertices, box.faces, pts, subdivisions=-1)
    with pytest.raises(ValueError, match="k must be"):
        plane_projection(box.vertices, box.faces, pts, k=2)
    with pytest.raises(ValueError, match="at least 3"):
        plane_projection(box.vertices, box.faces, pts[:2])
    with pytest.raises(ValueError, match="max_move"):
        plane_projection(box.vertices, box.faces, pts, max_move=0.0)
    with pytest.raises(ValueError, match="subdivide"):
        TextureConfig(subdivide=4)
    with pytest.raises(ValueError, match="refine_neighbors"):
        TextureConfig(refine_neighbors=2)
    assert TextureConfig().subdivide == 0  # the paper paints the final mesh as it is


def test_the_texture_stage_paints_the_refined_mesh_and_keeps_it(one_torch_thread) -> None:
    """With ``texture.subdivide = 1`` (and ci's 5,000 points enough for its 3,000 refined vertices) the run's
    mesh is the final mesh refined: four times the faces,
    still closed, textured on its own atlas, and closer to the (noise-free) points than the mesh as it was."""
    import copy

    from data_gen import make_shape, sample_colored_points
    from dhsp_lite.config import load_preset, with_changes
    from dhsp_lite.pipeline import RunSettings, reconstruct_points, stage_texture
    from dhsp_lite.prior2d.uvmap import project_points

    pc = sample_colored_points(make_shape("blob"), 5000, seed=0)
    ci = load_preset("ci")
    _, geometry = reconstruct_points(pc, RunSettings(preset=ci, device="cpu", seed=0, texture=False), progress=False)
    states = {}
    for name, preset in (("plain", ci), ("refined", with_changes(ci, {"texture.subdivide": 1, "texture.refine_min_points": 1.0}))):
        states[name] = copy.deepcopy(geometry)
        record = stage_texture(states[name], 0, RunSettings(preset=preset, device="cpu", seed=0), progress=False)
        assert record["faces"] == len(states[name].faces) and record["refined"] == (name == "refined")
    plain, refined = states["plain"], states["refined"]
    np.testing.assert_array_equal(plain.faces, geometry.faces)  # subdivide = 0: the mesh as it is
    assert len(refined.faces) == 4 * len(plain.faces)
    assert trimesh.Trimesh(refined.vertices, refined.faces, process=False).is_watertight
    assert refined.texture.shape == (ci.texture.resolution, ci.texture.resolution, 3)
    assert len(refined.atlas_faces) == len(refined.faces)
    gap = {name: np.linalg.norm(project_points(s.vertices, s.faces, s.points)[2] - s.points, axis=1).mean()
           for name, s in states.items()}
    assert gap["refined"] < 0.8 * gap["plain"], gap


def test_the_mesh_is_refined_only_where_its_atlas_has_texels_for_the_points() -> None:
    """painted_mesh_and_atlas: the refined mesh gets an atlas of its own; where the mesh's atlas holds
    fewer chart texels per point than asked, the mesh and its atlas stay as they are."""
    from dhsp_lite.prior2d.atlas import make_atlas
    from dhsp_lite.texture.bake import texel_density
    from dhsp_lite.texture.refine import painted_mesh_and_atlas

    coarse = trimesh.creation.icosphere(subdivisions=2)
    points = _sphere_points(5000)
    density = texel_density(make_atlas(coarse.vertices, coarse.faces, 128, 2), len(points))["texels_per_point"]
    def cfg(subdivide: int = 1, texels: float = 0.0, per_vertex: float = 0.0) -> TextureConfig:
        return TextureConfig(resolution=128, padding=2, subdivide=subdivide, refine_min_texels=texels,
                             refine_min_points=per_vertex)

    v, f, atlas, refined = painted_mesh_and_atlas(coarse.vertices, coarse.faces, points, cfg(texels=0.5 * density))
    assert refined and len(f) == 4 * len(coarse.faces)
    np.testing.assert_array_equal(atlas.vmapping[atlas.faces], f)
    same_v, same_f, same_atlas, refined = painted_mesh_and_atlas(coarse.vertices, coarse.faces, points,
                                                                 cfg(texels=2.0 * density))
    assert not refined
    np.testing.assert_array_equal(same_f, coarse.faces)
    np.testing.assert_array_equal(same_v, coarse.vertices)
    np.testing.assert_array_equal(same_atlas.vmapping[same_atlas.faces], coarse.faces)
    assert not painted_mesh_and_atlas(coarse.vertices, coarse.faces, points, cfg(subdivide=0))[3]  # never
    # 162 vertices, 642 once subdivided: 5,000 points are 7.8 per refined vertex
    assert painted_mesh_and_atlas(coarse.vertices, coarse.faces, points, cfg(per_vertex=7.7))[3]
    assert not painted_mesh_and_atlas(coarse.vertices, coarse.faces, points, cfg(per_vertex=7.9))[3]
    with pytest.raises(ValueError, match="refine_min_points"):
        TextureConfig(refine_min_points=-1.0)
    with pytest.raises(ValueError, match="refine_min_texels"):
        TextureConfig(refine_min_texels=-1.0)


def test_painted_mesh_is_not_refined_where_the_quadric_fit_shuts() -> None:
    """With refine_fit="quadric", clean points refine the mesh and noisy ones leave it (and its atlas) as it is."""
    from dhsp_lite.texture.refine import painted_mesh_and_atlas

    fine = trimesh.creation.icosphere(subdivisions=3)
    points = _sphere_points(12_000)
    cfg = TextureConfig(resolution=128, padding=2, subdivide=1, refine_fit="quadric", refine_min_texels=0.0,
                        refine_min_points=0.0)
    _, f, _, refined = painted_mesh_and_atlas(fine.vertices, fine.faces, points, cfg)
    assert refined and len(f) == 4 * len(fine.faces)
    noisy = points + np.random.default_rng(3).normal(scale=0.05, size=points.shape)
    v, f, atlas, refined = painted_mesh_and_atlas(fine.vertices, fine.faces, noisy, cfg)
    assert not refined
    np.testing.assert_array_equal(v, fine.vertices)
    np.testing.assert_array_equal(atlas.vmapping[atlas.faces], fine.faces)
