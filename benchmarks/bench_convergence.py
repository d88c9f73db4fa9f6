"""How far the 3D prior's fit has come at each step: F@1 of its mesh every N steps, beside its loss.

Issue 17 asks whether a fit could stop "when its loss has converged instead of at a fixed count".
This benchmark fits the preset's 3D prior (:func:`dhsp_lite.prior3d.fit.fit_prior3d`, the call the
pipeline's stage 0 makes, with its input prepared the same way) to grid cases and scores the mesh
every ``--every`` steps of every stage (``snapshot_every``) against the ground truth, as the quality
grid scores its meshes (:func:`dhsp_lite.evaluation.metrics.geometry_metrics`, 100k samples, no
EMD). Beside each snapshot it prints the mean loss of the ``--every`` steps that end there, so the
two curves can be read together: where F@1 stops rising, and whether the loss says so.

Rows are appended to ``--rows`` (JSON lines, one per snapshot) as each case finishes, and a case
already there is not fitted again: an interrupted run resumes.

Usage::

    python -m benchmarks.bench_convergence --cases star/noise2 blob/pts1k [--preset default ...]
        [--every 25] [--threads 1] [--rows docs/results/convergence.jsonl] [--out docs/CONVERGENCE.md]
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np
import torch
import trimesh
from tqdm.auto import tqdm

from benchmarks.records import append_record, read_records, shown_command, stamp
from dhsp_lite.config import Preset, preset_from_name, set_seed
from dhsp_lite.evaluation.conditions import get_condition, load_gt, make_input
from dhsp_lite.evaluation.metrics import geometry_metrics
from dhsp_lite.evaluation.tables import markdown_table, write_keeping_notes
from dhsp_lite.pipeline import prepare_input
from dhsp_lite.prior3d.fit import fit_prior3d

DEFAULT_ROWS = Path("docs/results/convergence.jsonl")


def run_case(case: str, preset: Preset, seed: int, every: int) -> list[dict]:
    """Fit one ``shape/condition`` case and score its mesh every ``every`` steps of each stage.

    Args:
        case: ``shape/condition`` (names of :mod:`dhsp_lite.evaluation.conditions`).
        preset: whose ``n_points`` and ``prior3d`` settings are fitted.
        seed: seed of the input sampling and of the fit.
        every: score the mesh every this many steps of a stage (and at its start and end).

    Returns:
        One dict per snapshot: ``case`` (and its ``shape``, ``condition``), ``stage``, ``step`` (steps done in that stage), ``f1``,
        ``cd``, ``loss`` (mean loss of the ``every`` steps before the snapshot; None at step 0) and
        the fit's ``seconds``.

    Raises:
        ValueError: a case not written ``shape/condition``, or an unknown shape or condition.
    """
    shape, sep, condition = case.partition("/")
    if not sep or not shape or not condition:
        raise ValueError(f"a case is written shape/condition, got {case!r}")
    gt = load_gt(shape)
    cloud = make_input(gt, get_condition(condition), max_points=preset.n_points, seed=seed)
    set_seed(seed)
    points, _, norm = prepare_input(cloud, preset.n_points, seed)
    result = fit_prior3d(points, preset.prior3d, seed=seed, progress=True, snapshot_every=every)
    losses: dict[int, list[float]] = {}
    for h in result.history:
        losses.setdefault(h["stage"], []).append(h["loss"])
    rows = []
    for stage, step, vertices, faces in result.snapshots:
        mesh = norm.invert_mesh(trimesh.Trimesh(vertices, faces, process=False))
        scores = geometry_metrics(mesh, gt, emd_samples=0, seed=seed)
        window = losses.get(stage, [])[max(step - every, 0):step]
        rows.append({"case": case, "shape": shape, "condition": condition, "method": "prior3d", "preset": preset.name,
                     "seed": seed, "every": every, "stage": stage, "step": step,
                     "faces": int(len(faces)), "f1": scores["f1"], "cd": scores["cd"],
                     "loss": float(np.mean(window)) if window else None, "seconds": result.seconds})
    return rows


def plateau_stop(curve: list[tuple[int, float | None, float]], plateau: float) -> tuple[int, float]:
    """Where a converged-loss rule would end a stage: the first snapshot whose mean loss fell by less than
    ``plateau`` (a fraction) from the snapshot before, or the stage's last one.

    Args:
        curve: ``(step, loss, f1)`` of one stage's snapshots in step order (loss None at step 0).
        plateau: the smallest relative fall of the windowed loss that counts as progress.

    Returns:
        ``(step, f1)`` of that snapshot.
    """
    for (_, before, _), (step, loss, f1) in zip(curve, curve[1:], strict=False):
        if before is not None and loss is not None and (before - loss) < plateau * before:
            return step, f1
    return curve[-1][0], curve[-1][2]


def tables(rows: list[dict], plateau: float = 0.01) -> str:
    """Markdown: per stage, each case's F@1 at every snapshot (its loss below it), then a summary with
    where a converged-loss rule (:func:`plateau_stop` at ``plateau``) would have stopped. A row's
    ``label`` (case and preset), where it has one, names it instead of its ``case``."""
    rows = [{**r, "case": r.get("label") or r["case"]} for r in rows]
    cases = list(dict.fromkeys(r["case"] for r in rows))
    stages = sorted({r["stage"] for r in rows})
    out = []
    for stage in stages:
        steps = sorted({r["step"] for r in rows if r["stage"] == stage})
        body = []
        for case in cases:
            by = {r["step"]: r for r in rows if r["case"] == case and r["stage"] == stage}
            if not by:
                continue
            body.append([case, *(f"{by[s]['f1']:.1f}" if s in by else "" for s in steps)])
            body.append(["  loss ×1e4", *(f"{by[s]['loss'] * 1e4:.2f}" if s in by and by[s]["loss"] else ""
                                          for s in steps)])
        faces = next(r["faces"] for r in rows if r["stage"] == stage)
        out += [f"#### Stage {stage} ({faces} faces): F@1 % after each step count", "",
                markdown_table(["case", *map(str, steps)], body, 1), ""]
    summary = []
    for case in cases:
        mine = [r for r in rows if r["case"] == case]
        cells = [case]
        for stage in stages:
            full = sorted((r["step"], r["loss"], r["f1"]) for r in mine if r["stage"] == stage)
            if not full:
                cells += [""] * (4 + (stage > stages[0]))
                continue
            curve = [(step, f1) for step, _, f1 in full]
            last = curve[-1][1]
            half = min(curve, key=lambda c: abs(c[0] - curve[-1][0] / 2))[1]
            tail = [f for s, f in curve if s >= curve[-1][0] / 2]
            stop, at = plateau_stop(full, plateau)
            if stage > stages[0]:  # what the remesh between the stages kept: this stage's start
                cells.append(f"{curve[0][1]:.1f}")
            cells += [f"{half:.1f}", f"{last:.1f}", f"{statistics.pstdev(tail):.2f}", f"{stop}: {at:.1f}"]
        summary.append(cells)
    head = ["case"]
    for stage in stages:
        if stage > stages[0]:
            head.append(f"stage {stage}: its start (remeshed)")
        head += [f"stage {stage}: F@1 at half the steps", f"stage {stage}: at the end",
                 f"stage {stage}: sd over its second half", f"stage {stage}: {plateau:.0%} loss-plateau stop: step: F@1"]
    out += ["#### Summary", "", markdown_table(head, summary, 1), ""]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_convergence", description=__doc__.splitlines()[0])
    p.add_argument("--cases", nargs="+", required=True, help="shape/condition, e.g. star/noise2")
    p.add_argument("--preset", nargs="+", default=["default"],
                   help="preset names, with changes (default[prior3d.remesh=subdivide]); each runs every case")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--every", type=int, default=25, help="score the mesh every this many steps of a stage")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--plateau", type=float, default=0.01,
                   help="the summary's converged-loss rule: stop once a window's mean loss falls by less than this fraction")
    p.add_argument("--rows", type=Path, default=DEFAULT_ROWS, help="JSON lines of the snapshots (resumes)")
    p.add_argument("--out", default=None, help="also write the tables to this markdown file (keeping its notes)")
    args = p.parse_args(argv)
    if args.every < 1:
        raise ValueError(f"--every must be >= 1, got {args.every}")
    torch.set_num_threads(args.threads)
    presets = [preset_from_name(name) for name in args.preset]
    command = shown_command("python -m benchmarks.bench_convergence", argv)
    stored = read_records(args.rows) if args.rows.exists() else []
    rows = []
    for rank, preset in enumerate(presets):
        done = [r for r in stored if (r["preset"], r["seed"], r["every"]) == (preset.name, args.seed, args.every)]
        for case in tqdm(args.cases, desc=f"cases ({preset.name})"):
            if any(r["case"] == case for r in done):
                continue
            for row in run_case(case, preset, args.seed, args.every):
                row.update(stamp(command))  # its torch_threads say the thread count
                append_record(args.rows, row)
                done.append(row)
        for r in done:
            if r["case"] in args.cases:
                rows.append({**r, "rank": rank,
                             "label": r["case"] if len(presets) == 1 else f"{r['case']} {preset.name}"})
    rows.sort(key=lambda r: (args.cases.index(r["case"]), r["rank"]))  # each case's presets side by side
    dates = sorted(r["date"][:10] for r in rows)
    machines = ", ".join(sorted({f"{r.get('cpu_model', '?')} ({r.get('cpu_capability', '?')}), {r['torch_threads']} thread(s)"
                                 for r in rows if "torch_threads" in r}))
    text = (f"# The 3D prior's convergence: F@1 against its steps\n\n`{command}`"
            + (f"; rows of {dates[0]} to {dates[-1]}, {machines}" if rows else "") + f"\n\n{tables(rows, args.plateau)}")
    print(text)
    if args.out:
        write_keeping_notes(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
