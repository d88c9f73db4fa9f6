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

    args = build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", "--preset", "ci", "--init", "hull"])
    preset = _settings(args).preset
    assert preset.prior3d.init == "hull" and preset.name == "ci[prior3d.init=hull]"
    args = build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", "--preset", "ci"])
    assert _settings(args).preset.prior3d.init == "wrap" and _settings(args).preset.name == "ci"
    args = build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", "--preset", "paper", "--init", "wrap"])
    assert _settings(args).preset.prior3d.init == "wrap"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", "--init", "sphere"])


def test_max_move_option_reaches_the_preset() -> None:
    from dhsp_lite.cli import _settings, build_parser
    from dhsp_lite.io import InputError

    args = build_parser().parse_args(["demo", "--preset", "ci", "--max-move", "1.5"])
    assert _settings(args).preset.prior2d.max_move == 1.5
    args = build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", "--preset", "ci"])
    assert _settings(args).preset.prior2d.max_move == 1.0  # the ci and default presets limit seam copies
    args = build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", "--preset", "ci", "--max-move", "off"])
    assert _settings(args).preset.prior2d.max_move is None  # the paper's read: no limit
    args = build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", "--preset", "ci", "--max-move", "x"])
    with pytest.raises(InputError, match="max-move"):
        _settings(args)
    args = build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", "--max-move", "0"])
    with pytest.raises(InputError, match="max-move"):
        _settings(args)
    args = build_parser().parse_args(["reconstruct", "in.ply", "-o", "out", "--preset", "paper", "--max-move", "1"])
    with pytest.raises(InputError, match="subdivided"):
        _settings(args)


def test_denoise_option_reaches_the_preset() -> None:
    from dhsp_lite.cli import _settings, build_parser
    from dhsp_lite.io import InputError

    parse = build_parser().parse_args
    assert _settings(parse(["reconstruct", "in.ply", "-o", "out", "--preset", "default"])).preset.prior2d.denoise_gauge == 0.72
    assert _settings(parse(["demo", "--preset", "ci"])).preset.prior2d.denoise_gauge is None  # ci: off
    assert _settings(parse(["demo", "--preset", "ci", "--denoise", "0.6"])).preset.prior2d.denoise_gauge == 0.6
    off = _settings(parse(["reconstruct", "in.ply", "-o", "out", "--preset", "default", "--denoise", "off"]))
    assert off.preset.prior2d.denoise_gauge is None  # the paper: no final pass
    for bad in ("2", "0", "loud"):
        with pytest.raises(InputError, match="--denoise"):
            _settings(parse(["reconstruct", "in.ply", "-o", "out", "--denoise", bad]))


def test_knn_option_reaches_the_preset() -> None:
    from dhsp_lite.cli import _settings, build_parser
    from dhsp_lite.io import InputError

    parse = build_parser().parse_args
    assert _settings(parse(["demo", "--preset", "ci"])).preset.prior2d.final_knn == 10
    assert _settings(parse(["demo", "--preset", "paper"])).preset.prior2d.final_knn is None
    assert _settings(parse(["demo", "--preset", "paper", "--knn", "30"])).preset.prior2d.final_knn == 30
    off = _settings(parse(["reconstruct", "in.ply", "-o", "out", "--preset", "default", "--knn", "off"]))
    assert off.preset.prior2d.final_knn is None and off.preset.name == "default[prior2d.final_knn=none]"
    for bad in ("0", "2.5", "many"):
        with pytest.raises(InputError, match="--knn"):
            _settings(parse(["reconstruct", "in.ply", "-o", "out", "--knn", bad]))
    assert _settings(parse(["demo"])).preset.prior2d.wide_knn == 30
    wide = _settings(parse(["reconstruct", "in.ply", "-o", "out", "--preset", "default", "--wide-knn", "off"]))
    assert wide.preset.prior2d.wide_knn is None and wide.preset.name == "default[prior2d.wide_knn=none]"
    assert _settings(parse(["demo", "--preset", "ci", "--wide-knn", "20"])).preset.prior2d.wide_knn == 20
    assert _settings(parse(["demo"])).preset.prior2d.final_quadric is True
    off = _settings(parse(["demo", "--quadric", "off"])).preset
    assert off.prior2d.final_quadric is False and off.name == "default[prior2d.final_quadric=False]"
    assert _settings(parse(["demo", "--preset", "ci"])).preset.prior2d.final_quadric is True
    assert _settings(parse(["demo", "--preset", "ci", "--quadric", "off"])).preset.prior2d.final_quadric is False
    with pytest.raises(InputError, match="--wide-knn"):
        _settings(parse(["reconstruct", "in.ply", "-o", "out", "--wide-knn", "0"]))


