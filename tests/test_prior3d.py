"""Tests of sampling, losses, remeshing and the 3D-prior fit."""

from __future__ import annotations

import dataclasses

import numpy as np
import point_cloud_utils as pcu
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree

from dhsp_lite.config import load_preset, with_init
from dhsp_lite.prior3d.fit import MeshPriorModel, cosine_lr, fit_prior3d, fit_stage, split_into_parts
from dhsp_lite.prior3d.losses import chamfer_kdtree, edge_loss
from dhsp_lite.prior3d.meshnet import build_edge_topology
from dhsp_lite.prior3d.remesh import (
    alpha_wrap_mesh,
    convex_hull_mesh,
    decimate,
    drop_nested_shells,
    initial_mesh,
    is_closed_manifold,
    refine_remesh,
    watertight_remesh,
)
from dhsp_lite.prior3d.sampling import sample_surface_points

try:  # the project's metric (docs/EVALUATION.md); a local copy if it is not there
    from dhsp_lite.evaluation.metrics import fscore
except ImportError:  # pragma: no cover

    def fscore(recon_pts: np.ndarray, gt_pts: np.ndarray, tau: float = 0.01) -> float:
        p = float(np.mean(cKDTree(gt_pts).query(recon_pts)[0] < tau))
        r = float(np.mean(cKDTree(recon_pts).query(gt_pts)[0] < tau))
        return 0.0 if p + r == 0 else 100.0 * 2 * p * r / (p + r)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _peanut(n: int, seed: int) -> np.ndarray:
    """Uniform samples on the union of two overlapping spheres, box-normalised (longest side 1)."""
    rng = np.random.default_rng(seed)
    centres = np.array([[-0.3, 0.0, 0.0], [0.3, 0.0, 0.0]])
    d = rng.standard_normal((3 * n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    which = rng.integers(0, 2, 3 * n)
    p = centres[which] + 0.4 * d
    keep = np.linalg.norm(p - centres[1 - which], axis=1) >= 0.4
    return p[keep][:n] / 1.4


def _mesh_samples(vertices: np.ndarray, faces: np.ndarray, n: int = 30000) -> np.ndarray:
    return trimesh.sample.sample_surface(trimesh.Trimesh(vertices, faces, process=False), n, seed=0)[0]


def _small_cfg(**kw) -> object:
    return dataclasses.replace(load_preset("ci").prior3d, channels=16, res_blocks=1, n_samples=1000, **kw)


def test_samples_lie_on_mesh_and_gradients_reach_vertices() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=1)
    v = torch.tensor(mesh.vertices, dtype=torch.float64, requires_grad=True)
    f = torch.as_tensor(mesh.faces)
    gen = torch.Generator().manual_seed(0)
    pts, normals = sample_surface_points(v, f, 2000, gen, return_normals=True)
    dist, _, _ = pcu.closest_points_on_mesh(
        np.ascontiguousarray(pts.detach().numpy()),
        np.ascontiguousarray(mesh.vertices),
        mesh.faces.astype(np.int32),
    )
    assert dist.max() < 1e-9
    np.testing.assert_allclose(normals.norm(dim=1).detach().numpy(), 1.0, atol=1e-9)
    pts.sum().backward()
    # Barycentric weights sum to one, so d(sum of samples)/d(vertices) sums to n per axis.
    np.testing.assert_allclose(v.grad.sum(0).numpy(), [2000.0] * 3, rtol=1e-9)
    assert (v.grad.abs().sum(1) > 0).double().mean() > 0.9


def test_sampling_is_area_proportional_and_seeded() -> None:
    # Two triangles of areas 1/2 and 3/2.
    v = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -3, 0]])
    f = torch.tensor([[0, 1, 2], [0, 3, 1]])
    pts = sample_surface_points(v, f, 20000, torch.Generator().manual_seed(1))
    share_big = float((pts[:, 1] < 0).double().mean())
    assert abs(share_big - 0.75) < 0.015  # binomial std 0.003
    again = sample_surface_points(v, f, 20000, torch.Generator().manual_seed(1))
    torch.testing.assert_close(pts, again, atol=0, rtol=0)
    with pytest.raises(ValueError, match="positive"):
        sample_surface_points(v, f, 0)


