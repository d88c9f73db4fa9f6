"""Relabelling a preset's records when one of its settings changes (benchmarks/relabel.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.__main__ import main
from benchmarks.relabel import relabel_file, relabel_name, relabel_records

ARGS = dict(preset="default", setting="prior2d.cleanup_steps", old="50", new="25")


def _rec(preset: str, method: str, f1: float, shape: str = "blob", seed: int = 0) -> dict:
    return {"shape": shape, "condition": "noise2", "preset": preset, "seed": seed, "method": method, "f1": f1}


def test_a_name_gains_the_old_value_loses_the_new_one_or_stays() -> None:
    name = lambda n, reached=True: relabel_name(n, **ARGS, reached=reached)  # noqa: E731
    assert name("default") == "default[prior2d.cleanup_steps=50]"
    assert name("default[prior3d.channels=48]") == "default[prior2d.cleanup_steps=50;prior3d.channels=48]"
    assert name("default[prior2d.cleanup_steps=25]") == "default"
    assert name("default[prior2d.cleanup_steps=25;prior2d.warm_cleanup=True]") == "default[prior2d.warm_cleanup=True]"
    assert name("default[prior2d.cleanup_steps=10]") == "default[prior2d.cleanup_steps=10]"  # its own value: kept
    assert name("default", reached=False) == "default"  # a method the setting does not reach
    assert name("default[prior2d.cleanup_steps=25]", reached=False) == "default"
    assert name("ci") == "ci" and name("default-v1") == "default-v1"  # another preset


def test_records_move_repeats_drop_and_nothing_else_changes() -> None:
    records = [
        _rec("default", "start", 10.0), _rec("default", "3d_only", 80.0), _rec("default", "hybrid", 90.0),
        _rec("default[prior3d.channels=48]", "hybrid", 89.0),
        _rec("default[prior2d.cleanup_steps=25]", "start", 10.0),  # the variant grid's repeat of the start
        _rec("default[prior2d.cleanup_steps=25]", "hybrid", 91.0),
        _rec("default[prior2d.cleanup_steps=25]", "start", 12.0, shape="mug"),  # no twin: moved
        _rec("ci", "hybrid", 70.0),
    ]
    out, counts = relabel_records(records, **ARGS, methods={"hybrid", "hybrid_knn"})
    assert counts == {"kept": 3, "moved": 4, "dropped": 1}
    got = [(r["shape"], r["preset"], r["method"], r["f1"]) for r in out]
    assert got == [
        ("blob", "default", "start", 10.0), ("blob", "default", "3d_only", 80.0),
        ("blob", "default[prior2d.cleanup_steps=50]", "hybrid", 90.0),
        ("blob", "default[prior2d.cleanup_steps=50;prior3d.channels=48]", "hybrid", 89.0),
        ("blob", "default", "hybrid", 91.0), ("mug", "default", "start", 12.0), ("blob", "ci", "hybrid", 70.0),
    ]
    assert out[2]["relabelled_from"] == "default" and out[4]["relabelled_from"] == "default[prior2d.cleanup_steps=25]"
    assert "relabelled_from" not in out[0]


def test_a_repeat_that_scored_differently_is_refused() -> None:
    records = [_rec("default", "start", 10.0), _rec("default[prior2d.cleanup_steps=25]", "start", 11.0)]
    with pytest.raises(ValueError, match="reaches this method"):
        relabel_records(records, **ARGS, methods={"hybrid"})
    with pytest.raises(ValueError, match="the same"):
        relabel_records(records, "default", "prior2d.cleanup_steps", "25", "25", {"hybrid"})
    with pytest.raises(ValueError, match="stage.field"):
        relabel_records(records, "default", "cleanup_steps=25", "50", "25", {"hybrid"})


def test_the_file_is_rewritten_line_for_line_and_a_torn_line_refused(tmp_path: Path) -> None:
    path = tmp_path / "results" / "quality.jsonl"
    path.parent.mkdir()
    lines = [json.dumps(_rec("default", "hybrid", 90.123456789012345)), json.dumps(_rec("default", "start", float("nan")))]
    path.write_text("\n".join(lines) + "\n")
    assert relabel_file(path, **ARGS, methods={"hybrid"}, dry_run=True)["moved"] == 1
    assert path.read_text().splitlines() == lines  # a dry run writes nothing
    assert main(["relabel", "--out", str(tmp_path), "--preset", "default", "--setting", "prior2d.cleanup_steps",
                 "--old", "50", "--new", "25", "--methods", "hybrid,hybrid_knn"]) == 0
    new = path.read_text().splitlines()
    assert json.loads(new[0])["preset"] == "default[prior2d.cleanup_steps=50]" and new[1] == lines[1]
    path.write_text(path.read_text() + '{"shape": "blo')
    with pytest.raises(ValueError, match="still writing"):
        relabel_file(path, **ARGS, methods={"hybrid"})


def test_without_an_old_value_only_the_new_values_records_are_folded_in() -> None:
    first, _ = relabel_records([_rec("default", "hybrid", 90.0), _rec("default[prior2d.cleanup_steps=25]", "hybrid", 91.0)],
                               **ARGS, methods={"hybrid"})
    later = first + [_rec("default[prior2d.cleanup_steps=25]", "hybrid", 92.0, shape="mug")]
    out, counts = relabel_records(later, "default", "prior2d.cleanup_steps", None, "25", {"hybrid"})
    assert counts == {"kept": 2, "moved": 1}
    assert [(r["shape"], r["preset"], r["f1"]) for r in out] == [
        ("blob", "default[prior2d.cleanup_steps=50]", 90.0), ("blob", "default", 91.0), ("mug", "default", 92.0)]


def test_a_gated_setting_reaches_only_the_cases_its_variant_ran() -> None:
    gated = dict(preset="default", setting="prior2d.wide_knn", old="none", new="30")
    records = [
        _rec("default", "hybrid", 90.0), _rec("default", "hybrid", 95.0, shape="mug"),
        _rec("default", "hybrid", 80.0, shape="plane"), _rec("default", "hybrid", 81.0, shape="plane", seed=1),
        _rec("default[prior2d.wide_knn=30]", "hybrid", 92.0),  # the gate opened on the blob
        _rec("default[prior2d.wide_knn=30]", "hybrid", 95.0, shape="mug"),  # shut on the mug: the same score
    ]
    out, counts = relabel_records(records, **gated, methods={"hybrid"}, rerun_only=True)
    got = [(r["shape"], r["seed"], r["preset"], r["f1"]) for r in out]
    assert got == [
        ("blob", 0, "default[prior2d.wide_knn=none]", 90.0), ("mug", 0, "default[prior2d.wide_knn=none]", 95.0),
        ("plane", 0, "default", 80.0), ("plane", 1, "default", 81.0),  # not rerun: still the preset's own
        ("blob", 0, "default", 92.0), ("mug", 0, "default", 95.0),
    ]
    assert counts == {"moved": 4, "kept": 2}
    everything, _ = relabel_records(records, **gated, methods={"hybrid"})  # without it every case moves
    assert [r["preset"] for r in everything[2:4]] == ["default[prior2d.wide_knn=none]"] * 2


def test_records_made_after_the_switch_never_gain_the_old_value() -> None:
    # the bug this guards: a variant of the *new* default, run after the switch, was renamed as if it ran
    # under the old value (default[prior3d.res_blocks=4] -> default[prior2d.cleanup_steps=50;...])
    old_run = {**_rec("default", "hybrid", 90.0), "date": "2026-12-22T10:00:00"}
    undated = _rec("default[prior3d.channels=48]", "hybrid", 88.0)
    new_variant = {**_rec("default[prior3d.res_blocks=4]", "hybrid", 89.0), "date": "2026-12-23T18:00:00"}
    folded = {**_rec("default[prior2d.cleanup_steps=25]", "hybrid", 91.0, shape="mug"), "date": "2026-12-23T19:00:00"}
    out, counts = relabel_records([old_run, undated, new_variant, folded], **ARGS, methods={"hybrid"},
                                  before="2026-12-23T12:00")
    assert [r["preset"] for r in out] == [
        "default[prior2d.cleanup_steps=50]", "default[prior2d.cleanup_steps=50;prior3d.channels=48]",
        "default[prior3d.res_blocks=4]", "default"]
    assert counts == {"moved": 3, "kept": 1}
    # without the guard the variant is renamed (what happened by hand before)
    out, _ = relabel_records([new_variant], **ARGS, methods={"hybrid"})
    assert out[0]["preset"] == "default[prior2d.cleanup_steps=50;prior3d.res_blocks=4]"
    with pytest.raises(ValueError, match="ISO date"):
        relabel_records([old_run], **ARGS, methods={"hybrid"}, before="yesterday")
    with pytest.raises(ValueError, match="without a zone"):
        relabel_records([old_run], **ARGS, methods={"hybrid"}, before="2026-12-23T12:00+00:00")
    morning = {**old_run, "date": "2026-12-23T10:00:00"}  # as strings "...T10" sorts after "... 12"
    spaced, _ = relabel_records([morning, new_variant], **ARGS, methods={"hybrid"}, before="2026-12-23 12:00")
    assert [r["preset"] for r in spaced] == ["default[prior2d.cleanup_steps=50]", "default[prior3d.res_blocks=4]"]