# ----------------------------------------------------------------------------- past the first matrix: corrupt files, bad paths


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("dhsp-lite: error:")]
    assert len(errors) == 1, err
    return errors[0]


def _good_ply(path):
    from dhsp_lite.io import PointCloud, write_point_cloud

    write_point_cloud(path, PointCloud(GOOD, np.full_like(GOOD, 0.5)))
    return path.read_bytes()


def _table_case(tmp_path, case):
    """The issue's table: (input path, -o folder, expected message)."""
    data = _good_ply(tmp_path / "good.ply")
    if case == "truncated":
        (tmp_path / "half.ply").write_bytes(data[: len(data) // 2])
        return tmp_path / "half.ply", tmp_path / "out", "declares 50 vertex rows (at least 750 bytes) but"
    if case == "lying header":
        head = data[: data.index(b"end_header\n") + 11].replace(b"vertex 50", b"vertex 1000000000")
        (tmp_path / "huge.ply").write_bytes(head + bytes(1024))
        return tmp_path / "huge.ply", tmp_path / "out", "declares 1000000000 vertex rows"
    if case == "-o is a file":
        (tmp_path / "afile").write_text("keep")
        return tmp_path / "good.ply", tmp_path / "afile", "afile: exists and is not a folder"
    (tmp_path / "c300.xyz").write_text(_xyz(np.c_[GOOD, np.tile([300, 20, 20], (50, 1))]))
    return tmp_path / "c300.xyz", tmp_path / "out", "read as 0-255 integers"


@pytest.mark.parametrize("case", ["truncated", "lying header", "-o is a file", "colors 300"])
def test_issue_table_exits_2_with_one_line(tmp_path, capsys, case):
    path, out, message = _table_case(tmp_path, case)
    before = sorted(p.name for p in tmp_path.iterdir())
    code = main(["reconstruct", str(path), "-o", str(out), "--preset", "ci", "--quiet"])
    line = _one_error_line(capsys)
    assert code == EXIT_BAD_INPUT
    assert message in line and line.startswith(f"dhsp-lite: error: {path if case != '-o is a file' else out}")
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written
    if case == "-o is a file":
        assert out.read_text() == "keep"


def test_unreadable_gt_stops_before_any_work(tmp_path, capsys):
    _good_ply(tmp_path / "good.ply")
    (tmp_path / "gt.glb").write_bytes(b"glTF\x02\x00\x00\x00garbage")
    out = tmp_path / "out"
    code = main(["reconstruct", str(tmp_path / "good.ply"), "-o", str(out), "--gt", str(tmp_path / "gt.glb"),
                 "--preset", "ci", "--quiet"])
    assert code == EXIT_BAD_INPUT
    assert _one_error_line(capsys).startswith(f"dhsp-lite: error: {tmp_path / 'gt.glb'}: not a readable GLB mesh")
    assert not out.exists()


def test_evaluate_bad_mesh_exits_2_with_one_line(tmp_path, capsys):
    import trimesh

    trimesh.creation.box().export(tmp_path / "box.obj")
    (tmp_path / "bad.obj").write_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    assert main(["evaluate", str(tmp_path / "bad.obj"), str(tmp_path / "box.obj")]) == EXIT_BAD_INPUT
    line = _one_error_line(capsys)
    assert line.startswith(f"dhsp-lite: error: {tmp_path / 'bad.obj'}: not a readable OBJ mesh (IndexError")


def test_unwritable_output_folder(tmp_path, capsys, monkeypatch):
    import os

    _good_ply(tmp_path / "good.ply")
    ro = tmp_path / "ro"
    ro.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: str(p) != str(ro) and real_access(p, mode))
    code = main(["reconstruct", str(tmp_path / "good.ply"), "-o", str(ro / "out"), "--preset", "ci", "--quiet"])
    assert code == EXIT_BAD_INPUT
    assert "folder is not writable" in _one_error_line(capsys)
    assert list(ro.iterdir()) == []


def test_earlier_run_is_announced_once_before_any_work(tmp_path):
    """A folder with another run's files: one warning line that they are replaced, before the input is read."""
    exe = shutil.which("dhsp-lite")
    cmd = [exe] if exe else [sys.executable, "-m", "dhsp_lite.cli"]
    out = tmp_path / "out"
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "run.json").write_text("{}")
    (out / "mesh.obj").write_text("v 0 0 0\n")
    path = tmp_path / "three.xyz"
    path.write_text(_xyz(np.eye(3)))
    proc = subprocess.run([*cmd, "reconstruct", str(path), "-o", str(out), "--preset", "ci", "--quiet"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"dhsp-lite: warning: {out}: holds an earlier run's files (checkpoints/run.json, mesh.obj); they will be "
        "replaced (use --resume / resume=True to continue that run instead)",
        f"dhsp-lite: error: {path}: 3 points, at least 4 are needed",
    ]
    assert (out / "mesh.obj").read_text() == "v 0 0 0\n"  # bad input: the earlier run is left as it was


def test_version(capsys):
    from dhsp_lite import __version__

    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.strip() == f"dhsp-lite {__version__}"


def test_auto_threads_follow_the_free_cores(monkeypatch) -> None:
    import os

    from dhsp_lite import config

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    # what is busy now decides; the load average only where /proc/stat does not read
    for busy, load, want in ((0.0, 0.0, 2), (0.4, 0.0, 2), (0.05, 0.9, 2), (0.6, 0.0, 1), (1.7, 1.7, 1),
                             (None, 0.4, 2), (None, 0.6, 1), (None, 9.0, 1)):
        monkeypatch.setattr(config, "busy_cores", lambda busy=busy: busy)
        monkeypatch.setattr(os, "getloadavg", lambda load=load: (load, 0.0, 0.0))
        assert config.auto_threads() == want, (busy, load)
        assert config.free_cores() == (2, load if busy is None else busy)


def test_busy_cores_sees_a_busy_process() -> None:
    import os
    import subprocess
    import sys
    import time

    from dhsp_lite.config import busy_cores

    if busy_cores(0.05) is None:
        pytest.skip("no /proc/stat here")
    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.5)
        busy = busy_cores(0.3)
    finally:
        burner.kill()
        burner.wait()
    assert 0.7 <= busy <= os.cpu_count()  # one CPU kept busy, whatever else runs