def test_chamfer_closed_forms() -> None:
    g = np.stack(np.meshgrid(*[np.arange(5) * 0.1] * 3, indexing="ij"), -1).reshape(-1, 3)
    target = torch.tensor(g)
    tree = cKDTree(g)
    assert float(chamfer_kdtree(target.clone(), target, tree)) == pytest.approx(0.0, abs=1e-12)
    shift = torch.tensor([0.01, -0.02, 0.005], dtype=torch.float64)
    moved = (target + shift).requires_grad_(True)
    sq = chamfer_kdtree(moved, target, tree, squared=True)
    assert float(sq.detach()) == pytest.approx(2 * float(shift.pow(2).sum()), rel=1e-9)
    plain = chamfer_kdtree(moved, target, None, squared=False)
    assert float(plain) == pytest.approx(2 * float(shift.norm()), rel=1e-9)
    sq.backward()
    # d/ds of mean|s - t|^2 + mean|t - s|^2 for a rigid shift = 4 * shift / n per sample.
    np.testing.assert_allclose(
        moved.grad.numpy(), np.tile(4 * shift.numpy() / len(g), (len(g), 1)), rtol=1e-9
    )
    with pytest.raises(ValueError, match="target_tree"):
        chamfer_kdtree(moved, target[:10], tree)
    # surface_weight scales only the samples-to-target term (here half of the total)
    for w in (0.0, 0.25):
        weighted = chamfer_kdtree(moved.detach(), target, tree, squared=True, surface_weight=w)
        assert float(weighted) == pytest.approx((1 + w) * float(shift.pow(2).sum()), rel=1e-9)


def test_edge_loss_closed_form() -> None:
    tetra = trimesh.creation.box().vertices[[0, 3, 5, 6]] * 2.0  # regular tetrahedron, edge 2*sqrt(2)
    edges = torch.as_tensor(build_edge_topology(np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])).edges)
    value = edge_loss(torch.tensor(tetra), edges)
    assert float(value) == pytest.approx(8.0, rel=1e-12)
    # equal edges: no uniformity penalty at any size, while the paper's term grows with the size
    for scale in (1.0, 10.0):
        assert float(edge_loss(torch.tensor(tetra * scale), edges, "uniform")) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="unknown edge loss"):
        edge_loss(torch.tensor(tetra), edges, "cubic")


def test_uniform_edge_loss_is_the_edge_length_variance_and_does_not_shrink() -> None:
    verts = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 3, 0]], dtype=torch.float64, requires_grad=True)
    edges = torch.tensor([[0, 1], [0, 2], [1, 2]])
    lengths = np.array([1.0, 3.0, np.sqrt(10.0)])
    value = edge_loss(verts, edges, "uniform")
    assert float(value) == pytest.approx(float(np.var(lengths)), rel=1e-12)
    # a uniform scaling of an even mesh is not pulled back: the gradient vanishes on a regular tetrahedron
    tetra = torch.tensor(trimesh.creation.box().vertices[[0, 3, 5, 6]] * 3.0, requires_grad=True)
    t_edges = torch.as_tensor(build_edge_topology(np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])).edges)
    edge_loss(tetra, t_edges, "uniform").backward()
    assert float(tetra.grad.abs().max()) < 1e-12


def test_cosine_lr_decays_to_the_final_fraction() -> None:
    param = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.Adam([param], lr=1e-2)
    sched = cosine_lr(opt, 11, 0.1)
    seen = []
    for _ in range(11):
        seen.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert seen[0] == pytest.approx(1e-2) and seen[-1] == pytest.approx(1e-3)
    assert seen[5] == pytest.approx(0.55e-2)
    assert all(a >= b for a, b in zip(seen, seen[1:], strict=False))
    assert cosine_lr(opt, 11, 1.0) is None


