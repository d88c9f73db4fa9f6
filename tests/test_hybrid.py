"""Tests of dhsp_lite.prior2d.hybrid: reading the dense map back with a limit on how far a copy may jump."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import trimesh

from dhsp_lite.config import load_preset
from dhsp_lite.prior2d.atlas import make_atlas, uv_to_pixel
from dhsp_lite.prior2d.hybrid import map_to_vertices_limited, refine_2d
from dhsp_lite.prior2d.uvmap import map_to_vertices, mesh_to_map

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _sphere() -> tuple[np.ndarray, np.ndarray, float]:
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.4)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), float(mesh.edges_unique_length.mean())


def _own_map(v: np.ndarray, f: np.ndarray):
    atlas = make_atlas(v, f, 256, 4)
    image = torch.as_tensor(mesh_to_map(v, atlas), dtype=torch.float32).permute(2, 0, 1).contiguous()
    return atlas, image


def test_limited_read_drops_the_copy_that_jumps() -> None:
    v, f, edge = _sphere()
    atlas, image = _own_map(v, f)
    # the mesh's own map reads back to the mesh, with or without the limit
    for limit in (None, 1.0):
        out, kept, dropped = map_to_vertices_limited(image, atlas, v, f, limit)
        assert kept == dropped == 0
        assert np.abs(out - v).max() < 1e-3
    # corrupt the pixels under one copy of a seam vertex: the plain mean spikes, the limited read does not
    copies = np.bincount(atlas.vmapping, minlength=len(v))
    target = int(np.flatnonzero(copies >= 2)[0])
    copy = int(np.flatnonzero(atlas.vmapping == target)[0])
    x, y = np.round(uv_to_pixel(atlas.uv[copy : copy + 1], atlas.resolution)[0]).astype(int)
    bad = image.clone()
    bad[:, max(y - 1, 0) : y + 2, max(x - 1, 0) : x + 2] += 5.0
    plain = map_to_vertices(bad, atlas, len(v)).numpy()
    assert np.linalg.norm(plain[target] - v[target]) > 1.0
    out, kept, dropped = map_to_vertices_limited(bad, atlas, v, f, 1.0)
    assert dropped >= 1 and kept == 0  # the spiking copy is dropped, its vertex reads its other copies
    assert np.linalg.norm(out - v, axis=1).max() <= edge + 1e-6
    assert np.linalg.norm(out[target] - v[target]) < 1e-3
    # a vertex all of whose copies jump keeps its position and is counted
    out, kept, dropped = map_to_vertices_limited(image + 5.0, atlas, v, f, 1.0)
    assert kept == len(v) and dropped == len(atlas.vmapping) and np.array_equal(out, v)


def test_limited_read_rejects_a_bad_limit() -> None:
    v, f, _ = _sphere()
    atlas, image = _own_map(v, f)
    with pytest.raises(ValueError, match="max_move"):
        map_to_vertices_limited(image, atlas, v, f, 0.0)


def test_refine_2d_max_move_bounds_every_move() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.4)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    edge = float(mesh.edges_unique_length.mean())
    rng = np.random.default_rng(0)
    points = mesh.sample(800, seed=0) * 1.05 + 0.002 * rng.standard_normal((800, 3))
    cfg = load_preset("ci").prior2d
    free = refine_2d(v, f, points, cfg, seed=0, progress=False)
    moves = np.linalg.norm(free.vertices - v, axis=1)
    assert free.n_kept == 0 and moves.max() > 0
    limit = 0.9 * moves.max() / edge
    guarded = refine_2d(v, f, points, dataclasses.replace(cfg, max_move=limit), seed=0, progress=False)
    g_moves = np.linalg.norm(guarded.vertices - v, axis=1)
    assert g_moves.max() <= limit * edge + 1e-9
    assert not np.allclose(guarded.vertices, free.vertices)
    # a vertex with one atlas copy that moved less than the limit moves exactly as without it
    one_copy = np.bincount(guarded.atlas.vmapping, minlength=len(v)) == 1
    same = one_copy & (moves <= limit * edge)
    assert same.sum() > len(v) // 4
    np.testing.assert_allclose(guarded.vertices[same], free.vertices[same], atol=1e-6)
    assert free.n_dropped == 0 and guarded.n_dropped >= 1


def test_refine_2d_refuses_max_move_with_subdivision() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=0.4)
    with pytest.raises(ValueError, match="subdivide"):  # the config cannot even be built
        cfg = dataclasses.replace(load_preset("ci").prior2d, max_move=1.0, subdivide=1)
        refine_2d(np.asarray(mesh.vertices), np.asarray(mesh.faces), mesh.sample(100, seed=0), cfg, progress=False)
    with pytest.raises(ValueError, match="max_move"):
        dataclasses.replace(load_preset("ci").prior2d, max_move=0.0)


def test_run_hybrid_gives_the_pipelines_mesh(tiny_hybrid) -> None:
    from data_gen import make_shape, sample_colored_points
    from dhsp_lite.pipeline import RunSettings, State, prepare_input, run_hybrid, run_stages, stage_seed

    tiny = tiny_hybrid()
    pc = sample_colored_points(make_shape("blob"), 1500, seed=0)
    settings = RunSettings(preset=tiny, device="cpu", seed=4, texture=False)
    points, _, _ = prepare_input(pc, tiny.n_points, 4)
    full = run_stages(State(points=points, colors=None), settings, progress=False)
    start = run_stages(State(points=points, colors=None), settings, until=1, progress=False)
    seen = []
    v, f, records = run_hybrid(start.vertices, start.faces, points, tiny, seed=4, device="cpu", progress=False,
                               callback=lambda k, out: seen.append((k, out.after_2d is not None)))
    np.testing.assert_array_equal(f, full.faces)
    np.testing.assert_array_equal(v, full.vertices)  # the CLI's seeds: the very same mesh
    assert [r["iteration"] for r in records] == [1, 2] and seen == [(1, True), (2, True)]
    assert stage_seed(4, 2) == 4002
    v3, _, _ = run_hybrid(start.vertices, start.faces, points, tiny, seed=4, prior2d=False, device="cpu",
                          progress=False)
    assert not np.array_equal(v3, v)  # the 3D-only ablation differs only by the 2D step


def test_the_xyz_maps_atlas_packs_a_thin_part_again_below_min_coverage() -> None:
    from dhsp_lite.config import Prior2DConfig
    from dhsp_lite.prior2d.atlas import coverage
    from dhsp_lite.prior2d.hybrid import sparse_xyz_map

    sphere = trimesh.creation.icosphere(subdivisions=3)
    needle = sphere.vertices * [1.0, 1.0, 30.0]
    points, _ = trimesh.sample.sample_surface(trimesh.Trimesh(needle, sphere.faces, process=False), 2000, seed=0)
    plain, uv_plain = sparse_xyz_map(needle, sphere.faces, points, 128, 2)
    split, uv_split = sparse_xyz_map(needle, sphere.faces, points, 128, 2, min_coverage=0.3)
    assert coverage(split) > 1.4 * coverage(plain)  # measured 0.090 -> 0.145
    assert uv_split.shape == uv_plain.shape == (len(points), 2)
    with pytest.raises(ValueError, match="min_coverage"):
        Prior2DConfig(min_coverage=-0.1)


def test_heavy_average_takes_the_dips_moving_average_where_the_heavy_noise_gate_opens() -> None:
    from dhsp_lite.config import with_changes
    from dhsp_lite.denoise import noise_gauge
    from dhsp_lite.prior2d.hybrid import hybrid_iteration, xyz_dip_config

    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.4)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    clean = mesh.sample(3000, seed=0)
    noisy = clean + 0.04 * np.random.default_rng(0).standard_normal(clean.shape)
    gate = 0.4  # this small cloud's gauge: clean 0.04, noisy 0.54
    assert noise_gauge(clean) < gate <= noise_gauge(noisy)
    base = with_changes(load_preset("ci"), {"prior2d.denoise_gauge": str(gate)})
    gated = with_changes(base, {"prior2d.heavy_average": "0.9"})
    assert xyz_dip_config(gated.prior2d, noisy).dip.average == 0.9
    assert xyz_dip_config(gated.prior2d, clean) is gated.prior2d
    no_gate = with_changes(gated, {"prior2d.denoise_gauge": "none"})
    assert xyz_dip_config(no_gate.prior2d, noisy) is no_gate.prior2d  # --denoise off: never
    with pytest.raises(ValueError, match="heavy_average"):
        with_changes(base, {"prior2d.heavy_average": "1"})
    # on the noisy cloud the iteration is the one with the average always on, on the clean one the plain one
    def run(points, preset):
        return hybrid_iteration(v, f, points, preset, seed=0, progress=False)

    always = with_changes(base, {"prior2d.dip.average": "0.9"})
    heavy, heavy_ref, heavy_plain = run(noisy, gated), run(noisy, always), run(noisy, base)
    np.testing.assert_array_equal(heavy.vertices, heavy_ref.vertices)
    assert heavy.record["dip_average"] == 0.9
    assert not np.array_equal(heavy.vertices, heavy_plain.vertices)  # the average changes the result
    light, light_ref = run(clean, gated), run(clean, base)
    np.testing.assert_array_equal(light.vertices, light_ref.vertices)
    assert "dip_average" not in light.record
