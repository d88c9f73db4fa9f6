"""The quality benchmark harness, its resume, the report and the sweep table, at a tiny budget."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from benchmarks.__main__ import main as bench_main
from benchmarks.quality import done_keys, run_quality
from benchmarks.records import read_records
from benchmarks.report import write_report
from dhsp_lite.cache import source_fingerprint_now
from dhsp_lite.evaluation.methods import ScoreConfig
from dhsp_lite.evaluation.tables import (
    NOTES_MARKER,
    Table,
    fmt,
    markdown_table,
    write_keeping_notes,
    write_section,
)
from dhsp_lite.sweep import tiny_preset

METHODS = ("hull", "start", "poisson", "3d_only", "p2m_s", "3d_knn", "hybrid", "hybrid_knn", "hybrid_vc")
TINY_SCORE = ScoreConfig(n_samples=50_000, emd_samples=100, render_size=32, n_views=2, niqe_size=None)


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("bench") / "results" / "quality.jsonl"
    n = run_quality(tiny_preset(), [("sphere", "pts1k")], METHODS, jobs=1, results=path, score=TINY_SCORE,
                    log=lambda m: None)
    return path, n


def test_one_case_writes_well_formed_json_lines(bench_run):
    path, n = bench_run
    lines = path.read_text().splitlines()
    records = [json.loads(line) for line in lines]  # every line parses on its own
    assert n == len(records)
    by_method = {r["method"]: r for r in records}
    assert set(METHODS) <= set(by_method)
    assert not [r for r in records if "error" in r]
    assert {r["torch_threads"] for r in records} == {1}  # jobs=1 runs with one torch thread too
    assert {r["source"] for r in records} == {source_fingerprint_now()}  # the code that made them
    for m in ("hull", "poisson", "3d_only", "p2m_s", "hybrid"):
        r = by_method[m]
        assert (r["shape"], r["condition"], r["preset"], r["n_points"]) == ("sphere", "pts1k", "tiny", 1000)
        assert 0.0 <= r["f1"] <= 100.0 and 0.0 <= r["f05"] <= r["f1"] + 1e-9
        assert r["cd"] > 0 and 0.0 <= r["nc"] <= 1.0 and r["seconds"] >= 0
    # hybrid_knn is the hybrid's own mesh with 3d_knn's final pass: same faces, other scores
    assert by_method["hybrid_knn"]["faces"] == by_method["hybrid"]["faces"]
    assert by_method["hybrid_knn"]["cd"] != by_method["hybrid"]["cd"]
    assert by_method["hybrid_knn"]["seconds"] >= by_method["hybrid"]["seconds"]
    # every Poisson setting is kept, and the tuned entry is the best of them by F@1
    settings = [r for r in records if r["method"].startswith("poisson_k")]
    assert len(settings) >= 5
    assert by_method["poisson"]["f1"] == pytest.approx(max(r["f1"] for r in settings))
    assert by_method["poisson"]["setting"].startswith("k=")
    # 1000 clean points on a sphere: tuned Poisson beats the 200-face convex hull it is compared with
    assert by_method["poisson"]["f1"] > by_method["hull"]["f1"]
    assert by_method["poisson"]["cd"] < by_method["hull"]["cd"]
    # the preset's own start (ci's: the alpha wrap) is scored beside the paper's hull
    assert by_method["start"]["init"] == tiny_preset().prior3d.init == "wrap"
    assert by_method["start"]["f1"] != by_method["hull"]["f1"]
    # textured methods carry render scores; the vertex-colour baseline shares the hybrid's mesh
    for m in ("hybrid", "hybrid_vc", "poisson"):
        assert 0.5 < by_method[m]["iou"] <= 1.0 and math.isfinite(by_method[m]["psnr"])
    assert "f1" not in by_method["hybrid_vc"]
    # one stage 0 shared by both branches
    assert by_method["3d_only"]["prior3d_seconds"] == by_method["hybrid"]["prior3d_seconds"]


def test_kept_meshes_score_as_their_records(tmp_path: Path) -> None:
    """--keep-meshes: each method's mesh is on disk, and scoring it again gives its record's numbers."""
    import trimesh

    from benchmarks.quality import mesh_path
    from dhsp_lite.evaluation.conditions import load_gt
    from dhsp_lite.evaluation.metrics import geometry_metrics

    results, meshes = tmp_path / "results" / "quality.jsonl", tmp_path / "meshes"
    preset = tiny_preset()
    run_quality(preset, [("sphere", "pts1k")], ("hull", "3d_only", "3d_knn"), results=results, score=TINY_SCORE,
                log=lambda m: None, mesh_dir=meshes, seed=3)
    for rec in read_records(results):
        with np.load(mesh_path(meshes, preset.name, 3, "sphere", "pts1k", rec["method"])) as npz:
            mesh = trimesh.Trimesh(npz["vertices"], npz["faces"], process=False)
        again = geometry_metrics(mesh, load_gt("sphere"), n_samples=TINY_SCORE.n_samples,
                                 emd_samples=TINY_SCORE.emd_samples, seed=3)
        assert again["f1"] == rec["f1"] and again["cd"] == rec["cd"], rec["method"]
    assert not [p for p in meshes.rglob("*") if ".tmp" in p.name]  # no temporary file left


def test_start_method_follows_the_preset_init(tmp_path: Path) -> None:
    from dhsp_lite.evaluation.methods import run_case

    wrap = tiny_preset()
    assert wrap.prior3d.init == "wrap"
    meshes: dict = {}
    recs = run_case("torus", "pts1k", wrap, methods=("start", "hull"), score=TINY_SCORE, meshes=meshes)
    by = {r["method"]: r for r in recs}
    assert by["start"]["init"] == "wrap" and by["start"]["faces"] > 100 and by["start"]["f1"] != by["hull"]["f1"]
    # the torus's hole: the wrap keeps it (Euler number 0), the hull cannot (2)
    assert meshes["start"].euler_number == 0 and meshes["hull"].euler_number == 2


def test_a_case_writes_nothing_once_the_source_changed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import benchmarks.quality as quality

    seen = iter(["0123456789abcdef"])  # the grid's start reads this; every later look finds other files
    monkeypatch.setattr(quality, "source_fingerprint_now", lambda: next(seen, "fedcba9876543210"))
    path, logs = tmp_path / "quality.jsonl", []
    assert run_quality(tiny_preset(), [("sphere", "pts1k")], ("hull",), results=path, score=TINY_SCORE,
                       log=logs.append) == 0
    assert not path.exists() or read_records(path) == []
    assert "ERROR RuntimeError: the dhsp_lite source changed while the grid ran" in logs[-1]
    assert "0123456789abcdef" in logs[-1] and "fedcba9876543210" in logs[-1]


def test_resume_skips_finished_entries(bench_run):
    path, _ = bench_run
    before = path.read_text()
    assert run_quality(tiny_preset(), [("sphere", "pts1k")], METHODS, results=path, score=TINY_SCORE,
                       log=lambda m: None) == 0
    assert path.read_text() == before
    # drop the hull line: only it is run again
    kept = [line for line in before.splitlines() if json.loads(line)["method"] != "hull"]
    path.write_text("\n".join(kept) + "\n")
    assert run_quality(tiny_preset(), [("sphere", "pts1k")], METHODS, results=path, score=TINY_SCORE,
                       log=lambda m: None) == 1
    assert [r["method"] for r in read_records(path)].count("hull") == 1
    # --rerun: the asked methods run again beside their records, which stay
    assert run_quality(tiny_preset(), [("sphere", "pts1k")], ("hull",), results=path, score=TINY_SCORE,
                       log=lambda m: None, rerun=True) == 1
    assert [r["method"] for r in read_records(path)].count("hull") == 2


def test_resume_is_per_seed(tmp_path: Path) -> None:
    path = tmp_path / "quality.jsonl"
    rows = [{"shape": "a", "condition": "clean", "method": "hull", "preset": "tiny"},  # no seed field: seed 0
            {"shape": "a", "condition": "clean", "method": "hybrid", "preset": "tiny", "seed": 1},
            {"shape": "b", "condition": "clean", "method": "hull", "preset": "tiny", "seed": 1, "error": "x"}]
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert done_keys(path, "tiny", 0) == {("a", "clean", "hull")}
    assert done_keys(path, "tiny", 1) == {("a", "clean", "hybrid")}
    assert done_keys(path, "tiny") == {("a", "clean", "hull"), ("a", "clean", "hybrid")}
    # --same-machine: a record of another CPU model, or of none, is not done
    with path.open("a") as fh:
        fh.write(json.dumps({"shape": "c", "condition": "clean", "method": "hull", "preset": "tiny",
                             "cpu_model": "CPU X"}) + "\n")
    assert done_keys(path, "tiny", 0, cpu="CPU X") == {("c", "clean", "hull")}
    assert done_keys(path, "tiny", 0, cpu="CPU Y") == set()
    # the same model name with other torch kernels (or none recorded) is another machine too
    with path.open("a") as fh:
        fh.write(json.dumps({"shape": "d", "condition": "clean", "method": "hull", "preset": "tiny",
                             "cpu_model": "CPU X", "cpu_capability": "AVX512"}) + "\n")
    assert done_keys(path, "tiny", 0, cpu="CPU X", capability="AVX512") == {("d", "clean", "hull")}
    assert done_keys(path, "tiny", 0, cpu="CPU X", capability="AVX2") == set()


def test_report_seed_spread_keeps_machines_apart(tmp_path: Path) -> None:
    results = tmp_path / "results" / "quality.jsonl"
    results.parent.mkdir()
    _synthetic(results)
    base = [{**json.loads(line), "cpu_model": "CPU X"} for line in results.read_text().splitlines()[:-1]]
    base.append({**base[0], "shape": "c", "method": "3d_only", "cpu_model": "CPU Y"})  # another machine
    base += [{**r, "shape": "c"} for r in base if r["shape"] == "a" and r["condition"] == "clean"
             and r["method"] == "hybrid"]
    results.write_text("".join(json.dumps(r) + "\n" for r in base))
    extra = []
    for r in base:
        if r["shape"] == "a" and r["condition"] == "clean" and r["method"] in ("3d_only", "hybrid"):
            extra.append({**r, "seed": 1, "f1": r["f1"] - 4.0})  # a second seed, 4 points lower
            extra.append({**r, "seed": 2, "f1": 0.0, "cpu_model": "CPU Y"})  # another machine: not mixed in
    with results.open("a") as fh:
        fh.write("\n" + "".join(json.dumps(r) + "\n" for r in extra))
    text = write_report(results, tmp_path).read_text()
    main = text.split("## Main table")[1].split("\n## ")[0]
    row = next(line for line in main.splitlines() if line.startswith("| hybrid"))
    assert row.split("|")[2].strip() == "75.00"  # seed 0 only: (85 + 65) / 2
    spread = text.split("## Seed spread")[1].split("\n## ")[0]
    hyb = next(line for line in spread.splitlines() if "| hybrid (dhsp-lite) |" in line)
    cells = [c.strip() for c in hyb.split("|")[1:-1]]
    assert cells[:6] == ["a", "clean", "hybrid (dhsp-lite)", "CPU X", "0, 1", "85.00 / 81.00"]
    assert float(cells[6]) == pytest.approx(83.0) and float(cells[7]) == pytest.approx(math.sqrt(8.0), abs=0.01)
    assert sum("| a | clean |" in line for line in spread.splitlines()) == 2  # 3D only and hybrid


def _synthetic(path: Path) -> None:
    rows = []
    for shape, base in (("a", 80.0), ("b", 60.0)):
        for cond, drop in (("clean", 0.0), ("noise1", 10.0), ("noise2", 20.0), ("pts1k", 15.0)):
            for method, bonus in (("poisson", 10.0), ("3d_only", 0.0), ("hybrid", 5.0)):
                f1 = base - drop + bonus
                rows.append({"shape": shape, "condition": cond, "method": method, "preset": "default",
                             "f1": f1, "f05": f1 / 2, "cd": 1.0 / f1, "nc": 0.9, "emd": 0.05, "seconds": 1.0,
                             "setting": "k=10, trim=0.0" if method == "poisson" else None,
                             "date": "2026-01-01T00:00:00", "platform": "test", "cpu_count": 2, "torch": "x"})
    rows.append({**rows[0], "method": "hull", "error": "ValueError: boom"})
    path.write_text("".join(json.dumps(r) + "\n" for r in rows) + '{"torn line')


def test_report_renders_tables_from_synthetic_jsonl(tmp_path):
    results = tmp_path / "results" / "quality.jsonl"
    results.parent.mkdir()
    _synthetic(results)
    text = write_report(results, tmp_path).read_text()
    # clean mean F@1: hybrid (85 + 65) / 2 = 75, Poisson 80, 3D-only 70
    main = text.split("## Main table")[1].split("##")[0]
    row = next(line for line in main.splitlines() if line.startswith("| hybrid"))
    assert row.split("|")[2].strip() == "75.00"
    assert "| screened Poisson, tuned | 80.00" in main
    assert "better on 2/2 shapes, mean ΔF@1 +5.0" in text  # hybrid vs 3D-only
    assert "better on 0/2 shapes, mean ΔF@1 -5.0" in text  # hybrid vs Poisson
    assert "## Robustness to position noise" in text and "## Sparsity" in text
    assert (tmp_path / "results" / "sparsity.png").stat().st_size > 1000
    assert (tmp_path / "results" / "fscore_vs_noise.png").stat().st_size > 1000
    assert "hull: ValueError: boom" in text


def test_report_keeps_thinly_measured_conditions_out_of_the_sweeps(tmp_path):
    results = tmp_path / "results" / "quality.jsonl"
    results.parent.mkdir()
    rows = []
    cases = [(s, c) for s in "abc" for c in ("clean", "noise1")] + [("a", "noise05")]
    for shape, cond in cases + [("b", "noise05"), ("c", "noise05")]:
        # b and c at noise05 are partial (peers only, a case still running): they do not count
        for method in ("poisson", "3d_only", "hybrid") if (shape, cond) in cases else ("poisson",):
            rows.append({"shape": shape, "condition": cond, "method": method, "preset": "default", "f1": 50.0,
                         "f05": 25.0, "cd": 0.02, "nc": 0.9, "emd": 0.05, "seconds": 1.0,
                         "date": "2026-01-01T00:00:00", "platform": "test", "cpu_count": 2, "torch": "x"})
    results.write_text("".join(json.dumps(r) + "\n" for r in rows))
    text = write_report(results, tmp_path).read_text()
    sweep = text.split("## Robustness to position noise")[1].split("\n## ")[0]
    assert "Mean over 3 shapes: a, b, c." in sweep
    assert "| noise05 |" not in sweep and "| method | clean | noise1 |" in sweep
    assert "fewer than 3 shapes so far): noise05 (a)." in sweep


def test_report_compares_hull_and_wrap_starts(tmp_path):
    results = tmp_path / "results" / "quality.jsonl"
    results.parent.mkdir()
    _synthetic(results)
    base = [json.loads(line) for line in results.read_text().splitlines()[:-1]]
    torus_3d = next(r for r in base if r["method"] == "3d_only" and r["condition"] == "clean")
    old = {**torus_3d, "preset": "default-v1", "f1": 30.0}  # the earlier default, hull start
    wrap = {**torus_3d, "preset": "default-v1+wrap", "f1": 99.5}
    with results.open("a") as fh:  # after the torn line: append_record's own line ending
        fh.write("\n" + json.dumps(old) + "\n" + json.dumps(wrap) + "\n")
    text = write_report(results, tmp_path, preset="default").read_text()
    section = text.split("## Start mesh: convex hull vs alpha wrap")[1].split("##")[0]
    row = next(line for line in section.splitlines() if line.startswith(f"| {torus_3d['shape']} | clean"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[4] == "30.00" and cells[5] == "99.50"
    assert "preset**: `default`" in text  # the wrap records stay out of the main tables


def test_a_condition_on_three_shapes_gets_its_own_main_table(tmp_path):
    results = tmp_path / "results" / "quality.jsonl"
    results.parent.mkdir()
    _synthetic(results)
    first = json.loads(results.read_text().splitlines()[0])
    extra = [{**first, "shape": "c", "condition": "noise1", "method": m, "f1": f1, "cd": 1.0 / f1}
             for m, f1 in (("poisson", 95.0), ("3d_only", 85.0), ("hybrid", 90.0))]
    with results.open("a") as fh:
        fh.write("\n" + "".join(json.dumps(r) + "\n" for r in extra))
    text = write_report(results, tmp_path).read_text()
    assert "## Main table: pts1k" not in text  # two shapes only
    section = text.split("## Main table: noise1 (25,000 points, position noise σ 1 % of the longest side)")[1]
    section = section.split("\n## ")[0]
    assert "Mean over 3 shapes: a, b, c." in section
    row = next(line for line in section.splitlines() if line.startswith("| hybrid"))
    assert row.split("|")[2].strip() == fmt((75.0 + 55.0 + 90.0) / 3)
    assert "Normal consistency per shape:" in section


def test_cli_rejects_unknown_names(capsys):
    assert bench_main(["quality", "--shapes", "nope", "--conditions", "clean"]) == 2
    assert "unknown shape" in capsys.readouterr().err
    assert bench_main(["quality", "--shapes", "sphere", "--conditions", "dirty"]) == 2


def test_cli_passes_seed_and_same_machine(monkeypatch, tmp_path):
    import benchmarks.quality as quality

    seen = {}

    def fake_run_quality(preset, cases, methods, **kw):
        seen.update(kw, cases=cases, methods=methods, preset=preset)
        return 0

    monkeypatch.setattr(quality, "run_quality", fake_run_quality)
    argv = ["quality", "--grid", "sphere/pts1k", "--methods", "hybrid_knn", "--seed", "2", "--out", str(tmp_path)]
    assert bench_main([*argv, "--same-machine"]) == 0
    assert seen["same_machine"] is True and seen["seed"] == 2 and seen["methods"] == ["hybrid_knn"]
    assert seen["cases"] == [("sphere", "pts1k")]
    assert bench_main(argv) == 0 and seen["same_machine"] is False and seen["texture"] is True
    assert bench_main([*argv, "--no-texture"]) == 0 and seen["texture"] is False
    assert seen["rerun"] is False and bench_main([*argv, "--rerun"]) == 0 and seen["rerun"] is True
    assert seen["preset"].name == "default" and seen["preset"].prior2d.max_move == 1.0
    assert bench_main([*argv, "--set", "prior2d.max_move=off", "--init", "hull"]) == 0
    assert seen["preset"].name == "default[prior3d.init=hull;prior2d.max_move=none]"
    assert seen["preset"].prior2d.max_move is None and seen["preset"].prior3d.init == "hull"
    assert bench_main([*argv, "--set", "prior2d.max_move"]) == 2
    assert bench_main([*argv, "--set", "prior2d.wobble=3"]) == 2


def test_table_means_and_markdown():
    t = Table([{"config": "a", "shape": "x", "f1": 1.0}, {"config": "a", "shape": "y", "f1": 3.0},
               {"config": "b", "shape": "x", "f1": float("nan")}], columns=["f1"])
    assert t.mean() == {"a": {"f1": 2.0}, "b": {"f1": pytest.approx(float("nan"), nan_ok=True)}}
    md = t.to_markdown()
    assert "| a | 2 | 2.00 |" in md and "| b | 1 | – |" in md
    assert markdown_table(["m", "v"], [["x", 0.01234]]).splitlines()[2] == "| x | 0.0123 |"


def test_write_keeping_notes_keeps_hand_written_part(tmp_path: Path) -> None:
    path = tmp_path / "R.md"
    write_keeping_notes(path, "# v1\n| a |\n")
    assert path.read_text() == "# v1\n| a |\n"
    path.write_text(path.read_text() + f"\n{NOTES_MARKER}\n\nThe hybrid wins because ...\n")
    write_keeping_notes(path, "# v2\n| b |")
    text = path.read_text()
    assert text.startswith("# v2\n| b |\n") and "v1" not in text
    assert text.endswith(f"{NOTES_MARKER}\n\nThe hybrid wins because ...\n")
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]  # no temporary file left


def test_write_section_replaces_one_section_and_keeps_the_rest(tmp_path: Path) -> None:
    path = tmp_path / "B.md"
    write_section(path, "speed", "| s | 1 |", title="# Bench")
    write_section(path, "quality", "| q | 1 |")
    path.write_text(path.read_text() + "hand-written line\n")
    write_section(path, "speed", "| s | 2 |")
    text = path.read_text()
    assert text.startswith("# Bench\n") and "| s | 1 |" not in text and text.count("<!-- speed -->") == 1
    assert text.index("| s | 2 |") < text.index("| q | 1 |") < text.index("hand-written line")
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]  # no temporary file left


def test_failed_methods_are_retried_and_fixed_failures_not_reported(tmp_path: Path) -> None:
    results = tmp_path / "results" / "quality.jsonl"
    results.parent.mkdir()
    _synthetic(results)  # holds a failed ("a", "clean", "hull")
    assert ("a", "clean", "hybrid") in done_keys(results)
    assert ("a", "clean", "hull") not in done_keys(results)  # a resumed grid runs it again
    assert "## Failures" in write_report(results, tmp_path).read_text()
    rows = [json.loads(line) for line in results.read_text().splitlines()[:1]]
    with results.open("a") as fh:  # the retry succeeded
        fh.write("\n" + json.dumps({**rows[0], "method": "hull"}) + "\n")
    assert ("a", "clean", "hull") in done_keys(results)
    assert "## Failures" not in write_report(results, tmp_path).read_text()


def test_report_compares_texture_with_and_without_colour_noise(tmp_path: Path) -> None:
    results = tmp_path / "results" / "quality.jsonl"
    results.parent.mkdir()
    rows = []
    for shape in ("a", "b"):
        for cond, psnr_drop in (("clean", 0.0), ("color10", 1.0)):
            for method, psnr in (("poisson", 24.0), ("3d_only", None), ("hybrid", 22.0)):
                rec = {"shape": shape, "condition": cond, "method": method, "preset": "default", "f1": 80.0,
                       "f05": 40.0, "cd": 0.01, "nc": 0.9, "emd": 0.05, "seconds": 1.0,
                       "date": "2026-01-01T00:00:00", "platform": "test", "cpu_count": 2, "torch": "x"}
                if psnr is not None:  # Poisson's colours lose 3 dB more than the DIP texture
                    drop = psnr_drop * (4.0 if method == "poisson" else 1.0)
                    rec.update(psnr=psnr - drop, ssim=0.8, iou=0.99, niqe=10.0, niqe_gt=20.0)
                rows.append(rec)
    results.write_text("".join(json.dumps(r) + "\n" for r in rows))
    text = write_report(results, tmp_path).read_text()
    section = text.split("Colour noise, same shapes (2: a, b), clean vs color10:")[1].split("\n## ")[0]
    cells = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
             for line in section.splitlines() if line.startswith("| ") and "---" not in line}
    assert cells["Poisson vertex colours"][:3] == ["24.00", "20.00", "-4.00"]
    assert cells["hybrid: DIP texture"][:3] == ["22.00", "21.00", "-1.00"]


def test_report_targets_claim_stability_and_old_default(tmp_path: Path) -> None:
    results = tmp_path / "results" / "quality.jsonl"
    results.parent.mkdir()
    _synthetic(results)
    rows = [json.loads(line) for line in results.read_text().splitlines()[:-1]]
    extra = []
    for r in rows:
        if r["method"] == "hybrid" and "error" not in r:
            # the earlier default, 10 points lower, under the preset name the report reads it from
            extra.append({**r, "preset": "default-v1", "f1": r["f1"] - 10.0})
            # 3D only + kNN mean: 2 points above the hybrid on shape b, below it on shape a
            extra.append({**r, "method": "3d_knn", "f1": r["f1"] + (2.0 if r["shape"] == "b" else -1.0)})
            # the start mesh: far above the hybrid on (b, pts1k), a collapse
            extra.append({**r, "method": "start", "f1": 99.0 if (r["shape"], r["condition"]) == ("b", "pts1k") else 10.0})
            if r["shape"] == "a" and r["condition"] == "noise2":  # seeds 1, 2: sd 5 on (a, noise2)
                extra += [{**r, "seed": 1, "f1": r["f1"] + 5.0}, {**r, "seed": 2, "f1": r["f1"] - 5.0}]
                # seed 1's ablations: the hybrid behind its 3D-only run, ahead of the kNN mean
                extra += [{**r, "seed": 1, "method": "3d_only", "f1": r["f1"] + 6.0},
                          {**r, "seed": 1, "method": "3d_knn", "f1": r["f1"] + 4.0}]
    results.write_text("".join(json.dumps(r) + "\n" for r in rows + extra))
    text = write_report(results, tmp_path).read_text()
    targets = text.split("## Targets of the default preset")[1].split("\n## ")[0]
    clean = [c.strip() for c in next(line for line in targets.splitlines() if line.startswith("| clean |")).split("|")[1:-1]]
    header = [c.strip() for c in next(line for line in targets.splitlines() if line.startswith("| condition")).split("|")[1:-1]]
    cell = dict(zip(header, clean, strict=True))
    # hybrid (85 + 65) / 2 = 75, the old default 65, target 98.5 missed by 23.5
    assert cell["hybrid (dhsp-lite)"] == "75.00" and cell["old default: hull start, no seam limit"] == "65.00"
    assert cell["met"] == "no (-23.5)" and cell["target F@1 %"] == "≥ 98.5"
    noise2 = next(line for line in targets.splitlines() if line.startswith("| noise2 |"))
    assert noise2.split("|")[-2].strip() == "5.00 (1 cases)"
    claim = text.split("## The paper's claim")[1].split("\n## ")[0]
    # ahead of 3D only on all 8 cases, of kNN mean on the 4 of shape a only
    assert "**4 of 8 (50 %)**; level with the better of the two (the same F@1 % to two decimals, not above it) on 0 more" in claim
    # against the better ablation: shape a +1 (the kNN mean 1 below), shape b -2 (2 above): median -0.5, no tie
    everything = next(line for line in claim.splitlines() if line.startswith("| **all** |"))
    assert [c.strip() for c in everything.split("|")[-3:-1]] == ["-0.5", "0"]
    # over seeds: (a, noise2) with seeds 0 and 1; ahead of 3D only with seed 0 only, of the kNN mean with both
    assert "Over the 1 cases run with several seeds (2 runs, seeds 0, 1)" in claim
    assert "3D-only ablation in **1 of 2** runs and of 3D-only + kNN mean in **2 of 2**" in claim
    stability = text.split("## Stability")[1].split("\n## ")[0]
    assert "Collapses: 1 of 8 cases" in stability and "| b | pts1k | below start mesh of the preset |" in stability
    assert "seed sd above 2: 1 of 1" in stability
    main = text.split("## Main table: clean")[1].split("\n## ")[0]
    assert "| old default: hull start, no seam limit | 65.00 |" in main
    assert "acceptance grid's conditions alone" not in claim  # every condition is the grid's

    # a condition outside the acceptance grid (5k points) is counted in the total and shown beside it:
    # there the hybrid is behind its 3D-only ablation on both shapes
    beside = [{**r, "condition": "pts5k", "f1": r["f1"] - (6.0 if r["method"] == "hybrid" else 0.0)}
              for r in rows + extra if r["condition"] == "clean" and r.get("seed", 0) == 0]
    results.write_text("".join(json.dumps(r) + "\n" for r in rows + extra + beside))
    claim = write_report(results, tmp_path).read_text().split("## The paper's claim")[1].split("\n## ")[0]
    assert "**4 of 10 (40 %)**" in claim and "| pts5k | 2 | 0 | 0 | 0 | 0 |" in claim
    assert "alone (clean, noise1, noise2, pts1k): **4 of 8 (50 %)**; pts5k measured beside it" in claim
    assert "Of the grid's 4 cases where the hybrid is not above both, 0 are within 0.3 F@1 points" in claim  # shape b: -2
    # every method at the ceiling at 5k points: level, not ahead
    ceiling = [{**r, "f1": 100.0} if r["method"] in ("hybrid", "3d_only", "3d_knn") else r for r in beside]
    results.write_text("".join(json.dumps(r) + "\n" for r in rows + extra + ceiling))
    claim = write_report(results, tmp_path).read_text().split("## The paper's claim")[1].split("\n## ")[0]
    assert "| pts5k | 2 | 0 | 0 | 0 | 2 |" in claim and "not above it) on 2 more" in claim


def test_report_ablation_section(tmp_path: Path) -> None:
    results = tmp_path / "results" / "quality.jsonl"
    results.parent.mkdir()
    _synthetic(results)
    rows = [json.loads(line) for line in results.read_text().splitlines()[:-1]]
    # the default with its start changed back to the hull: 6 points lower on shape a, 1 higher on b, clean only
    cpu = {"cpu_model": "CPU X", "cpu_capability": "AVX2"}
    rows = [{**r, **cpu} for r in rows]
    # the default with its start changed back to the hull: 6 points lower on shape a, 1 higher on b, clean only;
    # b's changed record made with other torch kernels
    extra = [{**r, "preset": "default[prior3d.init=hull]", "f1": r["f1"] + (-6.0 if r["shape"] == "a" else 1.0),
              **({} if r["shape"] == "a" else {"cpu_capability": "AVX512"})}
             for r in rows if r["method"] == "hybrid" and r["condition"] == "clean" and "error" not in r]
    results.write_text("".join(json.dumps(r) + "\n" for r in rows + extra))
    text = write_report(results, tmp_path).read_text()
    section = text.split("## Ablations")[1].split("\n## ")[0]
    row = next(line for line in section.splitlines() if line.startswith("| `prior3d.init=hull` | hybrid"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    # default hybrid (85 + 65) / 2 = 75; changed (79 + 66) / 2 = 72.5; default ahead on a only; one CPU on a only
    assert cells[2:] == ["2", "clean", "75.00", "72.50", "2.50", "1/2", "1/2"]
    per_case = {tuple(c.strip() for c in line.split("|")[2:4]): line.split("|")[-2].strip()
                for line in section.splitlines() if line.startswith("| `prior3d.init=hull` | ")
                and line.count("|") == 7}
    assert per_case == {("a", "clean"): "yes", ("b", "clean"): "no"}
    assert "default[prior3d.init=hull]" not in text.split("## Ablations")[0]  # not mixed into the main tables


def test_same_machine_needs_the_cpu_model_and_the_kernels_named_and_equal() -> None:
    from benchmarks.report import same_machine

    a = {"cpu_model": "AMD EPYC", "cpu_capability": "AVX512"}
    assert same_machine(a, dict(a))
    assert not same_machine(a, {**a, "cpu_capability": "AVX2"})
    assert not same_machine(a, {**a, "cpu_model": "Intel Xeon"})
    assert not same_machine({"cpu_model": "AMD EPYC"}, {"cpu_model": "AMD EPYC"})  # kernels not recorded: not known


def test_report_compares_a_stacked_ablation_with_the_one_under_it(tmp_path: Path) -> None:
    from benchmarks.report import ablation_base

    names = {"default[prior2d.final_knn=none]", "default[prior2d.final_knn=none;prior3d.channels=48]",
             "default[prior3d.stage_steps=200,100;prior3d.lr=0.002]"}
    assert ablation_base("default[prior2d.final_knn=none;prior3d.channels=48]", "default", names) == \
        "default[prior2d.final_knn=none]"
    assert ablation_base("default[prior2d.final_knn=none]", "default", names) == "default"
    # two changes made together, the first never run alone: against the preset
    assert ablation_base("default[prior3d.stage_steps=200,100;prior3d.lr=0.002]", "default", names) == "default"
    # three levels (a change on an ablation that was itself made on one): the longest one with records
    deeper = names | {"default[prior2d.cleanup_steps=50;prior2d.final_knn=none]", "default[prior2d.cleanup_steps=50]"}
    assert ablation_base("default[prior2d.cleanup_steps=50;prior2d.final_knn=none;prior3d.channels=48]", "default",
                         deeper) == "default[prior2d.cleanup_steps=50;prior2d.final_knn=none]"
    assert ablation_base("default[prior2d.cleanup_steps=50;prior3d.channels=48]", "default", deeper) == \
        "default[prior2d.cleanup_steps=50]"
    results = tmp_path / "results" / "quality.jsonl"
    results.parent.mkdir()
    _synthetic(results)
    rows = [json.loads(line) for line in results.read_text().splitlines()[:-1]]
    hyb = [r for r in rows if r["method"] == "hybrid" and r["condition"] == "clean" and "error" not in r]
    # the default without a pass: 2 points lower everywhere; 48 channels on it: a further 1 lower on a
    extra = [{**r, "preset": "default[prior2d.final_knn=none]", "f1": r["f1"] - 2.0} for r in hyb]
    extra += [{**r, "preset": "default[prior2d.final_knn=none;prior3d.channels=48]",
               "f1": r["f1"] - 2.0 - (1.0 if r["shape"] == "a" else 0.0)} for r in hyb]
    results.write_text("".join(json.dumps(r) + "\n" for r in rows + extra))
    section = write_report(results, tmp_path).read_text().split("## Ablations")[1].split("\n## ")[0]
    row = next(line for line in section.splitlines()
               if line.startswith("| `prior3d.channels=48` on `prior2d.final_knn=none` | hybrid"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[2:] == ["2", "clean", "73.00", "72.50", "0.5", "1/2", "0/2"]  # (83 + 63) / 2 against (82 + 63) / 2
    row = next(line for line in section.splitlines() if line.startswith("| `prior2d.final_knn=none` | hybrid"))
    assert [c.strip() for c in row.split("|")[1:-1]][2:] == ["2", "clean", "75.00", "73.00", "2.00", "2/2", "0/2"]


def test_step_gflop_counts_forward_and_backward_products() -> None:
    import torch

    from benchmarks.flops import efficiency, gemm_gflops, step_gflop

    layer = torch.nn.Linear(4, 3, bias=False)
    x = torch.randn(2, 4, requires_grad=True)
    # forward 2*(2*4*3) = 48 FLOP; backward: the input's and the weight's gradients, 48 each
    assert step_gflop(lambda: layer(x).sum()) * 1e9 == pytest.approx(144)
    assert gemm_gflops(n=128, repeats=2) > 0
    assert efficiency(2.0, 0.5, 8.0) == "4.0 GF/s, 50 %"


def test_final_passes_score_kept_meshes_and_resume(tmp_path: Path) -> None:
    from benchmarks.bench_final_pass import make_pass, score_passes, write_table

    results, meshes, passes = tmp_path / "results" / "quality.jsonl", tmp_path / "meshes", tmp_path / "fp.jsonl"
    preset = tiny_preset()
    run_quality(preset, [("sphere", "pts1k")], ("3d_only", "3d_knn"), results=results, score=TINY_SCORE,
                log=lambda m: None, mesh_dir=meshes)
    n = score_passes(preset, meshes, [("sphere", "pts1k")], [0], ["3d_only"], ["knn30", "knn30g", "knn5n"], passes,
                     score=TINY_SCORE, grid_results=results, log=lambda m: None)
    got = {r["pass"]: r["f1"] for r in read_records(passes)}
    grid = {r["method"]: r["f1"] for r in read_records(results)}
    assert n == 4 and got["none"] == grid["3d_only"] and got["knn30"] == grid["3d_knn"]  # the grid's own pass
    rec = next(r for r in read_records(passes) if r["pass"] == "knn30g")
    assert rec["n_points"] >= 4 * rec["vertices"] and got["knn30g"] == got["knn30"]  # dense enough: not gated
    from benchmarks.bench_final_pass import GATE_POINTS_PER_VERTEX

    mesh = trimesh.creation.icosphere(subdivisions=4)  # 2,562 vertices against 1,000 points: gated
    cloud = trimesh.creation.icosphere(subdivisions=3).vertices[:1000]
    assert len(cloud) < GATE_POINTS_PER_VERTEX * len(mesh.vertices) and make_pass("knn30g")(mesh, cloud) is mesh
    assert not np.allclose(make_pass("knn30")(mesh, cloud).vertices, mesh.vertices)
    moved = make_pass("knn5n")(mesh, cloud)  # normal-only: each vertex moves along its own normal
    step = moved.vertices - mesh.vertices
    np.testing.assert_allclose(np.cross(step, mesh.vertex_normals), 0, atol=1e-12)
    assert score_passes(preset, meshes, [("sphere", "pts1k")], [0], ["3d_only"], ["knn30"], passes, score=TINY_SCORE,
                        grid_results=results, log=lambda m: None) == 0  # resumed
    write_table(read_records(passes), preset.name, str(tmp_path / "FP.md"), "test")
    assert "| pts1k | 3d_only | 1 |" in (tmp_path / "FP.md").read_text()
    from dhsp_lite.evaluation.smoothing import radius_mean

    ball = make_pass("r1.5")(mesh, cloud)  # the radius mean, its radius in mean edge lengths
    np.testing.assert_array_equal(ball.vertices, radius_mean(mesh, cloud, edges=1.5).vertices)
    assert make_pass("r1.5h")(mesh, cloud) is mesh  # clean points: not heavy noise, unchanged
    dense = trimesh.sample.sample_surface(mesh, 20_000, seed=0)[0]
    noisy = dense + np.random.default_rng(0).normal(0.0, 0.2, dense.shape)  # 10 % of the sphere's side
    np.testing.assert_array_equal(make_pass("r1.5h")(mesh, noisy).vertices, radius_mean(mesh, noisy, 1.5).vertices)
    with pytest.raises(ValueError, match="unknown pass"):
        make_pass("median3")
    with pytest.raises(ValueError, match="unknown pass"):
        make_pass("r0")
    from dhsp_lite.denoise import noise_sigma

    sized = make_pass("s2")(mesh, noisy)  # a ball of twice the noise estimate
    np.testing.assert_array_equal(sized.vertices, radius_mean(mesh, noisy, radius=2 * noise_sigma(noisy)).vertices)
    assert make_pass("s2h")(mesh, cloud) is mesh  # clean: not heavy noise
    quad = make_pass("q2")(mesh, noisy)  # the noise estimated by a quadric fit
    np.testing.assert_array_equal(quad.vertices,
                                  radius_mean(mesh, noisy, radius=2 * noise_sigma(noisy, fit="quadric")).vertices)


def test_texture_bench_takes_the_grids_kept_hybrid_mesh(tmp_path: Path, one_torch_thread) -> None:
    """bench_texture --mesh-dir: the grid's kept (textured, seam-split) hybrid mesh, welded, is the
    mesh the texture bench would fit itself for own geometry: same faces, same positions (at the same
    torch thread count: the grid runs a case on one thread, and two threads round sums differently)."""
    from benchmarks.bench_texture import kept_mesh, own_mesh
    from dhsp_lite.evaluation.conditions import get_condition, load_gt, make_input

    preset, meshes = tiny_preset(), tmp_path / "meshes"
    run_quality(preset, [("sphere", "pts1k")], ("hybrid",), results=tmp_path / "q.jsonl", score=TINY_SCORE,
                log=lambda m: None, mesh_dir=meshes)
    assert kept_mesh(meshes, preset, 1, "sphere", "pts1k") is None  # another seed: not kept
    kept = kept_mesh(meshes, preset, 0, "sphere", "pts1k")
    cloud = make_input(load_gt("sphere"), get_condition("pts1k"), max_points=preset.n_points, seed=0)
    v, f, _, _, norm = own_mesh(cloud, preset, 0)
    assert len(kept.vertices) == len(v) and len(kept.faces) == len(f)
    np.testing.assert_allclose(np.asarray(kept.vertices)[kept.faces], norm.invert(v)[f], atol=1e-9)
    # colour noise leaves the points, and so the fitted mesh, as they were: color10 (capped at the
    # preset's 1,000 points) paints pts1k's kept mesh, the mesh its own cloud fits to
    noisy = make_input(load_gt("sphere"), get_condition("color10"), max_points=preset.n_points, seed=0)
    assert np.array_equal(noisy.points, cloud.points) and not np.allclose(noisy.colors, cloud.colors)
    v2, f2, _, _, norm2 = own_mesh(noisy, preset, 0)
    np.testing.assert_array_equal(f2, f)
    np.testing.assert_allclose(norm2.invert(v2), norm.invert(v), atol=1e-12)
    shared = kept_mesh(meshes, preset, 0, "sphere", "color10")
    np.testing.assert_array_equal(shared.faces, kept.faces)
    np.testing.assert_array_equal(shared.vertices, kept.vertices)
    assert kept_mesh(meshes, preset, 0, "sphere", "noise1") is None  # other points: not shared


def test_texture_bench_keeps_the_mesh_it_fits_and_paints_it_again(tmp_path: Path, one_torch_thread) -> None:
    """bench_texture --mesh-dir without the case's mesh: it fits the mesh, writes it where the grid keeps its
    hybrid meshes, and paints it as it was read back; the next run (another texture setting) reads it and
    paints the same mesh, without fitting."""
    import argparse

    import benchmarks.bench_texture as bt
    from benchmarks.quality import mesh_path
    from dhsp_lite.config import with_changes

    preset, meshes = tiny_preset(), tmp_path / "meshes"
    args = argparse.Namespace(seed=0, size=32, views=2, samples=2000, mesh_dir=meshes)
    gt = bt.load_gt("sphere")
    first = bt.run_case("sphere", gt, "pts1k", "own", [bt.NEAREST], preset, args)
    assert first[0]["mesh"] == "fitted" and first[0]["mesh_seconds"] > 0
    assert mesh_path(meshes, preset.name, 0, "sphere", "pts1k", "hybrid").exists()
    changed = with_changes(preset, {"texture.bake_order": 1})  # a texture-only change: the same mesh
    assert bt.mesh_preset_name(changed) == preset.name
    assert bt.mesh_preset_name(with_changes(preset, {"prior2d.cleanup_steps": 5})) != preset.name
    second = bt.run_case("sphere", gt, "pts1k", "own", [bt.NEAREST], changed, args)
    assert second[0]["mesh"] == "kept" and second[0]["mesh_seconds"] is None
    for key in ("mesh_faces", "mesh_f1", "mesh_cd", "psnr", "color_mae", "mesh_sha"):
        assert first[0][key] == second[0][key], key
    # each own row names the mesh it painted; a row stands for its case only while the kept mesh is that one
    sha = bt.mesh_checksum(bt.kept_mesh(meshes, preset, 0, "sphere", "pts1k"))
    assert first[0]["mesh_sha"] == sha and len(sha) == 12
    assert bt.painted_before({sha}, sha) and bt.painted_before({sha}, None) and bt.painted_before({None}, "other")
    assert not bt.painted_before({sha}, "0" * 12) and not bt.painted_before(None, sha)


def test_same_points_pairs_conditions_that_differ_in_colour_only() -> None:
    from dhsp_lite.evaluation.conditions import same_points

    assert same_points("color10") == ["clean", "color3", "color5"]
    assert same_points("clean") == ["color3", "color5", "color10"]
    assert same_points("clean", max_points=5000) == ["color3", "color5", "color10", "pts5k", "pts10k", "pts20k"]  # 5k each
    assert same_points("noise1") == [] and same_points("pts1k", max_points=5000) == []
    with pytest.raises(ValueError, match="unknown condition"):
        same_points("noise3")


def test_gauge_table_reads_the_inputs_and_marks_where_the_gate_opens() -> None:
    from benchmarks.bench_final_pass import gauge_table
    from dhsp_lite.config import with_changes

    preset = tiny_preset()  # from ci: no heavy-noise pass
    cases = [("sphere", "clean"), ("sphere", "noise10")]
    text = gauge_table(preset, cases, [0, 1], log=lambda m: None)
    assert "| sphere |" in text and "**" not in text
    clean, noisy = (float(cell.split("–")[0].split(" ")[0]) for cell in text.splitlines()[-1].strip("| ").split(" | ")[1:])
    assert clean < 0.2 < noisy  # 1,000 points: a low reading even at 10 % noise, but above the clean one
    opened = with_changes(preset, {"prior2d.denoise_gauge": 0.2})
    assert text.count("**") == 0 and gauge_table(opened, cases, [0], log=lambda m: None).count("**") == 2
    clean_cell, noisy_cell = text.splitlines()[-1].strip("| ").split(" | ")[1:]
    assert "/" not in clean_cell  # the gauge below the wider mean's gate: no wall ratio read
    assert "*" not in noisy_cell  # 1,000 points: too sparse for a wall ratio (nan), the wider mean does not run
    import dataclasses

    dense = dataclasses.replace(preset, n_points=25_000)  # 2 % noise at 25k points reads about 0.52
    cell = gauge_table(dense, [("sphere", "noise2")], [0], log=lambda m: None).splitlines()[-1].split(" | ")[1]
    gauge, walls = cell.split(" / ")
    walls = walls.strip(" |")
    assert float(gauge) >= 0.5 and walls.startswith("*") and float(walls.strip("*")) < 0.85  # no wall: it runs


def test_texture_bench_ceiling_paints_the_ground_truths_own_colours(monkeypatch: pytest.MonkeyPatch) -> None:
    """The ceiling colouring (GT colours baked into the mesh's atlas) beats the points' own colours
    on the same mesh by far, and is what it says: on the GT geometry its error is the texture
    resolution's only."""
    import benchmarks.bench_texture as bt
    from dhsp_lite.config import load_preset
    from dhsp_lite.evaluation.conditions import get_condition, make_input
    from dhsp_lite.evaluation.render import color_error

    monkeypatch.setattr(bt, "CEILING_SAMPLES", 200_000)
    gt = bt.load_gt("star")
    preset = load_preset("ci")
    v, f = bt.paint_mesh(gt, preset.prior3d.stage_faces[-1])
    cloud = make_input(gt, get_condition("pts5k"), max_points=preset.n_points, seed=0)
    ceiling = bt.ceiling_mesh(gt, v, f, lambda x: x, preset.texture)
    nearest = bt.vertex_colored_mesh(v, f, bt.nearest_point_colors(v, cloud.points, cloud.colors))
    err_ceiling, err_nearest = color_error(ceiling, gt, n_samples=20_000)["mae"], color_error(nearest, gt, n_samples=20_000)["mae"]
    assert err_ceiling < 0.6 * err_nearest, (err_ceiling, err_nearest)
    key = json.loads(bt.settings_key(bt.CEILING, preset, "gt"))
    assert key["texture"] == {"resolution": preset.texture.resolution, "padding": preset.texture.padding,
                              "gutter": preset.texture.gutter, "bake_texels": preset.texture.bake_texels,
                              "samples": 200_000}  # the ceiling paints the bake's image: its side reads bake_texels


def test_texture_bench_own_rows_stay_comparable_when_a_setting_is_added_at_its_no_op_value() -> None:
    """An `own`-geometry row keys on the whole preset; a setting added later (``prior3d.start_project``,
    ``prior2d.warm_cleanup``) at the value that does what the code did before must not make the row
    stale, and a real change of the mesh's settings must."""
    import dataclasses

    import benchmarks.bench_texture as bt
    from dhsp_lite.config import load_preset, with_changes

    preset = load_preset("ci")
    now = json.loads(bt.settings_key(bt.NEAREST, preset, "own"))
    stored = json.loads(json.dumps(now))
    for stage, name in (("prior3d", "start_project"), ("prior2d", "warm_cleanup"), ("prior3d", "start_smooth"),
                        ("prior2d", "average"), ("prior2d", "heavy_average")):
        stored["preset"][stage].pop(name, None)  # a row stored before the setting existed
    current = bt.settings_key(bt.NEAREST, preset, "own")
    assert bt.comparable(json.dumps(stored), bt.NEAREST) == bt.comparable(current, bt.NEAREST)
    changed = bt.settings_key(bt.NEAREST, with_changes(preset, {"prior2d.cleanup_steps": 10}), "own")
    assert bt.comparable(json.dumps(stored), bt.NEAREST) != bt.comparable(changed, bt.NEAREST)
    on = bt.settings_key(bt.NEAREST, dataclasses.replace(preset, prior3d=dataclasses.replace(preset.prior3d, start_project=3)),
                         "own")
    assert bt.comparable(json.dumps(stored), bt.NEAREST) != bt.comparable(on, bt.NEAREST)
    remesh = bt.settings_key(bt.NEAREST, with_changes(preset, {"prior3d.remesh": "subdivide"}), "own")
    assert bt.comparable(json.dumps(stored), bt.NEAREST) != bt.comparable(remesh, bt.NEAREST)


def test_texture_page_still_shows_the_committed_rows_of_both_presets_on_both_geometries() -> None:
    """A setting added to a config without its no-op value in the resume key's ``*_BEFORE`` tables makes
    every stored row of the presets look stale, and the page drops whole blocks on its next rebuild
    (it happened with ``prior2d.average``). The committed rows must keep showing under ``ci`` and
    ``default``, on the ground truth and on the pipeline's own meshes."""
    import benchmarks.bench_texture as bt
    from dhsp_lite.config import load_preset

    shown = bt.current_rows(read_records(Path(__file__).parents[1] / bt.ROWS), load_preset("default"))
    for preset in ("ci", "default"):
        for geometry in ("gt", "own"):
            methods = {r["method"] for r in shown if r["preset"] == preset and r["geometry"] == geometry}
            assert {bt.TEXTURE, bt.NEAREST} <= methods, (preset, geometry, sorted(methods))


def test_texture_page_rebuilt_from_the_committed_rows_keeps_every_block_of_the_committed_page() -> None:
    """A preset change that makes stored rows look stale (a new mesh setting of ``default``) drops every
    block whose rows were measured under the old value, on the next rebuild, unless those rows are
    relabelled with the old value (``default[...;texture.refine_fit=plane]``). Rebuilding the page from
    the committed rows must show the committed page's blocks, every one."""
    import re

    import benchmarks.bench_texture as bt
    from dhsp_lite.config import load_preset

    root = Path(__file__).parents[1]
    page = (root / "docs" / "TEXTURE_RESULTS.md").read_text()
    committed = set(re.findall(r"^### (.+)$", page.split("<!-- notes below")[0], flags=re.M))
    rebuilt = set(re.findall(r"^### (.+)$", bt.markdown(bt.current_rows(read_records(root / bt.ROWS),
                                                                         load_preset("default")), {}), flags=re.M))
    assert committed and committed <= rebuilt, sorted(committed - rebuilt)


def test_texture_bench_keys_on_the_gate_floor_only_where_it_acts() -> None:
    """``texture.plain_gate_points`` came after rows made with the gate and no floor: at 25k points the
    floor does not act and those rows stay current; at 5k points it does, and they are stale."""
    import benchmarks.bench_texture as bt
    from dhsp_lite.config import load_preset, with_changes

    preset = load_preset("default")
    assert preset.texture.plain_gate is not None and 5000 < preset.texture.plain_gate_points <= 25000
    current = bt.settings_key(bt.TEXTURE, preset, "gt")
    stored = json.loads(current)
    stored["texture"].pop("plain_gate_points")  # a row made before the floor existed: no floor
    for condition, same in (("clean", True), ("color10", True), ("pts5k", False)):
        assert (bt.comparable(json.dumps(stored), bt.TEXTURE, condition) == bt.comparable(current, bt.TEXTURE, condition)) is same
    no_floor = bt.settings_key(bt.TEXTURE, with_changes(preset, {"texture.plain_gate_points": 0}), "gt")
    assert bt.comparable(json.dumps(stored), bt.TEXTURE, "pts5k") == bt.comparable(no_floor, bt.TEXTURE, "pts5k")
    # two floors above the cloud's points decide the same: rows made under either stay current
    lower = bt.settings_key(bt.TEXTURE, with_changes(preset, {"texture.plain_gate_points": 10000}), "gt")
    assert bt.comparable(lower, bt.TEXTURE, "pts5k") == bt.comparable(current, bt.TEXTURE, "pts5k")
    # without the gate the floor is never read
    off = bt.settings_key(bt.TEXTURE, with_changes(preset, {"texture.plain_gate": "none"}), "gt")
    off_other = bt.settings_key(bt.TEXTURE, with_changes(preset, {"texture.plain_gate": "none",
                                                                  "texture.plain_gate_points": 500}), "gt")
    assert bt.comparable(off, bt.TEXTURE, "pts5k") == bt.comparable(off_other, bt.TEXTURE, "pts5k")


def test_texture_bench_rows_without_a_contest_do_not_key_on_the_contests_mix() -> None:
    """``texture.mix_weights`` is read by the ``auto`` contest only: a row whose case held none (the colour gate
    kept the bake, ``plain_skipped``) stays current when the weights change; a row with a contest does not."""
    import benchmarks.bench_texture as bt
    from dhsp_lite.config import load_preset, with_changes

    preset = load_preset("default")
    assert preset.texture.start == "auto" and preset.texture.mix_weights is not None
    current = bt.settings_key(bt.TEXTURE, preset, "gt")
    before = bt.settings_key(bt.TEXTURE, with_changes(preset, {"texture.mix_weights": "none"}), "gt")
    assert "mix_weights" in json.loads(current)["texture"] and "mix_weights" not in json.loads(before)["texture"]
    assert bt.comparable(before, bt.TEXTURE, "clean", contest=False) == bt.comparable(current, bt.TEXTURE, "clean", contest=False)
    assert bt.comparable(before, bt.TEXTURE, "pts5k") != bt.comparable(current, bt.TEXTURE, "pts5k")
    # the plain DIP alone and the bake alone read no contest
    for method in (bt.PLAIN, bt.BAKE):
        assert bt.comparable(bt.settings_key(method, preset, "gt"), method) == bt.comparable(
            bt.settings_key(method, with_changes(preset, {"texture.mix_weights": "none"}), "gt"), method)
    # a start without a contest does not read it either
    baked = with_changes(preset, {"texture.start": "baked"})
    assert bt.comparable(bt.settings_key(bt.TEXTURE, baked, "gt"), bt.TEXTURE, "pts5k") == bt.comparable(
        bt.settings_key(bt.TEXTURE, with_changes(baked, {"texture.mix_weights": "none"}), "gt"), bt.TEXTURE, "pts5k")
    ci = with_changes(load_preset("ci"), {"texture.mix_weights": "0.25,0.5"})
    assert ci.texture.mix_weights == (0.25, 0.5) and ci.name == "ci[texture.mix_weights=0.25,0.5]"


def test_texture_bench_rows_whose_contest_kept_no_mix_do_not_key_on_the_mix_refit() -> None:
    """``texture.mix_refit`` acts only where a mix won (the row's ``start`` is ``"mix"``): a row whose contest kept
    the bake or the plain DIP, or that held none, stays current when it changes; a row that kept a mix does not."""
    import benchmarks.bench_texture as bt
    from dhsp_lite.config import load_preset, with_changes

    preset = load_preset("default")
    assert preset.texture.mix_refit and preset.texture.mix_weights is not None
    current = bt.settings_key(bt.TEXTURE, preset, "gt")
    before = bt.settings_key(bt.TEXTURE, with_changes(preset, {"texture.mix_refit": "false"}), "gt")
    assert json.loads(current)["texture"]["mix_refit"] is True and "mix_refit" not in json.loads(before)["texture"]
    assert bt.comparable(before, bt.TEXTURE, "pts5k", mixed=False) == bt.comparable(current, bt.TEXTURE, "pts5k", mixed=False)
    assert bt.comparable(before, bt.TEXTURE, "clean", contest=False) == bt.comparable(current, bt.TEXTURE, "clean", contest=False)
    assert bt.comparable(before, bt.TEXTURE, "pts5k") != bt.comparable(current, bt.TEXTURE, "pts5k")
    # the page: a stored row of the old setting is shown under today's default unless it kept a mix
    row = {"preset": "default", "settings": before, "method": bt.TEXTURE, "condition": "pts5k", "geometry": "gt",
           "shape": "blob", "seed": 0, "plain_skipped": False}
    assert bt.current_rows([{**row, "start": "baked"}], preset) and not bt.current_rows([{**row, "start": "mix"}], preset)


def test_texture_bench_own_rows_of_noise_free_inputs_do_not_key_on_the_wider_knn_mean() -> None:
    """The default's wider kNN mean (``prior2d.wide_knn``) is gated on the noise gauge and never runs on a
    noise-free input: rows stored before it existed stay current there, and only there."""
    import benchmarks.bench_texture as bt
    from dhsp_lite.config import load_preset, with_changes

    preset = load_preset("default")
    assert preset.prior2d.wide_knn is not None
    stored = json.loads(bt.settings_key(bt.NEAREST, preset, "own"))
    stored["preset"]["prior2d"].pop("wide_knn")  # a row made before the setting existed
    current = bt.settings_key(bt.NEAREST, preset, "own")
    assert set(bt.DEFAULT_CONDITIONS) <= set(bt.WIDE_KNN_SHUT) <= set(bt.CONDITIONS)
    for condition in bt.WIDE_KNN_SHUT:
        assert bt.comparable(json.dumps(stored), bt.NEAREST, condition) == bt.comparable(current, bt.NEAREST, condition)
    assert bt.comparable(json.dumps(stored), bt.NEAREST, "noise2") != bt.comparable(current, bt.NEAREST, "noise2")
    # pts10k: not shown to keep the gate shut, and no own rows of it were made before the setting
    assert bt.comparable(json.dumps(stored), bt.NEAREST, "pts10k") != bt.comparable(current, bt.NEAREST, "pts10k")
    other = bt.settings_key(bt.NEAREST, with_changes(preset, {"prior2d.final_knn": 20}), "own")
    assert bt.comparable(json.dumps(stored), bt.NEAREST, "clean") != bt.comparable(other, bt.NEAREST, "clean")


def test_texture_bench_page_keeps_rows_another_process_wrote(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two bench_texture runs sharing one rows file: each writes the page from the file as it is when
    it writes, so a row the other run appended meanwhile stays on the page (it used to vanish until
    ``--report``, each run tabulating only the rows it had read at its start)."""
    import benchmarks.bench_texture as bt
    from benchmarks.records import append_record, stamp
    from dhsp_lite.config import load_preset

    rows_path, page = tmp_path / "rows.jsonl", tmp_path / "page.md"
    preset = load_preset("ci")

    def row(shape: str) -> dict:
        return {"shape": shape, "condition": "pts5k", "geometry": "gt", "method": bt.NEAREST, "preset": "ci",
                "seed": 0, **stamp("test"), "color_mae": 0.1, "psnr": 20.0, "ssim": 0.5, "seconds": 0.0,
                "settings": bt.settings_key(bt.NEAREST, preset, "gt")}

    def fake_case(name, gt, condition, geometry, methods, preset, args):
        append_record(rows_path, row("torus"))  # the other process, while this one measures
        return [{k: v for k, v in row(name).items() if k not in ("preset", "seed", "settings", "date", "command")}]

    monkeypatch.setattr(bt, "run_case", fake_case)
    bt.main(["--preset", "ci", "--shapes", "star", "--conditions", "pts5k", "--methods", bt.NEAREST,
             "--out", str(page), "--rows", str(rows_path)])
    text = page.read_text()
    assert "| star |" in text and "| torus |" in text
    assert len(read_records(rows_path)) == 2


def test_texture_bench_page_tabulates_seed_0_only() -> None:
    """A row of another seed (a later run with --seed 1) does not take seed 0's place in the page's tables."""
    import benchmarks.bench_texture as bt
    from benchmarks.records import stamp

    def row(seed: int, psnr: float) -> dict:
        return {"shape": "star", "condition": "pts5k", "geometry": "gt", "method": bt.NEAREST, "preset": "ci",
                "seed": seed, **stamp("test"), "color_mae": 0.1, "psnr": psnr, "ssim": 0.5, "seconds": 0.0}

    text = bt.markdown([row(0, 20.25), row(1, 31.75)], {})
    assert "20.25" in text and "31.75" not in text


def test_convergence_bench_scores_every_snapshot_and_resumes(tmp_path: Path, one_torch_thread) -> None:
    import dataclasses

    import benchmarks.bench_convergence as conv

    tiny = tiny_preset()
    preset = dataclasses.replace(tiny, prior3d=dataclasses.replace(tiny.prior3d, stage_steps=(4,)))
    rows = conv.run_case("sphere/clean", preset, seed=0, every=2)
    assert [(r["stage"], r["step"]) for r in rows] == [(0, 0), (0, 2), (0, 4)]
    assert rows[0]["loss"] is None and all(r["loss"] > 0 for r in rows[1:])
    assert all(0.0 <= r["f1"] <= 100.0 and r["cd"] > 0 for r in rows)
    text = conv.tables(rows)
    assert "Stage 0 (" in text and "sphere/clean" in text and "Summary" in text
    with pytest.raises(ValueError, match="shape/condition"):
        conv.run_case("sphere", preset, seed=0, every=2)


def test_convergence_bench_cli_resumes_from_its_rows(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import benchmarks.bench_convergence as conv

    calls = []

    def fake(case, preset, seed, every):
        calls.append(case)
        return [{"case": case, "shape": case.split("/")[0], "condition": case.split("/")[1], "method": "prior3d",
                 "preset": preset.name, "seed": seed, "every": every, "stage": 0, "step": s, "faces": 10,
                 "f1": 50.0 + s, "cd": 0.01, "loss": None if s == 0 else 1e-4, "seconds": 1.0} for s in (0, 5, 10)]

    monkeypatch.setattr(conv, "run_case", fake)
    rows = tmp_path / "conv.jsonl"
    args = ["--cases", "blob/clean", "--preset", "ci", "--every", "5", "--rows", str(rows)]
    assert conv.main(args) == 0
    assert conv.main(["--cases", "blob/clean", "star/clean", *args[2:]]) == 0
    assert calls == ["blob/clean", "star/clean"]  # the blob was not fitted twice
    assert len(read_records(rows)) == 6
    out = tmp_path / "conv.md"
    assert conv.main(["--cases", "blob/clean", "--preset", "ci", "ci[prior3d.remesh=subdivide]", *args[4:],
                      "--out", str(out)]) == 0
    assert calls == ["blob/clean", "star/clean", "blob/clean"]  # only the new preset's case was fitted
    text = out.read_text()
    assert "| blob/clean ci |" in text and "| blob/clean ci[prior3d.remesh=subdivide] |" in text
    with pytest.raises(ValueError, match="--every"):
        conv.main(["--cases", "blob/clean", "--every", "0", "--rows", str(rows)])


def test_plateau_stop_ends_at_the_first_window_that_barely_falls() -> None:
    from benchmarks.bench_convergence import plateau_stop

    curve = [(0, None, 10.0), (5, 10.0, 20.0), (10, 5.0, 30.0), (15, 4.99, 31.0), (20, 1.0, 40.0)]
    assert plateau_stop(curve, 0.01) == (15, 31.0)  # 5.0 -> 4.99 fell by 0.2 %
    assert plateau_stop(curve, 0.001) == (20, 40.0)  # never that flat: the stage's end
    assert plateau_stop([(0, None, 1.0), (5, 2.0, 2.0), (10, 2.5, 3.0)], 0.01) == (10, 3.0)  # a rise stops too


def test_colour_floor_scores_the_colourings_of_one_mesh_and_finds_the_texture_row_of_that_mesh(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """bench_colour_floor: the vertex colours score as color_error scores them, the nearest point is the
    Voronoi colouring, the oracle width is at least as good as both estimators it ranges over, and a
    texture row is taken only for the same case (and, on own geometry, the same mesh)."""
    import argparse

    import benchmarks.bench_colour_floor as floor
    from dhsp_lite.evaluation.conditions import get_condition, make_input

    monkeypatch.setattr(floor, "SAMPLES", 20_000)
    args = argparse.Namespace(preset="ci", seed=0, mesh_dir=None)
    row = floor.run_case("star", "pts5k", "gt", args)
    assert row["points"] == 5000 and row["mesh_sha"] is None
    assert row["best width"] <= min(row["nearest"], row["bake"]) + 1e-15
    assert 0 < row["nearest"] < row["vertex"]  # on star at 5k points, as bench_texture's rows show
    # the vertex colouring's error is color_error's on the same mesh and samples
    gt = floor._colored_gt("star")[0]
    preset = floor.load_preset("ci")
    cloud = make_input(gt, get_condition("pts5k"), max_points=preset.n_points, seed=0)
    v, f = floor.paint_mesh(gt, preset.prior3d.stage_faces[-1])
    _, _, norm = floor.prepare_input(cloud, preset.n_points, 0)
    vn = norm.apply(v)
    from dhsp_lite.evaluation.render import color_error

    points = norm.apply(np.asarray(cloud.points))
    mesh = floor.vertex_colored_mesh(norm.invert(vn), f, floor.nearest_point_colors(vn, points, cloud.colors))
    assert row["vertex"] == pytest.approx(color_error(mesh, gt, n_samples=20_000, seed=0)["mae"], rel=1e-9)
    rows = [{"method": "texture", "preset": "ci", "seed": 0, "shape": "star", "geometry": "gt", "condition": "pts5k",
             "color_mae": 0.5},
            {"method": "texture", "preset": "ci", "seed": 0, "shape": "star", "geometry": "own", "condition": "pts5k",
             "color_mae": 0.25, "mesh_sha": "abc"}]
    assert floor.texture_error(rows, row, "ci", 0) == 0.5
    assert floor.texture_error(rows, {**row, "geometry": "own", "mesh_sha": "abc"}, "ci", 0) == 0.25
    assert floor.texture_error(rows, {**row, "geometry": "own", "mesh_sha": "other"}, "ci", 0) is None
    assert floor.texture_error(rows, row, "default", 0) is None
    older = {**rows[1], "mesh_sha": None, "color_mae": 0.125}  # made before the rows kept checksums
    assert floor.texture_error([older], {**row, "geometry": "own", "mesh_sha": "abc"}, "ci", 0) == 0.125


def _fake_checkout(root: Path, with_changes: bool) -> Path:
    """A checkout whose ``dhsp_lite.cli.main`` writes a report naming the preset it loaded."""
    pkg = root / "dhsp_lite"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    config = "def load_preset(name=None):\n    return {'name': name}\n"
    if with_changes:
        config += "def with_changes(preset, changes):\n    return {**preset, **changes}\n"
    (pkg / "config.py").write_text(config)
    (pkg / "cli.py").write_text(
        "import json, sys\nfrom pathlib import Path\nfrom dhsp_lite.config import load_preset\n"
        "def main(argv):\n    out = Path(argv[argv.index('-o') + 1]); out.mkdir(parents=True)\n"
        "    preset = sys.modules[__name__].load_preset(argv[argv.index('--preset') + 1])\n"
        "    (out / 'report.json').write_text(json.dumps(preset))\n    return 0\n"
    )
    return root


def test_pipeline_bench_runs_a_before_checkout_that_has_no_with_changes(tmp_path) -> None:
    # --before names older code; the child must not import what only newer code has unless a variant asks
    from benchmarks.bench_pipeline import run_case

    old = _fake_checkout(tmp_path / "old", with_changes=False)
    report, peak = run_case(tmp_path / "in.ply", tmp_path / "out_old", "ci", [], code=old)
    assert report == {"name": "ci"} and peak > 0
    new = _fake_checkout(tmp_path / "new", with_changes=True)
    report, _ = run_case(tmp_path / "in.ply", tmp_path / "out_new", "ci", [], code=new, changes={"seed": "3"})
    assert report == {"name": "ci", "seed": "3"}
    with pytest.raises(RuntimeError, match="with_changes"):  # a variant on code without it says so
        run_case(tmp_path / "in.ply", tmp_path / "out_bad", "ci", [], code=old, changes={"seed": "3"})