def test_surface_term_weight_balances_sparse_clouds() -> None:
    from dhsp_lite.config import Prior3DConfig
    from dhsp_lite.prior3d.fit import surface_term_weight

    paper = Prior3DConfig(n_samples=10_000)
    assert surface_term_weight(paper, 1000) == 1.0  # the paper's symmetric Chamfer at any density
    linear = Prior3DConfig(n_samples=10_000, chamfer_balance=1.0, chamfer_surface_weight=0.5)
    assert surface_term_weight(linear, 25_000) == 0.5  # as many points as samples or more: no change
    assert surface_term_weight(linear, 1000) == pytest.approx(0.05)
    root = Prior3DConfig(n_samples=10_000, chamfer_balance=0.5)
    assert surface_term_weight(root, 2500) == pytest.approx(0.5)


def test_prior3d_config_refuses_bad_values() -> None:
    from dhsp_lite.config import Prior3DConfig

    for bad in ({"edge_loss": "cubic"}, {"lr_final": 0.0}, {"lr_final": 1.5}, {"init": "sphere"}, {"wrap_spacing": 0},
                {"chamfer_balance": -1.0}, {"chamfer_surface_weight": -0.1}, {"remesh": "voxel"}):
        with pytest.raises(ValueError):
            Prior3DConfig(**bad)


def test_drop_nested_shells_keeps_the_outer_surface() -> None:
    outer = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    inner = trimesh.creation.icosphere(subdivisions=1, radius=0.9)
    aside = trimesh.creation.icosphere(subdivisions=1, radius=0.3)
    aside.apply_translation([3.0, 0, 0])
    both = trimesh.util.concatenate([outer, inner, aside])
    v, f = drop_nested_shells(both.vertices, both.faces)
    kept = trimesh.Trimesh(v, f, process=False)
    assert len(f) == len(outer.faces) + len(aside.faces)  # the inner shell goes, the separate ball stays
    assert not np.any(np.abs(np.linalg.norm(v, axis=1) - 0.9) < 1e-3)  # no vertex of the inner shell is left
    assert is_closed_manifold(v, f) and kept.volume > 0
    v1, f1 = drop_nested_shells(outer.vertices, outer.faces)
    np.testing.assert_array_equal(f1, outer.faces)


def test_convex_hull_and_remeshing_give_closed_manifolds() -> None:
    pts = trimesh.creation.icosphere(subdivisions=4).vertices * 0.5
    v, f = convex_hull_mesh(pts, 500)
    assert abs(len(f) - 500) <= 75
    assert is_closed_manifold(v, f)
    assert trimesh.Trimesh(v, f, process=False).volume > 0
    assert np.abs(np.linalg.norm(v, axis=1) - 0.5).max() < 0.01
    v2, f2 = watertight_remesh(v, f, 300, resolution=2000)
    assert len(f2) == 300 and is_closed_manifold(v2, f2)
    # Projection removes Manifold's outward offset: vertices stay on the input surface.
    d, _, _ = pcu.closest_points_on_mesh(
        np.ascontiguousarray(v2), np.ascontiguousarray(v), f.astype(np.int32)
    )
    assert d.max() < 1e-6
    v3, f3 = decimate(v, f, 200)
    assert len(f3) == 200 and is_closed_manifold(v3, f3)
    with pytest.raises(ValueError, match="coplanar|degenerate"):
        convex_hull_mesh(np.c_[np.random.default_rng(0).random((50, 2)), np.zeros(50)], 100)


