"""Tests of the warm-started cleanup (``Prior2DConfig.warm_cleanup``): the 3D network carried from one
fit to the next, moved onto the 2D-refined mesh, and through a run's checkpoints."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import trimesh

from dhsp_lite.config import load_preset, with_changes
from dhsp_lite.prior3d.fit import MeshPriorModel, fit_stage

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _sphere(subdivisions: int = 2) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.4)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def _points(n: int = 600) -> np.ndarray:
    rng = np.random.default_rng(1)
    mesh = trimesh.creation.box(extents=(0.7, 0.5, 0.6))
    return np.asarray(mesh.sample(n, seed=1)) + 0.003 * rng.standard_normal((n, 3))


def _fitted(steps: int = 5):
    v, f = _sphere()
    cfg = load_preset("ci").prior3d
    return v, f, cfg, fit_stage(v, f, _points(), steps, cfg, seed=3, progress=False)


def test_rebase_moves_the_output_onto_new_vertices_and_keeps_the_weights() -> None:
    v, _, _, fit = _fitted()
    model = fit.model
    np.testing.assert_allclose(model().detach().numpy(), fit.vertices, atol=1e-6)  # the result is the model's output
    weights = {k: t.clone() for k, t in model.state_dict().items() if k != "base"}
    part = model._parts[0]
    raw = model.nets[0](part["input"], part["gemm"]).detach().clone()
    moved = fit.vertices + 0.01 * np.random.default_rng(0).standard_normal(fit.vertices.shape)
    model.rebase(moved)
    np.testing.assert_allclose(model().detach().numpy(), moved, atol=1e-6)
    assert torch.equal(model.nets[0](part["input"], part["gemm"]), raw)  # the network is untouched
    for k, t in model.state_dict().items():
        if k != "base":
            assert torch.equal(t, weights[k]), k
    with pytest.raises(ValueError, match="rebase"):
        model.rebase(moved[:-1])


def test_export_and_restore_rebuild_the_same_model() -> None:
    _, _, cfg, fit = _fitted()
    arrays = fit.model.export()
    assert all(isinstance(a, np.ndarray) for a in arrays.values())
    again = MeshPriorModel.restore(arrays, cfg)
    assert torch.equal(again(), fit.model())  # same weights, same fixed input: bit for bit


def test_a_warm_fit_starts_at_the_new_vertices_and_differs_from_a_fresh_one() -> None:
    v, f, cfg, fit = _fitted()
    moved = fit.vertices * 1.02
    zero = fit_stage(moved, f, _points(), 0, cfg, seed=9, progress=False, warm=fit.model)
    np.testing.assert_allclose(zero.vertices, moved, atol=1e-6)  # step 0 is the mesh it was given
    warm = fit_stage(moved, f, _points(), 4, cfg, seed=9, progress=False, warm=zero.model)
    fresh = fit_stage(moved, f, _points(), 4, cfg, seed=9, progress=False)
    assert warm.model is fit.model  # continued in place
    assert not np.allclose(warm.vertices, fresh.vertices, atol=1e-7)
    assert np.isfinite(warm.vertices).all()


def test_a_warm_fit_refuses_a_model_of_other_faces() -> None:
    _, _, cfg, fit = _fitted()
    v3, f3 = _sphere(3)
    with pytest.raises(ValueError, match="other faces"):
        fit_stage(v3, f3, _points(), 1, cfg, progress=False, warm=fit.model)


def test_warm_cleanup_refuses_a_subdivided_read() -> None:
    with pytest.raises(ValueError, match="warm_cleanup"):
        dataclasses.replace(load_preset("paper").prior2d, warm_cleanup=True)  # the paper subdivides
    assert with_changes(load_preset("ci"), {"prior2d.warm_cleanup": True}).prior2d.warm_cleanup


def test_the_network_travels_through_the_checkpoints_and_run_hybrid(tmp_path, tiny_hybrid) -> None:
    from data_gen import make_shape, sample_colored_points
    from dhsp_lite.pipeline import RunSettings, State, prepare_input, run_hybrid, run_stages

    pc = sample_colored_points(make_shape("blob"), 1500, seed=0)
    points, _, _ = prepare_input(pc, 1500, 4)
    runs = {}
    for on in (False, True):
        settings = RunSettings(preset=tiny_hybrid(warm_cleanup=on), device="cpu", seed=4, texture=False)
        runs[on] = run_stages(State(points=points, colors=None), settings, progress=False)
    assert runs[True].net is None  # the last iteration passes nothing on
    assert not np.allclose(runs[True].vertices, runs[False].vertices)

    warm = tiny_hybrid(warm_cleanup=True)
    settings = RunSettings(preset=warm, device="cpu", seed=4, texture=False)
    start = run_stages(State(points=points, colors=None), settings, until=2, progress=False)
    assert start.net is not None and "state.base" in start.net
    start.save(tmp_path / "s.npz")  # an interrupted run resumes from its checkpoint
    loaded = State.load(tmp_path / "s.npz")
    assert loaded.net.keys() == start.net.keys()
    resumed = run_stages(loaded, settings, first=2, progress=False)
    np.testing.assert_array_equal(resumed.vertices, runs[True].vertices)

    prior = run_stages(State(points=points, colors=None), settings, until=1, progress=False)
    v, _, _ = run_hybrid(prior.vertices, prior.faces, points, warm, seed=4, device="cpu", progress=False, net=prior.net)
    np.testing.assert_array_equal(v, runs[True].vertices)  # run_hybrid with the stage-0 network: the CLI's mesh
    cold, _, _ = run_hybrid(prior.vertices, prior.faces, points, warm, seed=4, device="cpu", progress=False)
    assert not np.array_equal(cold, runs[True].vertices)  # without it the first cleanup starts a new network
