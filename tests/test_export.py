"""Textured export: OBJ + MTL + PNG and GLB reload with the same colors, uvs and coordinates."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from data_gen import make_shape, sample_colored_points
from data_gen.sample import texture_colors
from dhsp_lite.config import load_preset
from dhsp_lite.evaluation.render import bilinear_lookup
from dhsp_lite.export import export_mesh, textured_mesh
from dhsp_lite.io import PointCloud, read_mesh
from dhsp_lite.pipeline import RunSettings, reconstruct_points
from dhsp_lite.prior2d.atlas import chart_mask, make_atlas
from dhsp_lite.prior2d.uvmap import points_uv, project_points
from dhsp_lite.texture.fit import fill_gutter

RES = 64


@pytest.fixture(scope="module")
def textured() -> tuple[trimesh.Trimesh, np.ndarray]:
    """An icosphere with its xatlas atlas and a random 8-bit texture (values k / 255)."""
    sphere = trimesh.creation.icosphere(subdivisions=2)
    atlas = make_atlas(sphere.vertices, sphere.faces, RES, padding=2)
    texture = np.random.default_rng(0).integers(0, 256, (RES, RES, 3)).astype(np.float64) / 255.0
    mesh = textured_mesh(sphere.vertices, sphere.faces, atlas.vmapping, atlas.faces, atlas.uv, texture)
    return mesh, texture


def _face_samples(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Three points per face (fixed barycentrics): face index (3F,), bary (3F, 3), position (3F, 3)."""
    bary = np.array([[1 / 3, 1 / 3, 1 / 3], [0.6, 0.3, 0.1], [0.1, 0.15, 0.75]])
    face_index = np.repeat(np.arange(len(mesh.faces)), len(bary))
    b = np.tile(bary, (len(mesh.faces), 1))
    pos = np.einsum("nk,nkd->nd", b, np.asarray(mesh.vertices)[mesh.faces[face_index]])
    return face_index, b, pos


@pytest.mark.parametrize("kind", ["obj", "glb"])
def test_export_reload_reproduces_texture_colors(textured, tmp_path, kind) -> None:
    mesh, texture = textured
    paths = export_mesh(mesh, tmp_path, name="m")
    assert set(paths) == {"obj", "mtl", "png", "glb"} and all(p.stat().st_size > 0 for p in paths.values())
    back = read_mesh(paths[kind])
    assert back.visual.kind == "texture"
    # The 8-bit texture image comes back exactly.
    from data_gen.sample import image_to_array, material_image

    image, factor = material_image(back.visual.material)
    np.testing.assert_array_equal(image_to_array(image), texture)
    np.testing.assert_array_equal(factor, 1.0)
    # Colors at known surface points: reloaded mesh vs the original texture at the original uvs.
    fi, bary, pos = _face_samples(mesh)
    want = bilinear_lookup(texture, np.einsum("nk,nkd->nd", bary, mesh.visual.uv[mesh.faces[fi]]))
    # Match the same points on the reloaded mesh by position (the loader may reorder vertices).
    fi2, bary2, pos2 = _face_samples(back)
    dist, idx = cKDTree(pos2).query(pos)
    assert dist.max() < 1e-6
    got = texture_colors(back, fi2[idx], bary2[idx])
    # OBJ stores uv as decimal text (~1e-8), GLB as float32: a color moves by at most 64 px/uv * 1 * du.
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    np.testing.assert_allclose(cKDTree(back.visual.uv).query(mesh.visual.uv)[0], 0.0, atol=1e-7)


def test_glb_round_trips_geometry_and_uv(textured, tmp_path) -> None:
    mesh, _ = textured
    back = read_mesh(export_mesh(mesh, tmp_path, name="m")["glb"])
    assert len(back.vertices) == len(mesh.vertices) and len(back.faces) == len(mesh.faces)
    np.testing.assert_allclose(back.vertices, mesh.vertices, rtol=0, atol=2e-7)  # float32 in the file
    np.testing.assert_array_equal(back.faces, mesh.faces)
    np.testing.assert_allclose(back.visual.uv, mesh.visual.uv, rtol=0, atol=1e-7)