def test_threads_option_is_checked_said_and_restored(tmp_path, capsys) -> None:
    import torch

    from dhsp_lite.cli import main

    before = torch.get_num_threads()
    assert main(["reconstruct", str(tmp_path / "missing.ply"), "-o", str(tmp_path / "o"), "--threads", "x"]) == 2
    assert "--threads must be a number or 'auto'" in capsys.readouterr().err
    assert main(["reconstruct", str(tmp_path / "missing.ply"), "-o", str(tmp_path / "o"), "--threads", "0"]) == 2
    assert main(["reconstruct", str(tmp_path / "missing.ply"), "-o", str(tmp_path / "o"), "--threads", "2"]) == 2
    out = capsys.readouterr()
    assert "2 torch threads (--threads; change with --threads N)" in out.out and "file not found" in out.err
    assert torch.get_num_threads() == before  # the command's choice does not outlive it


def test_the_options_help_states_each_presets_own_setting(capsys, monkeypatch) -> None:
    import argparse
    from dataclasses import replace

    from dhsp_lite import cli
    from dhsp_lite.config import load_preset

    assert cli.by_preset("prior2d.max_move") == "ci and default: 1; paper: off"
    assert cli.by_preset("prior2d.final_quadric") == "ci and default: on; paper: off"
    assert cli.by_preset("prior2d.denoise_gauge") == "ci and paper: off; default: 0.72"
    assert cli.by_preset("prior3d.init") == "ci and default: wrap; paper: hull"
    parser = argparse.ArgumentParser()
    cli._add_run_options(parser, None)
    helps = {a.option_strings[0]: a.help for a in parser._actions if a.option_strings}
    for option, setting in [("--quadric", "prior2d.final_quadric"), ("--wide-knn", "prior2d.wide_knn"),
                            ("--knn", "prior2d.final_knn"), ("--denoise", "prior2d.denoise_gauge"),
                            ("--max-move", "prior2d.max_move"), ("--init", "prior3d.init")]:
        assert f"({cli.by_preset(setting)}" in helps[option] or f"; {cli.by_preset(setting)})" in helps[option], option
    with pytest.raises(SystemExit):
        main(["reconstruct", "--help"])
    assert "ci and default: on; paper: off" in " ".join(capsys.readouterr().out.split())  # --quadric, rendered
    # the text follows the presets: a preset with the pass switched off reads "off"
    ci = load_preset("ci")
    changed = {"ci": replace(ci, prior2d=replace(ci.prior2d, final_quadric=False))}
    monkeypatch.setattr(cli, "load_preset", lambda name=None, real=cli.load_preset: changed.get(name) or real(name))
    assert cli.by_preset("prior2d.final_quadric") == "ci and paper: off; default: on"