def test_refine_remesh_keeps_the_surface_of_a_thin_plate() -> None:
    # a closed plate 1 x 1 x 0.004
    plate = trimesh.creation.box(extents=(1.0, 1.0, 0.004))
    plate = plate.subdivide_to_size(0.1)
    v, f = decimate(plate.vertices, plate.faces, 400)
    assert is_closed_manifold(v, f)
    v2, f2 = refine_remesh(v, f, 1000)
    assert len(f2) == 1000 and is_closed_manifold(v2, f2)
    d, _, _ = pcu.closest_points_on_mesh(np.ascontiguousarray(v2), np.ascontiguousarray(v), f.astype(np.int32))
    assert d.max() < 1e-3  # every vertex on the plate (quadric decimation moves them within its error)

    def off_plate(vv: np.ndarray, ff: np.ndarray) -> np.ndarray:  # distances of surface samples to the plate
        q = np.ascontiguousarray(_mesh_samples(vv, ff, 5000))
        return pcu.closest_points_on_mesh(q, np.ascontiguousarray(v), f.astype(np.int32))[0]

    assert off_plate(v2, f2).max() < 1e-3  # the faces between them too
    v3, f3 = refine_remesh(v, f, 200)  # already finer: only decimated
    assert len(f3) == 200 and is_closed_manifold(v3, f3)
    # two balls 100 apart: every edge (~0.16) is under 1 % of the diagonal, where pymeshlab splits none
    far = trimesh.util.concatenate([trimesh.creation.icosphere(subdivisions=3),
                                    trimesh.creation.icosphere(subdivisions=3).apply_translation([100.0, 0, 0])])
    v4, f4 = refine_remesh(far.vertices, far.faces, 3000)
    assert len(f4) == 3000 and is_closed_manifold(v4, f4)
    with pytest.raises(ValueError, match="closed 2-manifold"):
        refine_remesh(v, f[:-1], 1000)
    with pytest.raises(ValueError, match="n_faces"):
        refine_remesh(v, f, 10)


def test_fit_prior3d_remesh_subdivide_starts_each_stage_on_the_last_fit() -> None:
    pts = _peanut(3000, seed=0)
    cfg = _small_cfg(init="wrap", init_faces=300, stage_faces=(300, 800), stage_steps=(5, 0), remesh="subdivide")
    res = fit_prior3d(pts, cfg, seed=0, progress=False)
    assert len(res.faces) == 800 and is_closed_manifold(res.vertices, res.faces)
    one = fit_prior3d(pts, dataclasses.replace(cfg, stage_faces=(300,), stage_steps=(5,)), seed=0, progress=False)
    d, _, _ = pcu.closest_points_on_mesh(np.ascontiguousarray(res.vertices), np.ascontiguousarray(one.vertices),
                                         one.faces.astype(np.int32))
    edge = np.sqrt(trimesh.Trimesh(one.vertices, one.faces, process=False).area / len(one.faces))
    # 0 steps at stage 1: the stage-0 surface itself, refined (the decimation moves vertices within its
    # quadric error: 0.0004-0.0012 seen, against edges of about 0.05)
    assert d.max() < 0.05 * edge


def test_split_into_parts_covers_and_overlaps() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=3)  # 1280 faces
    parts = split_into_parts(mesh.vertices, mesh.faces, max_part_faces=500, seed=0)
    assert len(parts) >= 3
    assert all(len(p) <= 500 for p in parts)
    covered = np.bincount(np.concatenate(parts), minlength=len(mesh.faces))
    assert covered.min() >= 1 and (covered >= 2).any()


def test_part_model_starts_at_the_mesh_and_fits() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=3)
    cfg = _small_cfg(max_part_faces=500)
    model = MeshPriorModel(mesh.vertices * 0.4, mesh.faces, cfg, seed=0)
    assert model.n_parts >= 3
    with torch.no_grad():
        start = model()
    assert float((start.double() - torch.tensor(mesh.vertices * 0.4)).abs().max()) < 5e-3
    pts = mesh.vertices * 0.5
    res = fit_stage(mesh.vertices * 0.4, mesh.faces, pts, 30, cfg, progress=False)
    first, last = res.history[0]["chamfer"], res.history[-1]["chamfer"]
    assert last < 0.5 * first


def test_fit_stage_is_deterministic_and_records() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=2)
    pts = mesh.vertices * [0.5, 0.3, 0.3]
    cfg = _small_cfg()
    runs = [
        fit_stage(mesh.vertices * 0.4, mesh.faces, pts, 6, cfg, seed=3, progress=False, snapshot_every=3)
        for _ in range(2)
    ]
    np.testing.assert_array_equal(runs[0].vertices, runs[1].vertices)
    assert [h["step"] for h in runs[0].history] == list(range(6))
    assert set(runs[0].history[0]) == {"stage", "step", "loss", "chamfer", "edge", "faces"}
    assert [s[1] for s in runs[0].snapshots] == [0, 3, 6]
    np.testing.assert_allclose(runs[0].snapshots[0][2], mesh.vertices * 0.4, atol=5e-3)
    direct = fit_stage(mesh.vertices * 0.4, mesh.faces, pts, 6, cfg, progress=False, optimize_vertices=True)
    assert direct.history[-1]["chamfer"] < direct.history[0]["chamfer"]
    no_edge = fit_stage(mesh.vertices * 0.4, mesh.faces, pts, 2, cfg, progress=False, edge_weight=0.0)
    assert no_edge.history[0]["loss"] == pytest.approx(no_edge.history[0]["chamfer"])


