"""The one record schema of the benchmarks' results files (benchmarks/records.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.records import (
    CASE_FIELDS,
    REQUIRED_FIELDS,
    ROOT,
    append_record,
    check_record,
    read_records,
    shown_arg,
    shown_command,
    stamp,
)
from dhsp_lite.evaluation.methods import MACHINE_FIELDS, machine_info


def _record(**changes) -> dict:
    rec = {"shape": "sphere", "condition": "clean", "preset": "ci", "seed": 0, "method": "hybrid",
           **stamp("python -m benchmarks quality"), "f1": 90.0}
    rec.update(changes)
    return rec


def test_the_stamp_names_the_machine_fields() -> None:
    assert tuple(machine_info()) == MACHINE_FIELDS
    s = stamp("python -m x")
    assert s["command"] == "python -m x" and len(s["date"]) == 19 and s["date"][10] == "T"
    assert set(REQUIRED_FIELDS) == {*CASE_FIELDS, "method", *s}


def test_append_refuses_a_record_without_the_schema_fields(tmp_path: Path) -> None:
    path = tmp_path / "r.jsonl"
    append_record(path, _record())
    incomplete = _record()
    del incomplete["seed"], incomplete["cpu_model"]
    with pytest.raises(ValueError, match="needs the fields seed, cpu_model"):
        append_record(path, incomplete)
    with pytest.raises(ValueError, match="method"):
        check_record({k: v for k, v in _record().items() if k != "method"})
    with path.open("a") as fh:
        fh.write('{"torn": ')  # a writer killed mid-line
    assert [r["f1"] for r in read_records(path)] == [90.0]


def test_every_committed_record_names_its_case_and_method() -> None:
    """Every results file the docs are made from keys its records the same way (the legacy folder
    keeps records made before the schema)."""
    files = sorted((ROOT / "docs" / "results").glob("*.jsonl"))
    assert files, "docs/results/*.jsonl is part of the repository"
    for path in files:
        for i, rec in enumerate(read_records(path)):
            missing = [f for f in (*CASE_FIELDS, "method") if f not in rec]
            assert not missing, f"{path.name} record {i} lacks {missing}"


def test_recorded_commands_name_no_machine_path() -> None:
    assert shown_arg(str(ROOT / "docs")) == "docs" and shown_arg("--jobs") == "--jobs"
    assert shown_arg(str(Path.home() / ".cache" / "m")) == "~/.cache/m"
    assert shown_command("python -m x", ["--out", str(ROOT / "docs"), "-j", "2"]) == "python -m x --out docs -j 2"


def test_a_linked_folder_under_home_shows_as_typed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A cache folder under ~ that links to another disk is shown under ~, not as the disk's path."""
    home, elsewhere = tmp_path / "home", tmp_path / "disk" / "meshes"
    home.mkdir()
    elsewhere.mkdir(parents=True)
    (home / "meshes").symlink_to(elsewhere, target_is_directory=True)
    monkeypatch.setattr(Path, "home", classmethod(lambda cls: home))
    assert shown_arg(str(home / "meshes")) == "~/meshes"
    assert shown_arg(str(elsewhere)) == str(elsewhere)  # not under ~ either way: kept (and flagged above)


def test_old_command_spellings_read_as_today() -> None:
    from benchmarks.records import current_command

    assert current_command("python -m dhsp_lite.bench quality --jobs 2") == "python -m benchmarks quality --jobs 2"
    assert current_command("python benchmarks/bench_texture.py --threads 1") == "python -m benchmarks.bench_texture --threads 1"
    assert current_command("python -m benchmarks.bench_dip") == "python -m benchmarks.bench_dip"


@pytest.mark.parametrize("script", sorted(p.stem for p in (ROOT / "benchmarks").glob("bench_*.py")))
def test_every_benchmark_script_imports_and_answers_help(script: str, capsys) -> None:
    """A moved helper or a renamed field breaks a script long before anyone reruns it: each one must
    at least import and parse ``--help``."""
    import importlib

    module = importlib.import_module(f"benchmarks.{script}")
    with pytest.raises(SystemExit) as exit_info:
        module.main(["--help"])
    assert exit_info.value.code == 0 and "usage" in capsys.readouterr().out


def test_no_committed_record_names_a_machine_path() -> None:
    """Records are read on other machines: a command names paths relative to the repository or ``~``."""
    for path in sorted((ROOT / "docs" / "results").glob("*.jsonl")):
        for i, rec in enumerate(read_records(path)):
            absolute = [a for a in str(rec.get("command", "")).split() if a.startswith("/")]
            assert not absolute, f"{path.name} record {i}: command names {absolute}"
