"""The heavy-noise pass: its noise readings, its ball mean, its gate, and where the pipeline runs it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from dhsp_lite.config import Prior2DConfig, load_preset, with_changes
from dhsp_lite.denoise import ball_mean, final_denoise, noise_gauge, noise_sigma
from dhsp_lite.evaluation.metrics import sample_with_normals


def _cloud_on_unit_sphere(n: int = 20_000, sigma: float = 0.01, seed: int = 2) -> np.ndarray:
    pts, _ = sample_with_normals(trimesh.creation.icosphere(subdivisions=4), n, seed)
    return pts + np.random.default_rng(seed).normal(0.0, sigma, pts.shape)


def test_noise_gauge_rises_with_the_noise_and_rejects_bad_input():
    clean = _cloud_on_unit_sphere(sigma=0.0)
    readings = [noise_gauge(clean + np.random.default_rng(3).normal(0.0, s, clean.shape)) for s in (0.0, 0.02, 0.2)]
    assert readings[0] < 0.15 < readings[1] < 0.6 < readings[2]  # σ 0, 1 % and 10 % of the sphere's side
    assert np.isnan(noise_gauge(clean[:5]))  # no ball with 10 points
    with pytest.raises(ValueError, match="scale > 0"):
        noise_gauge(clean, scale=0.0)
    with pytest.raises(ValueError, match="shape"):
        noise_gauge(np.zeros((0, 3)))


def test_noise_sigma_follows_the_noise():
    clean = _cloud_on_unit_sphere(sigma=0.0)
    for sigma in (0.02, 0.1):  # 1 % and 5 % of the sphere's side
        estimate = noise_sigma(clean + np.random.default_rng(4).normal(0.0, sigma, clean.shape))
        assert sigma / 1.5 < estimate < 1.5 * sigma, (sigma, estimate)
    assert noise_sigma(clean) < 0.005
    for sigma in (0.02, 0.1):  # the quadric fit: the sphere's curvature is not counted as noise
        noisy = clean + np.random.default_rng(4).normal(0.0, sigma, clean.shape)
        assert sigma / 1.5 < noise_sigma(noisy, fit="quadric") < 1.5 * sigma
    assert noise_sigma(clean, fit="quadric") < 0.002
    with pytest.raises(ValueError, match="fit"):
        noise_sigma(clean, fit="cubic")
    scaled = noise_sigma(3.0 * (clean + np.random.default_rng(4).normal(0.0, 0.1, clean.shape)))
    assert scaled == pytest.approx(3.0 * noise_sigma(clean + np.random.default_rng(4).normal(0.0, 0.1, clean.shape)))


def test_ball_mean_damps_sparse_balls_and_checks_its_input():
    vertices = np.array([[0.0, 0.0, 0.0], [5.0, 5.0, 5.0]])
    points = np.array([[0.1, 0.0, 0.0], [-0.1, 0.2, 0.0], [0.0, 0.1, 0.0]])  # mean (0, 0.1, 0)
    moved = ball_mean(vertices, points, radius=0.5, prior=1.0)
    np.testing.assert_allclose(moved[0], [0.0, 0.075, 0.0])  # 3 / (3 + 1) of the way
    np.testing.assert_array_equal(moved[1], vertices[1])  # empty ball: stays
    with pytest.raises(ValueError, match="radius > 0"):
        ball_mean(vertices, points, radius=0.0)
    with pytest.raises(ValueError, match="vertices"):
        ball_mean(vertices[:, :2], points, radius=1.0)


def test_final_denoise_runs_on_heavy_noise_only():
    mesh = trimesh.creation.icosphere(subdivisions=3)
    light = _cloud_on_unit_sphere(sigma=0.02)  # 1 % of the side: the gauge stays low
    out, rec = final_denoise(mesh.vertices, light, gauge=0.75)
    assert out is mesh.vertices and rec["denoised"] is False and rec["gauge"] < 0.75
    off, rec_off = final_denoise(mesh.vertices, light, gauge=None)
    assert off is mesh.vertices and rec_off == {"denoised": False}
    heavy = _cloud_on_unit_sphere(sigma=0.2)  # 10 % of the side: the pass runs with a ball of 1.75 σ̂
    moved, rec = final_denoise(mesh.vertices, heavy, gauge=0.75)
    assert rec["denoised"] and rec["gauge"] >= 0.75
    assert rec["sigma"] == noise_sigma(heavy, fit="quadric")
    np.testing.assert_array_equal(moved, ball_mean(mesh.vertices, heavy, 1.75 * rec["sigma"]))
    noisy = mesh.vertices * (1 + np.random.default_rng(5).normal(0, 0.1, (len(mesh.vertices), 1)))
    denoised, _ = final_denoise(noisy, heavy, gauge=0.75)
    radial = lambda v: np.abs(np.linalg.norm(v, axis=1) - 1).mean()  # noqa: E731
    assert radial(denoised) < 0.7 * radial(noisy)  # 0.080 -> 0.053 (a wide ball also shrinks a sphere a little)


def test_denoise_settings_are_checked_and_switchable():
    with pytest.raises(ValueError, match="denoise_gauge"):
        Prior2DConfig(denoise_gauge=1.5)
    with pytest.raises(ValueError, match="denoise_gauge"):
        Prior2DConfig(denoise_gauge="loud")
    with pytest.raises(ValueError, match="denoise_radius"):
        Prior2DConfig(denoise_radius=0.0)
    assert load_preset("paper").prior2d.denoise_gauge is None
    default = load_preset("default")
    off = with_changes(default, {"prior2d.denoise_gauge": "off"})
    assert off.prior2d.denoise_gauge is None and off.name == "default[prior2d.denoise_gauge=none]"
    assert dataclasses.replace(off.prior2d, denoise_gauge=default.prior2d.denoise_gauge) == default.prior2d


def _small_ci(**prior2d):
    """``ci`` cut to seconds: 3,000 points, one 300-face stage of 10 steps, two iterations of 5 DIP
    steps; ``prior2d`` changes more of its 2D settings."""
    ci = load_preset("ci")
    r = dataclasses.replace
    return r(ci, n_points=3000,
             prior3d=r(ci.prior3d, init_faces=300, stage_faces=(300,), stage_steps=(10,), n_samples=1500),
             prior2d=r(ci.prior2d, dip=r(ci.prior2d.dip, steps=5), iterations=2, cleanup_steps=3, **prior2d))


def _run_capturing(points: np.ndarray, preset, prior2d: bool, monkeypatch: pytest.MonkeyPatch) -> tuple:
    """The pipeline (no texture, seed 4) on ``points`` with ``preset``: its state, and every call of its final
    pass as ``(vertices in, vertices out, record)``.

    The pass is checked on the mesh it was handed within one run, not by comparing two fits of one process:
    a long process can take another branch of a fit than a fresh one (README, "Determinism").
    """
    from dhsp_lite import pipeline

    calls = []
    real = pipeline._final_denoise

    def spy(vertices, faces, pts, p):
        out, record = real(vertices, faces, pts, p)
        calls.append((np.array(vertices, copy=True), out, record))
        return out, record

    monkeypatch.setattr(pipeline, "_final_denoise", spy)
    state = pipeline.run_stages(pipeline.State(points=points, colors=None),
                                pipeline.RunSettings(preset=preset, device="cpu", seed=4, texture=False, prior2d=prior2d),
                                progress=False)
    monkeypatch.setattr(pipeline, "_final_denoise", real)
    return state, calls


def test_the_pipeline_denoises_after_its_last_iteration_on_heavy_noise_only(monkeypatch: pytest.MonkeyPatch) -> None:
    """Both branches, and run_hybrid as run_stages: the pass runs on the last iteration's mesh.

    3,000 points read the gauge low (about 0.1 clean, 0.58 at 5 % noise; 0.80 at the default's 25k), so the
    gate is set at 0.4 here: the test is of the plumbing, docs/FINAL_PASS.md of the threshold.
    """
    from data_gen import make_shape, sample_colored_points
    from dhsp_lite.pipeline import RunSettings, State, prepare_input, run_hybrid, run_stages

    on = _small_ci(denoise_gauge=0.4, final_knn=None, final_quadric=False)  # the kNN pass: the next test
    clean = sample_colored_points(make_shape("blob"), 3000, seed=0)
    noisy = np.asarray(clean.points) + np.random.default_rng(0).normal(0.0, 0.05 * np.ptp(clean.points, axis=0).max(),
                                                                       clean.points.shape)
    for pts, heavy in ((np.asarray(clean.points), False), (noisy, True)):
        points, _, _ = prepare_input(type(clean)(pts), on.n_points, 4)
        finals = {}
        for prior2d in (True, False):
            state, calls = _run_capturing(points, on, prior2d, monkeypatch)
            assert len(calls) == 1  # once, after the last iteration
            last = state.log[-1]
            assert last["stage"] == "hybrid2" and last["denoise"]["denoised"] is heavy
            assert state.log[-2]["stage"] == "hybrid1" and "denoise" not in state.log[-2]
            handed, out, record = calls[0]
            assert record == last["denoise"]
            np.testing.assert_array_equal(state.vertices, out)  # the pass's output is the result
            np.testing.assert_array_equal(out, final_denoise(handed, points, 0.4)[0])  # and it is the pass
            assert np.array_equal(out, handed) is not heavy  # it moves the mesh on heavy noise only
            finals[prior2d] = state.vertices
        start = run_stages(State(points=points, colors=None), RunSettings(preset=on, device="cpu", seed=4, texture=False),
                           until=1, progress=False)
        v, _, records = run_hybrid(start.vertices, start.faces, points, on, seed=4, device="cpu", progress=False)
        np.testing.assert_array_equal(v, finals[True])  # the notebooks' entry point runs it too
        assert records[-1]["denoise"]["denoised"] is heavy and "denoise" not in records[0]


def test_knn_pass_runs_on_dense_clouds_only_and_where_the_ball_mean_does_not():
    from dhsp_lite.denoise import KNN_MIN_POINTS_PER_VERTEX, knn_pass
    from dhsp_lite.evaluation.smoothing import knn_mean

    mesh = trimesh.creation.icosphere(subdivisions=3)  # 642 vertices
    light = _cloud_on_unit_sphere(sigma=0.02)  # 20k points: 31 per vertex
    noisy = np.array(mesh.vertices) * (1 + np.random.default_rng(5).normal(0, 0.03, (len(mesh.vertices), 1)))
    moved, ran = knn_pass(noisy, light, 30)
    assert ran
    np.testing.assert_allclose(moved, knn_mean(trimesh.Trimesh(noisy, mesh.faces, process=False), light, 30).vertices)
    radial = lambda v: np.abs(np.linalg.norm(v, axis=1) - 1).mean()  # noqa: E731
    assert radial(moved) < 0.5 * radial(noisy)
    sparse = light[: int(KNN_MIN_POINTS_PER_VERTEX * len(mesh.vertices)) - 1]
    kept, ran = knn_pass(noisy, sparse, 30)
    assert kept is noisy and not ran  # too few points per vertex: the mean would reach across the surface
    # in final_denoise: after the shut gate (light noise), not instead of the open one (heavy noise)
    out, rec = final_denoise(noisy, light, gauge=0.75, knn=30)
    np.testing.assert_array_equal(out, moved)
    assert rec["knn"] is True and rec["denoised"] is False
    heavy = _cloud_on_unit_sphere(sigma=0.2)
    out, rec = final_denoise(noisy, heavy, gauge=0.75, knn=30)
    assert rec["denoised"] and "knn" not in rec
    np.testing.assert_array_equal(out, final_denoise(noisy, heavy, gauge=0.75)[0])
    with pytest.raises(ValueError, match="k must"):
        knn_pass(noisy, light, 0)


def test_knn_pass_never_puts_two_vertices_on_one_position():
    from dhsp_lite.denoise import knn_pass

    rng = np.random.default_rng(0)
    # vertices 0 and 1 a hair apart share their 10 nearest points (the first cluster): one mean for both
    vertices = np.array([[0.0, 0.0, -1e-3], [0.0, 0.0, 1e-3], [5.0, 0.0, 0.0], [0.0, 5.0, 0.0]])
    clusters = [np.zeros(3), np.zeros(3), vertices[2], vertices[3]]
    points = np.concatenate([c + 0.1 * rng.standard_normal((10, 3)) for c in (clusters[0], clusters[2], clusters[3])])
    moved, ran = knn_pass(vertices, points, 10)
    assert ran
    np.testing.assert_array_equal(moved[:2], vertices[:2])  # tied: kept where they were
    np.testing.assert_allclose(moved[2], points[10:20].mean(axis=0))  # the others move to their means
    np.testing.assert_allclose(moved[3], points[20:30].mean(axis=0))
    assert len(np.unique(moved, axis=0)) == len(moved)


def test_final_knn_setting_is_checked_and_parsed_as_an_int():
    with pytest.raises(ValueError, match="final_knn"):
        Prior2DConfig(final_knn=0)
    assert load_preset("default").prior2d.final_knn == 10 and load_preset("ci").prior2d.final_knn == 10
    assert load_preset("paper").prior2d.final_knn is None
    on = with_changes(load_preset("paper"), {"prior2d.final_knn": "30"})
    assert on.prior2d.final_knn == 30 and isinstance(on.prior2d.final_knn, int)
    assert on.name == "paper[prior2d.final_knn=30]"


def test_the_pipeline_ends_with_the_knn_pass_where_the_cloud_is_dense(monkeypatch: pytest.MonkeyPatch) -> None:
    """``prior2d.final_knn`` (ci, default): the last iteration's mesh, both branches, moved by knn_pass."""
    from data_gen import make_shape, sample_colored_points
    from dhsp_lite.denoise import knn_pass
    from dhsp_lite.pipeline import prepare_input

    r = dataclasses.replace
    on = _small_ci()
    assert on.prior2d.final_knn == 10 and on.prior2d.denoise_gauge is None
    on = r(on, prior2d=r(on.prior2d, final_quadric=False))  # the kNN pass alone (the quadric: tests/test_quadric.py)
    off = r(on, prior2d=r(on.prior2d, final_knn=None))
    cloud = sample_colored_points(make_shape("blob"), 3000, seed=0)
    for n, dense in ((3000, True), (400, False)):  # ~150 vertices: 20 points each, then under 4
        points, _, _ = prepare_input(type(cloud)(np.asarray(cloud.points)[:n]), on.n_points, 4)
        for prior2d in (True, False):
            state, calls = _run_capturing(points, on, prior2d, monkeypatch)
            assert len(calls) == 1 and state.log[-1]["stage"] == "hybrid2"
            assert state.log[-1]["denoise"]["knn"] is dense and "denoise" not in state.log[-2]
            handed, out, _ = calls[0]
            np.testing.assert_array_equal(state.vertices, out)
            np.testing.assert_array_equal(out, knn_pass(handed, points, 10)[0])
            assert np.array_equal(out, handed) is not dense
        state, calls = _run_capturing(points, off, True, monkeypatch)  # no kNN pass: the mesh as handed over
        assert len(calls) == 1 and "knn" not in state.log[-1]["denoise"]
        np.testing.assert_array_equal(calls[0][1], calls[0][0])
        np.testing.assert_array_equal(state.vertices, calls[0][0])


def test_projection_moves_a_start_outside_a_noisy_cloud_into_its_middle_and_skips_sparse_clouds():
    from dhsp_lite.config import Prior3DConfig
    from dhsp_lite.denoise import project_along_normals
    from dhsp_lite.prior3d.remesh import initial_mesh

    cloud = _cloud_on_unit_sphere(sigma=0.02)  # 2 % of the sphere's diameter
    shell = trimesh.creation.icosphere(subdivisions=3)  # 642 vertices: 31 points per vertex
    outside = np.asarray(shell.vertices) * 1.06  # where a wrap of the noisy points sits
    moved, ran = project_along_normals(outside, shell.faces, cloud, k=30, iterations=3)
    assert ran and moved.shape == outside.shape and outside[0, 0] == shell.vertices[0, 0] * 1.06  # input kept
    radii = np.linalg.norm(moved, axis=1)
    assert abs(radii.mean() - 1.0) < 0.01 and radii.std() < 0.01, (radii.mean(), radii.std())
    one = np.linalg.norm(project_along_normals(outside, shell.faces, cloud, k=30, iterations=1)[0], axis=1)
    assert one.mean() > radii.mean() + 0.005  # one pass stops short: its neighbours are the outer points
    # the triangles keep their spacing: only moves along the normals (no edge shrinks to nothing)
    edges = np.linalg.norm(moved[shell.edges_unique[:, 0]] - moved[shell.edges_unique[:, 1]], axis=1)
    assert edges.min() > 0.5 * np.median(edges)
    # a sparse cloud (fewer than 4 points per vertex) is left alone
    same, ran = project_along_normals(outside, shell.faces, cloud[:2000], k=30, iterations=3)
    assert not ran and same is not None and np.array_equal(same, outside)
    with pytest.raises(ValueError, match="k must be"):
        project_along_normals(outside, shell.faces, cloud, k=0)
    with pytest.raises(ValueError, match="iterations must be"):
        project_along_normals(outside, shell.faces, cloud, iterations=-1)
    with pytest.raises(ValueError, match="start_project must be"):
        Prior3DConfig(start_project=-1)
    with pytest.raises(ValueError, match="project must be"):
        initial_mesh(cloud, 500, "wrap", project=-1)
    # through the start mesh: the wrap of the noisy cloud moves inward onto the sphere
    wrap_v, wrap_f = initial_mesh(cloud, 1000, "wrap")
    proj_v, proj_f = initial_mesh(cloud, 1000, "wrap", project=3)
    assert np.array_equal(wrap_f, proj_f)
    assert np.linalg.norm(wrap_v, axis=1).mean() > 1.02 and abs(np.linalg.norm(proj_v, axis=1).mean() - 1.0) < 0.01


def _plate(thickness: float, sigma: float, n: int = 25_000, seed: int = 6) -> np.ndarray:
    """A closed box 1 x 1 x ``thickness`` sampled on its surface, with noise σ."""
    box = trimesh.creation.box(extents=(1.0, 1.0, thickness))
    pts, _ = sample_with_normals(box, n, seed)
    return pts + np.random.default_rng(seed).normal(0.0, sigma, pts.shape)


def test_two_sheets_reads_a_plate_as_two_sheets_and_wall_ratio_its_walls():
    from dhsp_lite.denoise import two_sheets, wall_ratio

    plate = _plate(0.04, 0.005)  # a 4 % top, both faces in the quadric's balls
    assert noise_sigma(plate, fit="quadric") > 0.01  # the thickness counted as noise
    sigma, half = two_sheets(plate)
    assert sigma < 0.01 and 0.01 < half < 0.03  # the noise, and about half the thickness
    assert wall_ratio(plate) > 1.5
    sphere = _cloud_on_unit_sphere(sigma=0.02)  # no wall
    sigma, half = two_sheets(sphere)
    assert 0.5 * 0.02 < sigma < 1.5 * 0.02 and wall_ratio(sphere) < 0.85
    assert all(np.isnan(two_sheets(np.zeros((5, 3)))))  # no ball of 20 points
    assert np.isnan(wall_ratio(np.zeros((5, 3))))
    with pytest.raises(ValueError, match="scale > 0"):
        two_sheets(sphere, scale=0.0)


def test_the_wide_knn_runs_at_moderate_noise_without_thin_walls_only():
    from dhsp_lite.denoise import WIDE_KNN_GAUGE, WIDE_KNN_WALLS, knn_pass

    mesh = trimesh.creation.icosphere(subdivisions=3)  # 642 vertices, radius 1 (longest side 2)
    noisy = np.array(mesh.vertices) * (1 + np.random.default_rng(5).normal(0, 0.03, (len(mesh.vertices), 1)))
    moderate = _cloud_on_unit_sphere(sigma=0.05)  # 2.5 % of the longest side
    out, rec = final_denoise(noisy, moderate, gauge=0.72, knn=10, wide_knn=30)
    assert WIDE_KNN_GAUGE <= rec["gauge"] < 0.72 and rec["walls"] < WIDE_KNN_WALLS
    assert rec["knn"] and rec["wide_knn"] and not rec["denoised"]
    np.testing.assert_array_equal(out, knn_pass(knn_pass(noisy, moderate, 10)[0], moderate, 30)[0])
    light = _cloud_on_unit_sphere(sigma=0.01)  # 0.5 %: the gauge is shut, only the 10-neighbour mean
    out, rec = final_denoise(noisy, light, gauge=0.72, knn=10, wide_knn=30)
    assert rec["gauge"] < WIDE_KNN_GAUGE and rec["wide_knn"] is False and "walls" not in rec
    np.testing.assert_array_equal(out, knn_pass(noisy, light, 10)[0])
    # a noisy 3 % plate: the gauge reads moderate noise, the wall ratio its walls, and the wider mean
    # (which would pull the two faces together) does not run
    plate = _plate(0.03, 0.01)
    box = trimesh.creation.box(extents=(1.0, 1.0, 0.03)).subdivide().subdivide().subdivide()
    out, rec = final_denoise(box.vertices, plate, gauge=None, knn=10, wide_knn=30)
    assert rec["gauge"] >= WIDE_KNN_GAUGE and rec["walls"] >= WIDE_KNN_WALLS and rec["wide_knn"] is False
    np.testing.assert_array_equal(out, knn_pass(box.vertices, plate, 10)[0])
    with pytest.raises(ValueError, match="wide_knn"):
        Prior2DConfig(wide_knn=0)
    assert load_preset("default").prior2d.wide_knn == 30
    assert load_preset("ci").prior2d.wide_knn is None and load_preset("paper").prior2d.wide_knn is None


def test_heavy_knn_follows_the_ball_mean_on_heavy_noise_only():
    """``prior2d.heavy_knn``: after the heavy-noise ball mean a kNN mean, where the ball mean ran and nowhere else."""
    from dhsp_lite.denoise import knn_pass

    mesh = trimesh.creation.icosphere(subdivisions=3)
    noisy = np.array(mesh.vertices) * (1 + np.random.default_rng(5).normal(0, 0.03, (len(mesh.vertices), 1)))
    heavy = _cloud_on_unit_sphere(sigma=0.2)
    ball, rec = final_denoise(noisy, heavy, gauge=0.75)
    assert rec["denoised"] and "heavy_knn" not in rec
    out, rec = final_denoise(noisy, heavy, gauge=0.75, heavy_knn=30)
    assert rec["denoised"] and rec["heavy_knn"] is True
    np.testing.assert_array_equal(out, knn_pass(ball, heavy, 30)[0])
    assert not np.array_equal(out, ball)
    light = _cloud_on_unit_sphere(sigma=0.02)  # the gate shut: no ball mean, so no kNN mean after it either
    out, rec = final_denoise(noisy, light, gauge=0.75, heavy_knn=30)
    assert out is noisy and not rec["denoised"] and "heavy_knn" not in rec
    with pytest.raises(ValueError, match="heavy_knn"):
        Prior2DConfig(heavy_knn=0)
    assert load_preset("default").prior2d.heavy_knn is None and load_preset("paper").prior2d.heavy_knn is None