def test_fit_prior3d_ci_preset_beats_hull_on_nonconvex_shape() -> None:
    """Two overlapping spheres (a waist the hull spans): ci preset, 3000 points.

    Measured (one thread): hull F@1% 71.7, fit 95.3 (seed 0; 93.1 with seed 1), 10-15 s on a
    loaded 2-core machine. Asserted: >= 88 and >= hull + 15.
    """
    pts = _peanut(3000, seed=2)
    gt = _peanut(30000, seed=5)
    cfg = load_preset("ci").prior3d
    hull_v, hull_f = convex_hull_mesh(pts, cfg.init_faces)
    hull_f1 = fscore(_mesh_samples(hull_v, hull_f), gt, 0.01)
    res = fit_prior3d(pts, cfg, seed=0, progress=False)
    assert len(res.faces) == cfg.stage_faces[-1]
    assert is_closed_manifold(res.vertices, res.faces)
    assert {h["stage"] for h in res.history} == {0, 1}
    f1 = fscore(_mesh_samples(res.vertices, res.faces), gt, 0.01)
    assert f1 >= 88.0 and f1 >= hull_f1 + 15.0, (hull_f1, f1)


def _torus_points(n: int, seed: int) -> np.ndarray:
    return trimesh.sample.sample_surface(trimesh.creation.torus(0.35, 0.15), n, seed=seed)[0]


def test_alpha_wrap_keeps_the_hole_the_hull_fills() -> None:
    """Torus, 5000 points: the wrap has genus 1 (Euler 0), the hull genus 0.

    Measured: 1012 faces, F@1 % 85.6 (hull 71.9), vertices at most 0.027 from a point (alpha
    = 0.029: 2 % of the diagonal), 1 s.
    """
    pts = _torus_points(5000, 0)
    gt = _torus_points(30000, 1)
    v, f = alpha_wrap_mesh(pts, 1000)
    mesh = trimesh.Trimesh(v, f, process=False)
    assert is_closed_manifold(v, f) and abs(len(f) - 1000) <= 150
    assert mesh.euler_number == 0 and mesh.volume > 0
    hv, hf = initial_mesh(pts, 1000, "hull")
    assert trimesh.Trimesh(hv, hf, process=False).euler_number == 2
    assert cKDTree(pts).query(v)[0].max() < 0.03
    f_wrap, f_hull = fscore(_mesh_samples(v, f), gt, 0.01), fscore(_mesh_samples(hv, hf), gt, 0.01)
    assert f_wrap > f_hull + 8.0, (f_wrap, f_hull)


def test_start_smooth_removes_the_bumps_a_wrap_copies_from_noise() -> None:
    from dhsp_lite.config import Prior3DConfig

    rng = np.random.default_rng(0)
    pts = _torus_points(5000, 0) + rng.normal(0.0, 0.01, (5000, 3))  # about 2 % of the torus's size
    raw_v, raw_f = initial_mesh(pts, 1000, "wrap")
    v, f = initial_mesh(pts, 1000, "wrap", smooth=10)
    np.testing.assert_array_equal(f, raw_f)  # the same faces, only the vertices move
    raw, smooth = trimesh.Trimesh(raw_v, raw_f, process=False), trimesh.Trimesh(v, f, process=False)
    assert smooth.face_adjacency_angles.mean() < 0.6 * raw.face_adjacency_angles.mean()  # measured 0.19 vs 0.37 rad
    assert smooth.euler_number == raw.euler_number == 0  # the hole stays
    assert abs(smooth.volume / raw.volume - 1.0) < 0.05  # Taubin: no shrinking
    with pytest.raises(ValueError, match="smooth"):
        initial_mesh(pts, 1000, "wrap", smooth=-1)
    with pytest.raises(ValueError, match="start_smooth"):
        Prior3DConfig(start_smooth=-1)


