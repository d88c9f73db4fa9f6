"""End-to-end runs of ``dhsp-lite reconstruct`` at the ``ci`` preset: outputs, kill -9 + resume, determinism."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from data_gen import write_example
from dhsp_lite.io import read_mesh

OUTPUTS = ("mesh.obj", "mesh.mtl", "mesh.png", "mesh.glb")


def _cmd() -> list[str]:
    exe = shutil.which("dhsp-lite")
    return [exe] if exe else [sys.executable, "-m", "dhsp_lite.cli"]


@pytest.fixture(scope="module")
def example(tmp_path_factory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("example")
    return write_example(folder, shape="sphere", n_points=4000, seed=3)


@pytest.fixture(scope="module")
def full_run(example, tmp_path_factory) -> Path:
    inp, gt = example
    out = tmp_path_factory.mktemp("full")
    proc = subprocess.run(
        [*_cmd(), "reconstruct", str(inp), "-o", str(out), "--preset", "ci", "--seed", "1", "--quiet", "--threads", "1",
         "--gt", str(gt)],
        capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_full_run_writes_textured_mesh_and_report(full_run, example):
    for name in OUTPUTS:
        assert (full_run / name).stat().st_size > 0, name
    report = json.loads((full_run / "report.json").read_text())
    assert [s["stage"] for s in report["stages"]] == ["prior3d", "hybrid1", "texture"]
    assert report["settings"]["preset"]["name"] == "ci"
    assert all(s["seconds"] > 0 for s in report["stages"])
    assert {"torch", "numpy", "trimesh"} <= set(report["versions"])
    # the sphere is an easy shape: even the ci preset gets most of it within 1 % of the size
    assert report["metrics"]["f1"] > 60.0, report["metrics"]
    mesh = read_mesh(full_run / "mesh.obj")
    assert mesh.visual.kind == "texture"
    glb = trimesh.load(full_run / "mesh.glb", force="mesh")
    assert glb.visual.kind == "texture"
    # returned in the input's coordinates: same bounding box as the ground truth within 10 % of the size
    gt = read_mesh(example[1])
    size = gt.extents.max()
    assert np.abs(mesh.bounds - gt.bounds).max() < 0.1 * size


def test_kill_9_then_resume_gives_the_same_files(full_run, example, tmp_path):
    inp, _ = example
    out = tmp_path / "killed"
    args = [*_cmd(), "reconstruct", str(inp), "-o", str(out), "--preset", "ci", "--seed", "1", "--quiet", "--threads", "1"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = out / "checkpoints" / "00_prior3d.npz"
    deadline = time.monotonic() + 400
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert first.exists(), "the first stage never finished"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    # no final output exists yet, and no half-written file stands under a final name
    assert not any((out / name).exists() for name in OUTPUTS)
    for path in (out / "checkpoints").iterdir():
        assert path.name.endswith((".npz", ".json")) or ".tmp" in path.name, path.name
        if path.suffix == ".npz":
            np.load(path)  # complete, readable
    done = subprocess.run([*args, "--resume"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    assert report["resumed_from_stage"] >= 1
    for name in OUTPUTS:
        assert (out / name).read_bytes() == (full_run / name).read_bytes(), f"{name} differs after resume"


def test_resume_refuses_other_settings(full_run, example, tmp_path):
    inp, _ = example
    out = tmp_path / "copy"
    shutil.copytree(full_run / "checkpoints", out / "checkpoints")
    proc = subprocess.run(
        [*_cmd(), "reconstruct", str(inp), "-o", str(out), "--preset", "ci", "--seed", "2", "--quiet", "--resume", "--threads", "1"],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    assert "checkpoints were made with other input or settings" in proc.stderr
