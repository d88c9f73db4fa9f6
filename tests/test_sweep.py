"""The sweep's shared stages: kept in the cache, reused across configurations, the same bits as a fresh run."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dhsp_lite.evaluation.conditions import get_condition, load_gt, make_input
from dhsp_lite.pipeline import RunSettings, reconstruct_points
from dhsp_lite.sweep import reconstruct_shared, run_sweep, tiny_preset


def _cloud():
    return make_input(load_gt("sphere"), get_condition("pts1k"), seed=0)


def _settings(preset, prior2d=True):
    return RunSettings(preset=preset, device="cpu", seed=0, prior2d=prior2d)


def _kept(folder):
    """Names of the kept stages, e.g. ['hybrid', 'prior3d', 'texture']."""
    return sorted(p.name.split("-")[1] for p in folder.glob("sweep-*.pkl"))


def _same_mesh(a, b):
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    ta, tb = a.visual.material.image, b.visual.material.image
    assert np.array_equal(np.asarray(ta), np.asarray(tb))


def test_shared_stages_give_the_fresh_runs_bits_and_fit_a_shared_3d_prior_once(tmp_path, monkeypatch):
    monkeypatch.setenv("DHSP_CACHE", str(tmp_path))
    base = tiny_preset()
    ablation = dataclasses.replace(base, prior2d=dataclasses.replace(base.prior2d, dip=dataclasses.replace(base.prior2d.dip, steps=6)))
    pc = _cloud()

    first = reconstruct_shared(pc, _settings(base))
    assert _kept(tmp_path) == ["hybrid", "prior3d", "texture"]
    # the 2D ablation shares the 3D prior: one new geometry, one new texture, no new 3D prior
    second = reconstruct_shared(pc, _settings(ablation))
    assert _kept(tmp_path) == ["hybrid", "hybrid", "prior3d", "texture", "texture"]
    assert not np.array_equal(first.vertices, second.vertices)  # the ablation changed the mesh

    fresh_second, _ = reconstruct_points(pc, _settings(ablation), progress=False)
    _same_mesh(second, fresh_second)
    # read back: the same result, nothing new kept
    again = reconstruct_shared(pc, _settings(base))
    assert len(_kept(tmp_path)) == 5
    _same_mesh(again, first)
    fresh_first, _ = reconstruct_points(pc, _settings(base), progress=False)
    _same_mesh(first, fresh_first)


def test_the_2d_switch_and_the_seed_are_part_of_the_key(tmp_path, monkeypatch):
    monkeypatch.setenv("DHSP_CACHE", str(tmp_path))
    pc = _cloud()
    on = reconstruct_shared(pc, _settings(tiny_preset()))
    off = reconstruct_shared(pc, _settings(tiny_preset(), prior2d=False))
    assert not np.array_equal(on.vertices, off.vertices)
    reseeded = reconstruct_shared(pc, dataclasses.replace(_settings(tiny_preset()), seed=1))
    assert not np.array_equal(on.vertices, reseeded.vertices)
    assert _kept(tmp_path).count("prior3d") == 2  # seeds 0 and 1; the 2D switch shares seed 0's


def test_a_cached_sweep_is_the_uncached_sweep(tmp_path, monkeypatch):
    monkeypatch.setenv("DHSP_CACHE", str(tmp_path))
    base = tiny_preset()
    configs = {"base": base, "2D off": _settings(base, prior2d=False)}
    kwargs = dict(shapes=["sphere"], condition="pts1k", metrics=("f1", "cd"), progress=False)
    plain = run_sweep(configs, **kwargs)
    cached = run_sweep(configs, cache=True, **kwargs)
    for label in configs:
        for metric in ("f1", "cd"):
            assert cached.mean()[label][metric] == plain.mean()[label][metric]
    assert "texture" not in _kept(tmp_path)  # geometry metrics only: no run fitted a texture


def test_cache_needs_this_process():
    with pytest.raises(ValueError, match="scheduler=None"):
        run_sweep({"base": tiny_preset()}, ["sphere"], cache=True, scheduler="local")
