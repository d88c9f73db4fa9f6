"""Tests of dhsp_lite.hybrid: the limit on how far the 2D step may move a vertex."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from dhsp_lite.config import load_preset
from dhsp_lite.hybrid import limit_moves, refine_2d

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=2, radius=0.4)


def test_limit_moves_resets_only_the_far_movers() -> None:
    mesh = _sphere()
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    edge = float(mesh.edges_unique_length.mean())
    moved = v.copy()
    moved[0] += [0.5 * edge, 0, 0]  # within 1 edge length: kept
    moved[1] += [0, 3.0 * edge, 0]  # beyond: reset
    moved[2] -= [0, 0, 1.5 * edge]  # beyond: reset
    out, n = limit_moves(v, f, moved, max_move=1.0)
    assert n == 2
    np.testing.assert_allclose(out[0], moved[0])
    np.testing.assert_allclose(out[1:3], v[1:3])
    np.testing.assert_allclose(out[3:], v[3:])
    same, n0 = limit_moves(v, f, moved, max_move=None)
    assert n0 == 0 and np.array_equal(same, moved)


def test_limit_moves_rejects_bad_input() -> None:
    mesh = _sphere()
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    with pytest.raises(ValueError, match="max_move"):
        limit_moves(v, f, v, max_move=0.0)
    with pytest.raises(ValueError, match="shape"):
        limit_moves(v, f, v[:-1], max_move=1.0)


def test_refine_2d_max_move_keeps_vertices_and_counts_them() -> None:
    mesh = _sphere()
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    rng = np.random.default_rng(0)
    points = mesh.sample(800, seed=0) * 1.05 + 0.002 * rng.standard_normal((800, 3))
    cfg = load_preset("ci").prior2d
    free = refine_2d(v, f, points, cfg, seed=0, progress=False)
    moves = np.linalg.norm(free.vertices - v, axis=1)
    assert free.n_kept == 0 and moves.max() > 0
    edge = float(mesh.edges_unique_length.mean())
    # a limit just below the largest move resets at least that vertex, and nothing else moves farther
    limit = 0.99 * moves.max() / edge
    guarded = refine_2d(v, f, points, dataclasses.replace(cfg, max_move=limit), seed=0, progress=False)
    g_moves = np.linalg.norm(guarded.vertices - v, axis=1)
    assert guarded.n_kept == int((moves > limit * edge).sum()) >= 1
    assert g_moves.max() <= limit * edge + 1e-9
    kept = moves <= limit * edge
    np.testing.assert_allclose(guarded.vertices[kept], free.vertices[kept], atol=1e-6)
