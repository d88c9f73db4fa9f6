"""``dhsp-lite reconstruct`` on bad input: one clear line, exit code 2, nothing written."""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest

from dhsp_lite.cli import EXIT_BAD_INPUT, main

GOOD = np.random.default_rng(0).normal(size=(50, 3))


def _xyz(rows) -> str:
    return "".join(" ".join(str(v) for v in r) + "\n" for r in rows)


CASES = {
    "missing": (None, "missing.ply", "file not found"),
    "extension": ("1 2 3\n", "cloud.pcd", "unknown extension '.pcd'"),
    "empty": ("", "empty.ply", "file is empty"),
    "three points": (_xyz(np.eye(3)), "three.xyz", "3 points, at least 4 are needed"),
    "nan rows": (_xyz(np.vstack([GOOD, [[np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf]]])),
                 "nan.xyz", "3 of 53 points have NaN or Inf values"),
    "plane": (_xyz(np.c_[GOOD[:, :2], np.zeros(50)]), "plane.xyz", "all points lie on a plane"),
    "line": (_xyz(np.outer(GOOD[:, 0], [1, 2, 3])), "line.xyz", "all points lie on a line"),
    "duplicates": (_xyz(np.ones((20, 3))), "dups.xyz", "only 1 distinct point"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, case):
    content, name, message = CASES[case]
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    out = tmp_path / "out"
    code = main(["reconstruct", str(path), "-o", str(out), "--preset", "ci", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("dhsp-lite: error:")]
    assert code == EXIT_BAD_INPUT
    assert len(errors) == 1, err
    assert message in errors[0] and str(path) in errors[0]
    assert not out.exists()


def test_console_script_exit_code(tmp_path):
    exe = shutil.which("dhsp-lite")
    cmd = [exe] if exe else [sys.executable, "-m", "dhsp_lite.cli"]
    path = tmp_path / "three.xyz"
    path.write_text(_xyz(np.eye(3)))
    proc = subprocess.run([*cmd, "reconstruct", str(path), "-o", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().endswith(f"dhsp-lite: error: {path}: 3 points, at least 4 are needed")


def test_init_option_reaches_the_preset() -> None:
    from dhsp_lite.cli import _settings, build_parser

    args = build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", "--preset", "ci", "--init", "wrap"])
    preset = _settings(args).preset
    assert preset.prior3d.init == "wrap" and preset.name == "ci+wrap"
    args = build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", "--preset", "ci"])
    assert _settings(args).preset.prior3d.init == "hull"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", "--init", "sphere"])


def test_max_move_option_reaches_the_preset() -> None:
    from dhsp_lite.cli import _settings, build_parser
    from dhsp_lite.io import InputError

    args = build_parser().parse_args(["demo", "--preset", "ci", "--max-move", "1.5"])
    assert _settings(args).preset.prior2d.max_move == 1.5
    args = build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", "--preset", "ci"])
    assert _settings(args).preset.prior2d.max_move is None
    args = build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", "--max-move", "0"])
    with pytest.raises(InputError, match="max-move"):
        _settings(args)
    args = build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", "--preset", "paper", "--max-move", "1"])
    with pytest.raises(InputError, match="subdivided"):
        _settings(args)
