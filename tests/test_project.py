"""Project-level checks: presets, seeding, device choice, packaging files, clean notebooks."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch

from dhsp_lite.config import PRESET_NAMES, load_preset, pick_device, set_seed

ROOT = Path(__file__).resolve().parents[1]


def _requirement_names(lines: list[str]) -> dict[str, str]:
    out = {}
    for line in lines:
        line = line.strip()
        if not line or line.startswith(("-", "#")):
            continue
        name = re.split(r"[<>=!~\[ ;]", line, maxsplit=1)[0].lower().replace("_", "-")
        out[name] = line
    return out


def test_environment_yml_names_the_pyproject_dependencies():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = list(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        declared += extra
    py = _requirement_names(declared)
    pip_block, inside = [], False
    for line in (ROOT / "environment.yml").read_text().splitlines():
        if re.match(r"^\s*- pip:\s*$", line):
            inside = True
            continue
        if inside:
            if re.match(r"^\s{6,}- ", line):
                pip_block.append(line.strip()[2:])
            elif line.strip():
                inside = False
    yml = _requirement_names(pip_block)
    assert set(yml) == set(py), f"only in pyproject: {set(py) - set(yml)}; only in yml: {set(yml) - set(py)}"
    for name in py:  # the same version bounds
        assert yml[name].replace(" ", "") == py[name].replace(" ", ""), name
    assert "-e .[all]" in pip_block


def test_torch_pin_admits_the_cpu_build():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    torch_req = next(d for d in project["dependencies"] if d.startswith("torch"))
    assert "<2.14" in torch_req, "a range that admits newer torch pulls CUDA wheels here"
    major, minor = (int(x) for x in torch.__version__.split(".")[:2])
    assert (major, minor) < (2, 14)


def test_presets_load_from_environment(monkeypatch):
    for name in PRESET_NAMES:
        monkeypatch.setenv("DHSP_PRESET", name)
        assert load_preset().name == name
    monkeypatch.delenv("DHSP_PRESET")
    assert load_preset().name == "default"
    monkeypatch.setenv("DHSP_PRESET", "huge")
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        load_preset()


def test_paper_preset_holds_the_paper_settings():
    p = load_preset("paper")
    assert p.prior3d.init_faces >= 4000  # ~2000 vertices on a closed mesh = ~4000 faces
    assert set(p.prior3d.stage_steps) == {2000}
    assert p.prior2d.resolution == 1024 and p.prior2d.dip.steps == 4000
    assert p.texture.resolution == 1024 and p.texture.dip.steps == 2000
    assert p.prior2d.iterations == 3 and p.prior3d.edge_weight == 0.2
    ci, default = load_preset("ci"), load_preset("default")
    assert ci.prior3d.init_faces < default.prior3d.init_faces <= p.prior3d.init_faces
    for preset in (ci, default, p):
        assert len(preset.prior3d.stage_faces) == len(preset.prior3d.stage_steps)
        assert preset.prior2d.resolution % 2 ** preset.prior2d.dip.depth == 0
        assert preset.texture.resolution % 2 ** preset.texture.dip.depth == 0


def test_set_seed_makes_draws_repeat():
    set_seed(3)
    a = (np.random.rand(3), torch.rand(3))
    set_seed(3)
    b = (np.random.rand(3), torch.rand(3))
    np.testing.assert_array_equal(a[0], b[0])
    assert torch.equal(a[1], b[1])


def test_set_seed_turns_deterministic_kernels_on_without_the_nan_fill():
    import torch.utils.deterministic

    set_seed(0)
    assert torch.are_deterministic_algorithms_enabled()
    assert torch.is_deterministic_algorithms_warn_only_enabled()
    assert not torch.utils.deterministic.fill_uninitialized_memory  # no NaN write of every new buffer


def test_importing_the_package_asks_mkl_for_reproducible_results() -> None:
    # MKL's code paths otherwise depend on buffer alignment, so a result depended on the process's history
    code = "import os; import dhsp_lite; print(os.environ.get('MKL_CBWR'))"
    env = {k: v for k, v in os.environ.items() if k != "MKL_CBWR"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "AUTO"
    kept = subprocess.run([sys.executable, "-c", code], env={**env, "MKL_CBWR": "COMPATIBLE"}, capture_output=True,
                          text=True, check=True)
    assert kept.stdout.strip() == "COMPATIBLE"  # the user's own choice stays


def test_pick_device():
    assert pick_device("cpu").type == "cpu"
    assert pick_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            pick_device("cuda")
    with pytest.raises(ValueError, match="unknown device"):
        pick_device("tpu")


def test_notebooks_are_committed_without_outputs():
    notebooks = sorted((ROOT / "notebooks").glob("*.ipynb"))
    assert notebooks, "no notebooks found"
    for path in notebooks:
        nb = json.loads(path.read_text())
        for cell in nb["cells"]:
            if cell["cell_type"] == "code":
                assert not cell.get("outputs"), f"{path.name} has outputs"
                assert cell.get("execution_count") is None, f"{path.name} has execution counts"


def test_notebooks_are_numbered_and_call_load_preset():
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        assert re.match(r"^\d\d_[a-z0-9_]+\.ipynb$", path.name), path.name
        source = "".join("".join(c["source"]) for c in json.loads(path.read_text())["cells"])
        assert "load_preset(" in source, f"{path.name} has no parameters cell calling load_preset"
        assert "import *" not in source, path.name
        assert "## Summary" in source and "## Exercises" in source, path.name