def test_alpha_wrap_and_init_reject_bad_input() -> None:
    pts = _torus_points(500, 0)
    with pytest.raises(ValueError, match="NaN"):
        alpha_wrap_mesh(np.r_[pts, [[np.nan, 0.0, 0.0]]], 200)
    with pytest.raises(ValueError, match="shape"):
        alpha_wrap_mesh(pts[:, :2], 200)
    with pytest.raises(ValueError, match="alpha"):
        alpha_wrap_mesh(pts, 200, alpha=-1.0)
    with pytest.raises(ValueError, match="unknown init"):
        initial_mesh(pts, 200, "sphere")
    with pytest.raises(ValueError, match="unknown init"):
        with_init(load_preset("ci"), "sphere")


def test_with_init_renames_the_preset() -> None:
    ci = load_preset("ci")
    hull = with_init(ci, "hull")
    assert hull.name == "ci[prior3d.init=hull]" and hull.prior3d.init == "hull"
    assert hull.prior3d.stage_faces == ci.prior3d.stage_faces
    assert with_init(ci, "wrap") is ci


def test_with_changes_is_one_line_per_ablation() -> None:
    from dhsp_lite.config import with_changes

    d = load_preset("default")
    a = with_changes(d, {"prior3d.init": "hull", "prior2d.max_move": "off"})
    assert a.name == "default[prior3d.init=hull;prior2d.max_move=none]"
    assert (a.prior3d.init, a.prior2d.max_move) == ("hull", None)
    assert dataclasses.replace(a, name=d.name, prior3d=d.prior3d, prior2d=d.prior2d) == d  # nothing else moved
    b = with_changes(d, {"prior3d.stage_steps": "100,50", "prior2d.zero_head": "true", "n_points": 5000})
    assert b.prior3d.stage_steps == (100, 50) and b.prior2d.zero_head is True and b.n_points == 5000
    assert with_changes(d, {}) is d
    # a change to the value a setting already has is not a change: not in the name, not a new preset
    assert with_changes(d, {"prior3d.init": d.prior3d.init, "n_points": d.n_points}) is d
    c = with_changes(d, {"prior3d.init": "hull", "texture.bake_order": str(d.texture.bake_order)})
    assert c.name == "default[prior3d.init=hull]" and c.texture == d.texture
    with pytest.raises(ValueError, match="has no setting"):
        with_changes(d, {"prior3d.colour": "red"})
    with pytest.raises(ValueError, match="unknown setting"):
        with_changes(d, {"render.size": 3})
    with pytest.raises(ValueError, match="max_move"):
        with_changes(d, {"prior2d.max_move": "-1"})


def test_a_changed_presets_name_gives_the_preset_back() -> None:
    """Records keep a preset by its name only; a benchmark rebuilds the preset from it."""
    from dhsp_lite.config import preset_from_name, split_preset_name, with_changes

    d = load_preset("default")
    changed = with_changes(d, {"prior3d.stage_steps": "200,100", "prior3d.lr": 2e-3, "prior2d.max_move": "off",
                               "texture.dip.steps": "0", "n_points": 5000})
    assert split_preset_name(changed.name)[0] == "default"
    assert preset_from_name(changed.name) == changed and preset_from_name("ci") == load_preset("ci")
    assert split_preset_name("ci") == ("ci", {})
    with pytest.raises(ValueError, match="unknown preset"):
        preset_from_name("fast[prior3d.lr=1]")


