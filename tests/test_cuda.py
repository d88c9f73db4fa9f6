"""The GPU path: the whole pipeline on CUDA agrees with the CPU (runs only where CUDA is present)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from data_gen import make_shape, sample_colored_points
from dhsp_lite.config import load_preset
from dhsp_lite.evaluation.metrics import geometry_metrics
from dhsp_lite.pipeline import RunSettings, reconstruct_points

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")


def test_pipeline_on_cuda_matches_the_cpu_within_a_tolerance() -> None:
    ci = load_preset("ci")
    preset = dataclasses.replace(ci, n_points=3000)
    gt = make_shape("blob")
    pc = sample_colored_points(gt, 3000, seed=0)
    scores = {}
    for device in ("cpu", "cuda"):
        mesh, state = reconstruct_points(pc, RunSettings(preset=preset, device=device, seed=0), progress=False)
        assert state.texture is not None and mesh.visual.kind == "texture"
        scores[device] = geometry_metrics(mesh, gt, n_samples=20_000, emd_samples=0)
    # float rounding differs between the devices, so the fits differ slightly; the quality must not
    assert abs(scores["cuda"]["f1"] - scores["cpu"]["f1"]) < 5.0, scores
    assert scores["cuda"]["f1"] > 50.0