def test_gutter_fill_on_a_real_atlas() -> None:
    """Every pixel within `gutter` px of a chart has its nearest chart color; bilinear reads stay on-chart."""
    torus = make_shape("torus")
    torus.merge_vertices(merge_tex=True, merge_norm=True)
    gutter, res = 3, 128
    atlas = make_atlas(torus.vertices, torus.faces, res, padding=4)
    mask = chart_mask(atlas)
    rng = np.random.default_rng(0)
    image = np.where(mask[..., None], rng.random((res, res, 3)), 0.0)
    out = fill_gutter(image, mask, gutter)
    np.testing.assert_array_equal(out[mask], image[mask])  # charts unchanged
    inside = np.argwhere(mask)
    outside = np.argwhere(~mask)
    dist, idx = cKDTree(inside).query(outside, k=8)
    near = dist[:, 0] <= gutter
    # The filled color is that of an inside pixel at the minimum distance (ties allowed).
    o = outside[near]
    cand = inside[idx[near]]  # (M, 8, 2)
    tie = np.isclose(dist[near], dist[near, :1])
    same = np.all(out[o[:, 0], o[:, 1]][:, None, :] == image[cand[..., 0], cand[..., 1]], axis=2)
    assert np.all(np.any(same & tie, axis=1))
    far = outside[~near]
    np.testing.assert_array_equal(out[far[:, 0], far[:, 1]], 0.0)
    # Why it matters: give every chart pixel one color; bilinear reads at surface points then return
    # exactly that color after the fill (the 4 neighbours of an on-chart read are within ~1.5 px),
    # while before it the black gutter bleeds in at chart borders.
    flat = np.where(mask[..., None], np.array([0.2, 0.6, 0.9]), 0.0)
    filled = fill_gutter(flat, mask, gutter)
    pts, _ = trimesh.sample.sample_surface(torus, 20000, seed=0)
    fid, bary, _ = project_points(torus.vertices, torus.faces, pts)
    uv = points_uv(atlas, fid, bary)
    before = np.abs(bilinear_lookup(flat, uv) - [0.2, 0.6, 0.9]).max(axis=1) > 1e-9
    after = np.abs(bilinear_lookup(filled, uv) - [0.2, 0.6, 0.9]).max(axis=1) > 1e-9
    assert before.mean() > 0.02  # measured ~0.1: the border reads are common
    assert after.mean() < 1e-3, after.mean()


@pytest.mark.parametrize(
    "offset, scale",
    [((1e6, -2e6, 5e5), 1e-3), ((1e6, 1e6, 1e6), 1.0), ((0.0, 0.0, 0.0), 1e-6), ((1e30, -2e30, 5e29), 1e30)],
    ids=["offset-1e6-scale-1e-3", "offset-1e6", "scale-1e-6", "offset-1e30-scale-1e30"],
)
def test_reconstruction_is_in_input_coordinates(offset, scale) -> None:
    """An input far from the origin, tiny or huge (1e30) comes back in its own coordinates (float64 all along)."""
    ci = load_preset("ci")
    preset = dataclasses.replace(
        ci,
        n_points=1500,
        prior3d=dataclasses.replace(ci.prior3d, init_faces=300, stage_faces=(300,), stage_steps=(10,)),
        prior2d=dataclasses.replace(ci.prior2d, iterations=0),
        texture=dataclasses.replace(ci.texture, dip=dataclasses.replace(ci.texture.dip, steps=3)),
    )
    cloud = sample_colored_points(make_shape("blob"), 1500, seed=0)
    offset = np.asarray(offset)
    pc = PointCloud(cloud.points * scale + offset, cloud.colors)
    mesh, state = reconstruct_points(pc, RunSettings(preset=preset, device="cpu"), progress=False)
    assert mesh.visual.kind == "texture"
    lo, hi = pc.points.min(axis=0), pc.points.max(axis=0)
    extent = float((hi - lo).max())
    # Ten steps from the convex hull: the mesh's box is the points' box up to the fit's first moves
    # (measured up to 3.3 % of the size over these cases). A result left in the normalised frame, or
    # moved back with the wrong similarity, would be off by about the offset or a factor 1 / scale.
    np.testing.assert_allclose(mesh.bounds[0], lo, rtol=0, atol=0.05 * extent)
    np.testing.assert_allclose(mesh.bounds[1], hi, rtol=0, atol=0.05 * extent)
    assert np.abs(state.vertices).max() < 1.0  # the stages ran in the normalised frame
