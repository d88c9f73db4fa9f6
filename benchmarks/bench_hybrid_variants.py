"""Compare 2D-prior settings of the hybrid loop from one shared 3D-prior start.

For each case (shape/condition of :mod:`dhsp_lite.evaluation.conditions`) the 3D prior
(stage 0 of the pipeline, the ``default`` preset unless ``--preset``) runs once;
then every variant runs the ``iterations`` 3D <-> 2D alternations from a copy of
that state, exactly as the pipeline's ``hybrid1..K`` stages (same stage seeds).
A variant is ``3d`` (the 2D step off: the 3D-only ablation), ``base`` (the
preset as it is) or ``+``-joined ``Prior2DConfig`` overrides such as
``max_move=1`` or ``resolution=128+steps=400``. After every 2D step and every
3D cleanup the mesh is scored (F@1 %, Chamfer; ``docs/EVALUATION.md`` scoring with
100k samples), so the table shows where a variant gains or loses.

Usage::

    python -m benchmarks.bench_hybrid_variants --cases blob/pts1k,table/pts1k --variants 3d,base,max_move=1
    python -m benchmarks.bench_hybrid_variants --report     # rewrite docs/HYBRID_VARIANTS.md only

Records go to ``docs/results/hybrid_variants.jsonl`` (a case/variant already
there is skipped), the table to ``docs/HYBRID_VARIANTS.md`` (notes below the
marker are kept). Stage-0 states are cached in ``--cache`` (default
``/tmp/dhsp_variants``) so adding a variant later does not refit the 3D prior.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import datetime as _dt
import time
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from benchmarks.records import ROOT, append_record, read_records, shown_command, stamp
from dhsp_lite.config import Preset, load_preset, set_seed
from dhsp_lite.evaluation.conditions import get_condition, load_gt, make_input
from dhsp_lite.evaluation.metrics import geometry_metrics
from dhsp_lite.evaluation.tables import fmt, markdown_table, write_keeping_notes
from dhsp_lite.pipeline import RunSettings, State, prepare_input, result_mesh, run_stages, stage_seed
from dhsp_lite.prior2d.hybrid import hybrid_iteration

RECORDS = ROOT / "docs" / "results" / "hybrid_variants.jsonl"
DOC = ROOT / "docs" / "HYBRID_VARIANTS.md"


def parse_variant(text: str, preset: Preset) -> tuple[bool, Preset]:
    """``3d`` / ``base`` / ``key=value+key=value`` -> (2D step on, preset with the overrides).

    Raises:
        ValueError: an unknown ``Prior2DConfig`` field or an unparsable value.
    """
    if text == "3d":
        return False, preset
    if text == "base":
        return True, preset
    changes: dict = {}
    fields = {f.name for f in dataclasses.fields(preset.prior2d)}
    for part in text.split("+"):
        key, sep, value = part.partition("=")
        if not sep or key not in fields:
            raise ValueError(f"variant part {part!r}: expected key=value with key in {sorted(fields)}")
        current = getattr(preset.prior2d, key)
        if value == "None":
            changes[key] = None
        elif isinstance(current, bool):
            changes[key] = value.lower() in ("1", "true", "yes")
        elif isinstance(current, int):
            changes[key] = int(value)
        elif isinstance(current, float) or current is None:
            changes[key] = float(value)
        else:
            changes[key] = value
    return True, dataclasses.replace(preset, prior2d=dataclasses.replace(preset.prior2d, **changes))


def stage0(shape: str, condition: str, preset: Preset, seed: int, cache: Path) -> tuple[State, object, float]:
    """The pipeline's 3D-prior stage on the case's input (cached), its normalisation and seconds."""
    pc = make_input(load_gt(shape), get_condition(condition), max_points=preset.n_points, seed=seed)
    set_seed(seed)
    points, _, norm = prepare_input(pc, preset.n_points, seed)
    path = cache / f"{shape}_{condition}_{preset.name}_s{seed}.npz"
    if path.exists():
        state = State.load(path)
        return state, norm, float(state.log[0]["seconds"])
    settings = RunSettings(preset=preset, device="cpu", seed=seed, texture=False)
    state = run_stages(State(points=points, colors=None), settings, until=1, progress=False)
    cache.mkdir(parents=True, exist_ok=True)
    state.save(path)
    return state, norm, float(state.log[0]["seconds"])


def run_variant(state: State, norm, gt, preset: Preset, prior2d: bool, seed: int) -> dict:
    """The K hybrid iterations from a copy of ``state``, scored after each 2D step and cleanup."""

    def score(vertices: np.ndarray, faces: np.ndarray) -> tuple[float, float]:
        st = State(points=state.points, colors=None, vertices=vertices, faces=faces)
        m = geometry_metrics(result_mesh(st, norm), gt, n_samples=100_000, emd_samples=500, seed=seed)
        return float(m["f1"]), float(m["cd"])

    st = copy.deepcopy(state)
    iters = []
    t0 = time.perf_counter()
    for k in range(1, preset.prior2d.iterations + 1):
        set_seed(stage_seed(seed, k))
        out = hybrid_iteration(st.vertices, st.faces, st.points, preset, prior2d=prior2d,
                               device="cpu", seed=stage_seed(seed, k), progress=False)
        row: dict = {}
        if out.after_2d is not None:
            row["f1_2d"], row["cd_2d"] = score(*out.after_2d)
            row["moves_undone"] = out.record.get("moves_undone", 0)
            if len(out.after_2d[0]) == len(st.vertices):
                row["max_move"] = float(np.linalg.norm(out.after_2d[0] - st.vertices, axis=1).max())
        st.vertices, st.faces = out.vertices, out.faces
        row["f1"], row["cd"] = score(st.vertices, st.faces)
        iters.append(row)
    return {"iterations": iters, "f1": iters[-1]["f1"], "cd": iters[-1]["cd"],
            "seconds": time.perf_counter() - t0}


def report(records: list[dict]) -> str:
    """The markdown table of all records, one row per case and variant."""
    rows = []
    for r in records:
        its = r["iterations"]
        per_iter = " → ".join(
            (f"{fmt(i['f1_2d'], 4)}/{fmt(i['f1'], 4)}" if "f1_2d" in i else fmt(i["f1"], 4)) for i in its
        )
        undone = sum(i.get("moves_undone", 0) for i in its)
        spike = max((i.get("max_move", 0.0) for i in its), default=0.0)
        rows.append([r["shape"], r["condition"], r["method"], r["seed"], r["f1_start"], per_iter, r["f1"], r["cd"],
                     spike if any("max_move" in i for i in its) else None, undone, r["seconds"]])
    header = ["shape", "condition", "variant", "seed", "F@1 start", "F@1 per iteration (after 2D / after cleanup)",
              "F@1 end", "CD end", "largest 2D move", "vertices kept", "s"]
    first = records[0] if records else {}
    return "\n".join([
        "# Hybrid loop: 2D-prior variants from one 3D start", "",
        f"Generated {_dt.date.today().isoformat()} by `python -m benchmarks.bench_hybrid_variants --report` "
        f"from `docs/results/hybrid_variants.jsonl` ({len(records)} records; preset `{first.get('preset', '-')}`, "
        f"{first.get('cpu_model', '-')}, {first.get('torch_threads', '-')} torch thread(s)).", "",
        "Every variant of a case starts from the same stage-0 mesh (`F@1 start`) and runs the preset's "
        "3D ↔ 2D iterations; `3d` is the 3D-only ablation (cleanups only), `base` the preset unchanged. "
        "F@1 % and Chamfer after the 2D step / after the 3D cleanup of each iteration. `largest 2D move` is "
        "the longest vertex move of any 2D step (unit frame: the input's longest side is 1); `vertices kept` "
        "counts the vertices `max_move` left in place (no copy within the limit), over all iterations.", "",
        markdown_table(header, rows, 4), "",
    ])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", default="blob/pts1k", help="comma-separated shape/condition pairs")
    parser.add_argument("--variants", default="3d,base,max_move=1", help="comma-separated variants")
    parser.add_argument("--preset", default="default")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--cache", type=Path, default=Path("/tmp/dhsp_variants"))
    parser.add_argument("--report", action="store_true", help="only rewrite the markdown from the records")
    args = parser.parse_args(argv)
    if not args.report:
        torch.set_num_threads(args.threads)
        preset = load_preset(args.preset)
        cases = [tuple(c.split("/")) for c in args.cases.split(",")]
        if any(len(c) != 2 for c in cases):
            raise ValueError(f"--cases must be shape/condition pairs, got {args.cases!r}")
        variants = [(v, *parse_variant(v, preset)) for v in args.variants.split(",")]
        done = {(r["shape"], r["condition"], r["method"], r["preset"], r["seed"]) for r in read_records(RECORDS)}
        command = shown_command("python -m benchmarks.bench_hybrid_variants", argv)
        for shape, condition in cases:
            todo = [v for v in variants if (shape, condition, v[0], preset.name, args.seed) not in done]
            if not todo:
                continue
            gt = load_gt(shape)
            state, norm, s0 = stage0(shape, condition, preset, args.seed, args.cache)
            f_start = geometry_metrics(result_mesh(state, norm), gt, n_samples=100_000, emd_samples=500,
                                       seed=args.seed)["f1"]
            for name, prior2d, vpreset in tqdm(todo, desc=f"{shape}/{condition}"):
                rec = run_variant(state, norm, gt, vpreset, prior2d, args.seed)
                rec = {"shape": shape, "condition": condition, "preset": preset.name, "seed": args.seed,
                       "method": name, **stamp(command), **rec, "f1_start": float(f_start), "stage0_seconds": s0}
                append_record(RECORDS, rec)
                print(f"{shape}/{condition} {name}: F@1 {f_start:.2f} -> {rec['f1']:.2f}", flush=True)
    text = report(read_records(RECORDS))
    write_keeping_notes(DOC, text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
