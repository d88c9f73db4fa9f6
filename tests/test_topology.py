"""The default start keeps an object's holes: a genus-1 shape, dense and sparse, at the ``ci`` preset."""

from __future__ import annotations

import dataclasses

import pytest
import trimesh

from data_gen import make_shape, sample_colored_points
from dhsp_lite.config import load_preset
from dhsp_lite.evaluation.metrics import geometry_metrics
from dhsp_lite.pipeline import RunSettings, reconstruct_points


def _genus(mesh: trimesh.Trimesh) -> float:
    """Genus of a closed, connected surface from its Euler number (V - E + F = 2 - 2g)."""
    return (2 - mesh.euler_number) / 2


@pytest.mark.parametrize("n_points", [5000, 1000])
def test_torus_keeps_its_hole_at_ci(n_points: int, one_torch_thread) -> None:
    # the hull run's F@1 is chaotic: it moves with the thread count and with the kernels the CPU picks.
    # Measured on one machine (wrap / hull at 5k points): one thread 92.99 / 77.85, two 93.51 / 85.10;
    # oneDNN held to AVX2 93.02 / 77.67 and 93.48 / 84.70; to SSE4.1 93.49 / 84.04 and 93.42 / 83.35
    # (a CI run once met that last hull value and missed a +10 margin). Smallest margin 8.4 at 5k points
    # and 27.9 at 1k, so the test asks for +5: the start's topology, not a chaotic number, is the claim.
    preset = load_preset("ci")
    gt = make_shape("torus")
    pc = sample_colored_points(gt, n_points, seed=0)
    settings = RunSettings(preset=preset, device="cpu", seed=0, texture=False)
    mesh, state = reconstruct_points(pc, settings, progress=False)
    assert len(mesh.split(only_watertight=False)) == 1
    assert _genus(mesh) == 1, f"Euler number {mesh.euler_number}"
    assert mesh.is_watertight
    # the paper's convex-hull start cannot make the hole: the same run from the hull has genus 0
    hull = dataclasses.replace(preset, prior3d=dataclasses.replace(preset.prior3d, init="hull"))
    hull_mesh, _ = reconstruct_points(pc, dataclasses.replace(settings, preset=hull), progress=False)
    assert _genus(hull_mesh) == 0
    f1 = geometry_metrics(mesh, gt, n_samples=20_000, emd_samples=0)["f1"]
    f1_hull = geometry_metrics(hull_mesh, gt, n_samples=20_000, emd_samples=0)["f1"]
    assert f1 > f1_hull + 5, (f1, f1_hull)