def test_with_changes_reaches_the_dip_of_each_2d_stage() -> None:
    from dhsp_lite.config import DIPConfig, TextureConfig, with_changes

    d = load_preset("default")
    a = with_changes(d, {"prior2d.dip.steps": "50", "texture.dip.perturb_std": 0})
    assert a.name == "default[prior2d.dip.steps=50;texture.dip.perturb_std=0]"
    assert a.prior2d.dip.steps == 50 and a.texture.dip.perturb_std == 0
    assert a.prior2d.dip.channels == d.prior2d.dip.channels and a.texture.dip.steps == d.texture.dip.steps
    assert dataclasses.replace(a, name=d.name, prior2d=d.prior2d, texture=d.texture) == d
    with pytest.raises(ValueError, match=r"prior2d\.dip\.steps"):  # the old flat key says where it went
        with_changes(d, {"prior2d.steps": 50})
    with pytest.raises(ValueError, match="group of settings"):
        with_changes(d, {"texture.dip": "x"})
    with pytest.raises(ValueError, match="input_noise"):
        with_changes(d, {"prior2d.dip.input_noise": "pink"})
    with pytest.raises(ValueError, match="positive"):
        DIPConfig(depth=0)
    with pytest.raises(ValueError, match="bf16"):  # the baked start's correction has no bf16 path
        TextureConfig(start="baked", dip=DIPConfig(bf16=True))
    assert TextureConfig(start="plain", dip=DIPConfig(bf16=True)).dip.bf16


def test_paper_choices_undo_one_departure_each() -> None:
    from dhsp_lite.config import DEPARTURES, paper_choices, with_changes

    paper, default = load_preset("paper"), load_preset("default")
    assert paper_choices(paper) == {}
    choices = paper_choices(default)
    assert choices == {"prior3d.init": "hull", "prior3d.chamfer_balance": 0.0, "prior2d.max_move": None,
                       "prior2d.denoise_gauge": None, "prior2d.final_knn": None, "prior2d.wide_knn": None,
                       "prior2d.final_quadric": False, "texture.start": "plain",
                       "texture.subdivide": 0}
    assert list(choices) == [k for k in DEPARTURES if k in choices]
    for key, value in choices.items():  # each ablation is valid and moves exactly its own setting back
        undone = with_changes(default, {key: value})
        assert paper_choices(undone) == {k: v for k, v in choices.items() if k != key}
    assert "prior3d.chamfer_balance" not in paper_choices(load_preset("ci"))  # ci keeps the symmetric Chamfer
    assert "prior2d.denoise_gauge" not in paper_choices(load_preset("ci"))  # and no heavy-noise pass
    assert paper_choices(load_preset("ci"))["prior2d.final_knn"] is None  # but the kNN pass
    assert "prior2d.wide_knn" not in paper_choices(load_preset("ci"))  # not the wider one (gauge not calibrated at 5k)
    assert "texture.subdivide" not in paper_choices(load_preset("ci"))  # the texture paints ci's mesh as it is
    assert paper_choices(load_preset("ci"))["prior2d.final_quadric"] is False  # ci projects onto quadrics too


def test_paper_preset_keeps_the_paper_and_the_defaults_depart_from_it() -> None:
    paper, default, ci = load_preset("paper"), load_preset("default"), load_preset("ci")
    assert paper.prior3d.init == "hull" and paper.prior3d.chamfer_balance == 0.0
    assert paper.prior3d.edge_loss == "squared" and paper.prior3d.lr_final == 1.0
    assert paper.prior3d.chamfer_surface_weight == 1.0
    assert paper.prior2d.max_move is None and paper.prior2d.subdivide == 2 and not paper.prior2d.residual
    assert not paper.prior2d.zero_head and not paper.prior2d.dip.bf16 and paper.prior2d.denoise_gauge is None
    for preset in (default, ci):
        assert preset.prior3d.init == "wrap" and preset.prior2d.max_move == 1.0 and preset.prior2d.final_knn == 10
    assert paper.prior2d.final_knn is None


def test_fit_from_alpha_wrap_reconstructs_a_torus() -> None:
    """ci preset, 5000 torus points, init ``wrap``: genus 1 kept through the watertight remesh.

    Measured (one thread): F@1 % 96.6, 17 s on a loaded 2-core machine (the hull start: ~52 at
    this preset, ``dhsp-lite reconstruct --preset ci``). Asserted: >= 90.
    """
    pts = _torus_points(5000, 0)
    gt = _torus_points(30000, 1)
    cfg = with_init(load_preset("ci"), "wrap").prior3d
    res = fit_prior3d(pts, cfg, seed=0, progress=False)
    assert is_closed_manifold(res.vertices, res.faces)
    assert trimesh.Trimesh(res.vertices, res.faces, process=False).euler_number == 0
    f1 = fscore(_mesh_samples(res.vertices, res.faces), gt, 0.01)
    assert f1 >= 90.0, f1


def test_decimate_any_reduces_an_open_mesh_without_repairing_it() -> None:
    from dhsp_lite.prior3d.remesh import decimate_any

    sphere = trimesh.creation.icosphere(subdivisions=4)
    keep = sphere.face_normals[:, 2] < 0.5  # cap cut off: an open mesh, which decimate() refuses
    v, f = decimate_any(sphere.vertices, sphere.faces[keep], 500)
    assert 450 <= len(f) <= 500 and v.dtype == np.float64 and f.dtype == np.int64
    assert not trimesh.Trimesh(v, f, process=False).is_watertight  # still open: nothing was closed


def test_the_dense_projection_keeps_the_remesh_closer_to_a_crumpled_surface() -> None:
    # a crumpled sphere (each vertex moved along its normal by 3 % noise), as a noisy stage-0 fit folds
    s = trimesh.creation.icosphere(subdivisions=4)
    v = s.vertices * (1 + 0.03 * np.random.default_rng(0).standard_normal((len(s.vertices), 1)))
    v, f = decimate(v, s.faces, 2000)
    deviation = {}
    for dense in (False, True):
        v2, f2 = watertight_remesh(v, f, 3000, resolution=8000, project_dense=dense)
        assert is_closed_manifold(v2, f2) and abs(len(f2) - 3000) <= 150
        on, _, _ = pcu.closest_points_on_mesh(np.ascontiguousarray(v2), np.ascontiguousarray(v), f.astype(np.int32))
        assert on.max() < 1e-6  # every vertex on the fitted surface either way
        pts, _ = trimesh.sample.sample_surface(trimesh.Trimesh(v2, f2, process=False), 20000, seed=0)
        d, _, _ = pcu.closest_points_on_mesh(np.ascontiguousarray(pts), np.ascontiguousarray(v), f.astype(np.int32))
        deviation[dense] = d.mean()
    # decimating the shell first simplifies a surface offset from the fit; measured 0.0092 vs 0.0068
    assert deviation[True] < 0.85 * deviation[False], deviation


def test_a_two_stage_fit_with_the_dense_manifold_remesh(one_torch_thread) -> None:
    pts = trimesh.creation.icosphere(subdivisions=4).vertices * 0.5
    cfg = dataclasses.replace(load_preset("ci").prior3d, stage_faces=(300, 600), stage_steps=(3, 3), n_samples=500,
                              remesh="manifold_dense")
    res = fit_prior3d(pts, cfg, progress=False)
    assert is_closed_manifold(res.vertices, res.faces) and abs(len(res.faces) - 600) <= 30
    with pytest.raises(ValueError, match="unknown remesh"):
        dataclasses.replace(cfg, remesh="dense")


def test_a_repair_pymeshlab_refuses_is_a_failed_decimation_attempt(monkeypatch) -> None:
    # seen on a projected Manifold shell (star, 1 % noise): meshing_re_orient_faces_coherently raised
    # "Orientability requires manifoldness" out of decimate, past watertight_remesh's fallback
    import pymeshlab

    from dhsp_lite.prior3d import remesh

    s = trimesh.creation.icosphere(subdivisions=3)
    calls = []

    def refuse(ms) -> None:
        calls.append(1)
        raise pymeshlab.PyMeshLabException("Orientability requires manifoldness")

    monkeypatch.setattr(remesh, "_repair", refuse)
    monkeypatch.setattr(remesh, "is_closed_manifold", lambda v, f: False)
    with pytest.raises(RuntimeError, match="closed 2-manifold"):
        remesh.decimate(s.vertices, s.faces, 200)
    assert len(calls) == 3  # each quality threshold tried
