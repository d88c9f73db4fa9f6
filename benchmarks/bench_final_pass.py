"""Score final passes (a kNN mean and its variants) on meshes the quality grid kept, without refitting.

The quality grid run with ``--keep-meshes DIR`` leaves every method's mesh of every case under
``DIR/<preset>/seed<N>/``. This script takes the kept meshes of some base methods (``3d_only``,
``hybrid``), remakes each case's input from its seed (:func:`dhsp_lite.evaluation.conditions.make_input`, the
same points the fit saw), applies each final pass, and scores the result as the grid does
(:func:`dhsp_lite.evaluation.methods.score_config_for`). The base itself is scored again too: it must give
its grid record's F@1 (a check that the kept mesh and the remade input are the ones of the grid).

Passes (``--passes``):

- ``knn<K>``: every vertex to the mean of its K nearest input points (``knn30`` is the grid's
  ``3d_knn`` / ``hybrid_knn``);
- ``knn<K>n``: the same displacement, but only its component along the vertex normal (the
  surface moves toward the points, the triangles do not slide);
- ``knn<K>g``: ``knn<K>`` only where the input has at least 4 points per mesh vertex, else the
  mesh unchanged (the 30-neighbour mean of a sparse cloud reaches across the surface and pulls
  it inside);
- ``r<S>``: every vertex toward the mean of the input points within S mean edge lengths, the
  fraction n / (n + 5) of the way for n points in its ball
  (:func:`dhsp_lite.evaluation.smoothing.radius_mean`; S may be a decimal, ``r1.5``);
- ``r<S>h``: ``r<S>`` only on heavy noise, where the input's
  :func:`~dhsp_lite.denoise.noise_gauge` is at least 0.72, else the mesh unchanged
  (the gauge read ≤ 0.69 at 2 % noise and less and ≥ 0.747 at 5 % and 10 % on 14 shapes and 3
  seeds, ``docs/NOISE_GAUGE.md``; records before 2026-12-18 used 0.75, the same on every kept mesh,
  whose inputs read ≥ 0.79);
- ``s<C>`` / ``s<C>h``: the radius mean with a ball of C × the noise estimate
  :func:`~dhsp_lite.denoise.noise_sigma` (the radius follows the noise, not the mesh),
  ungated / only on heavy noise.
- ``q<C>`` / ``q<C>h``: as ``s<C>``, the noise estimated with ``noise_sigma(fit="quadric")`` (the
  thickness of a quadratic fit, without the curvature a plane fit counts as noise). ``q1.75h`` is
  the ``default`` preset's own final pass (``prior2d.denoise_gauge``,
  :func:`dhsp_lite.denoise.final_denoise`), applied here in the ground truth's frame instead of the
  unit box: the same up to rounding (blob, 5 % noise: 35.09 both ways with the plane fit's σ̂).
- ``proj<R>``: every vertex along its normal by the mean residual of the input points that project
  onto the faces within R vertex rings of it, twice
  (:func:`dhsp_lite.evaluation.smoothing.projection_mean`): the points of a thin wall's far side
  project onto the far side and do not pull it in, as the k-nearest means do.
- ``quad<K>``: every vertex along its normal onto the quadric fitted to its K nearest input points
  that lie on its side of the surface (:func:`dhsp_lite.quadric.quadric_projection`);
- ``quad``: the ``default`` preset's quadric pass (``prior2d.final_quadric``,
  :func:`dhsp_lite.quadric.quadric_pass`): K, and whether to move at all, chosen by a
  cross-validation on the points, at least 2 points per vertex, not on heavy noise (there the
  pipeline's ball mean runs instead).

Usage::

    python -m benchmarks quality --preset default --grid all/noise1 --keep-meshes ~/.cache/dhsp-lite/meshes
    python -m benchmarks.bench_final_pass --mesh-dir ~/.cache/dhsp-lite/meshes --grid all/noise1

Records go to ``docs/results/final_pass.jsonl`` (resumed: a (shape, condition, seed, base, pass)
already there is not scored again), the table to ``docs/FINAL_PASS.md``.

``--gauges`` instead reads the gate of the default's heavy-noise pass on the grid's inputs alone
(no mesh needed): :func:`~dhsp_lite.denoise.noise_gauge` of every (shape, condition, seed) input,
the points the pipeline sees, as a table to ``docs/NOISE_GAUGE.md``::

    python -m benchmarks.bench_final_pass --gauges --grid all/all --seed 0 1 2
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import trimesh

from benchmarks.quality import mesh_path
from benchmarks.records import ROOT, append_record, read_records, shown_command, stamp
from dhsp_lite.config import Preset, load_preset
from dhsp_lite.denoise import (
    KNN_MIN_POINTS_PER_VERTEX,
    WIDE_KNN_GAUGE,
    WIDE_KNN_WALLS,
    knn_pass,
    noise_gauge,
    noise_sigma,
    wide_knn_gate,
)
from dhsp_lite.evaluation.conditions import CONDITIONS, available_shapes, get_condition, load_gt, make_input
from dhsp_lite.evaluation.methods import ScoreConfig, score_config_for
from dhsp_lite.evaluation.metrics import geometry_metrics
from dhsp_lite.evaluation.smoothing import knn_mean, projection_mean, radius_mean
from dhsp_lite.evaluation.tables import fmt, markdown_table, write_keeping_notes
from dhsp_lite.quadric import MIN_FIT_POINTS, quadric_pass, quadric_projection

RESULTS = ROOT / "docs" / "results" / "final_pass.jsonl"
DOC = ROOT / "docs" / "FINAL_PASS.md"
GAUGE_DOC = ROOT / "docs" / "NOISE_GAUGE.md"
#: Input points per mesh vertex below which the gated passes leave the mesh unchanged (the gate of
#: the pipeline's optional kNN pass, ``prior2d.final_knn``: ``knn30g`` is that pass).
GATE_POINTS_PER_VERTEX = KNN_MIN_POINTS_PER_VERTEX
#: The noise gauge at and above which the ``r<S>h`` and ``s<C>h`` passes run (the default's gate).
HEAVY_NOISE_GAUGE = 0.72


def make_pass(name: str) -> Callable[[trimesh.Trimesh, np.ndarray], trimesh.Trimesh]:
    """The pass called ``name`` (``knn30``, ``knn30n``, ``knn30g``, ``none``): ``(mesh, points) -> mesh``.

    Raises:
        ValueError: an unknown name.
    """
    if name == "none":
        return lambda mesh, points: mesh
    proj = re.fullmatch(r"proj(\d+)", name)
    if proj and int(proj.group(1)) >= 1:
        return lambda mesh, points: projection_mean(mesh, points, rings=int(proj.group(1)), iterations=2)
    ball = re.fullmatch(r"([rsq])(\d+(?:\.\d+)?)(h?)", name)
    if ball and float(ball.group(2)) > 0:
        kind, size, heavy_only = ball.group(1), float(ball.group(2)), ball.group(3) == "h"

        def mean_in_ball(mesh: trimesh.Trimesh, points: np.ndarray) -> trimesh.Trimesh:
            if heavy_only and not noise_gauge(points) >= HEAVY_NOISE_GAUGE:
                return mesh
            if kind == "r":  # r<S>: S mean edge lengths
                return radius_mean(mesh, points, edges=size)
            sigma = noise_sigma(points, fit="plane" if kind == "s" else "quadric")  # C times the noise estimate
            return mesh if not sigma > 0 else radius_mean(mesh, points, radius=size * sigma)

        return mean_in_ball
    if name == "quad":  # the pipeline's own pass (prior2d.final_quadric), its gates included
        return lambda mesh, points: (mesh if noise_gauge(points) >= HEAVY_NOISE_GAUGE
                                     else _moved(mesh, quadric_pass(mesh.vertices, mesh.faces, points)[0]))
    quad = re.fullmatch(r"quad(\d+)", name)
    if quad and int(quad.group(1)) >= MIN_FIT_POINTS:
        return lambda mesh, points: _moved(mesh, quadric_projection(mesh.vertices, mesh.faces, points, int(quad.group(1))))
    m = re.fullmatch(r"knn(\d+)([ng]?)", name)
    if not m or int(m.group(1)) < 1:
        raise ValueError(f"unknown pass {name!r}: use none, knn<K>, knn<K>n, knn<K>g, r<S>[h], s<C>[h], q<C>[h], proj<R>, "
                         "quad or quad<K>")
    k, kind = int(m.group(1)), m.group(2)

    def apply(mesh: trimesh.Trimesh, points: np.ndarray) -> trimesh.Trimesh:
        out = mesh.copy()
        if kind == "g":  # the pipeline's own pass (prior2d.final_knn), its density gate included
            out.vertices, ran = knn_pass(mesh.vertices, points, k)
            return out if ran else mesh
        moved = knn_mean(mesh, points, min(k, len(points)))
        if kind != "n":
            return moved
        normals = np.asarray(mesh.vertex_normals)
        shift = np.einsum("vd,vd->v", np.asarray(moved.vertices) - mesh.vertices, normals)
        out.vertices = np.asarray(mesh.vertices) + shift[:, None] * normals
        return out

    return apply


def _moved(mesh: trimesh.Trimesh, vertices: np.ndarray) -> trimesh.Trimesh:
    out = mesh.copy()
    out.vertices = vertices
    return out


def _grid(text: str) -> list[tuple[str, str]]:
    shapes, _, conds = text.partition("/")
    shapes_l = available_shapes() if shapes == "all" else shapes.split(",")
    conds_l = list(CONDITIONS) if conds == "all" else conds.split(",")
    return [(s, c) for c in conds_l for s in shapes_l]


def score_passes(
    preset: Preset,
    mesh_dir: Path,
    cases: list[tuple[str, str]],
    seeds: list[int],
    bases: list[str],
    passes: list[str],
    results: Path,
    score: ScoreConfig | None = None,
    grid_results: Path | None = ROOT / "docs" / "results" / "quality.jsonl",
    log=print,
    command: str = "python -m benchmarks.bench_final_pass",
) -> int:
    """Score every pass on every kept base mesh not yet in ``results``; returns the records written.

    Args:
        preset: the preset the grid ran (its name finds the meshes, its ``n_points`` remakes the input).
        mesh_dir: the grid's ``--keep-meshes`` folder.
        cases: (shape, condition) pairs.
        seeds: grid seeds.
        bases: kept methods the passes start from.
        passes: pass names (:func:`make_pass`); ``none`` (the base itself) is always scored.
        results: JSON-lines file (appended to, resumed from).
        score: scoring sizes (None: :func:`dhsp_lite.evaluation.methods.score_config_for` the preset).
        grid_results: the grid's records: the base re-scored must give its record's F@1 (None: no check).
        log: where progress lines go.
        command: the command line the records carry.

    Raises:
        ValueError: an unknown pass, or a kept mesh that does not score as its grid record.
    """
    score = score or score_config_for(preset)
    passes = ["none", *[q for q in passes if q != "none"]]
    fns = {name: make_pass(name) for name in passes}
    done = {(r["shape"], r["condition"], r["seed"], r["base"], r["pass"]) for r in read_records(results)
            if r.get("preset") == preset.name}
    grid_f1 = {} if grid_results is None else {
        (r["shape"], r["condition"], r.get("seed", 0), r["method"]): r.get("f1")
        for r in read_records(grid_results) if r.get("preset") == preset.name and "error" not in r}
    info, written = stamp(command), 0
    for seed in seeds:
        for shape, cond in cases:
            paths = {b: mesh_path(mesh_dir, preset.name, seed, shape, cond, b) for b in bases}
            todo = [(b, q) for b in bases if paths[b].exists() for q in passes if (shape, cond, seed, b, q) not in done]
            if not todo:
                continue
            gt = load_gt(shape)
            points = make_input(gt, get_condition(cond), max_points=preset.n_points, seed=seed).points
            for base, name in todo:
                with np.load(paths[base]) as npz:
                    mesh = trimesh.Trimesh(npz["vertices"], npz["faces"], process=False)
                t0 = time.perf_counter()
                out = fns[name](mesh, points)
                secs = time.perf_counter() - t0
                geo = geometry_metrics(out, gt, n_samples=score.n_samples, emd_samples=score.emd_samples, seed=seed)
                recorded = grid_f1.get((shape, cond, seed, base))
                if name == "none" and recorded is not None and recorded != geo["f1"]:
                    raise ValueError(f"{shape}/{cond} seed {seed} {base}: the kept mesh scores F@1 {geo['f1']}, its "
                                     f"grid record {recorded}: not the grid's mesh or not its input")
                rec = {"shape": shape, "condition": cond, "preset": preset.name, "seed": seed,
                       "method": f"{base}+{name}", "base": base, "pass": name, **info, "seconds": secs,
                       "n_points": len(points), "vertices": len(mesh.vertices), **geo}
                append_record(results, rec)
                written += 1
                log(f"{shape}/{cond} seed {seed} {base} + {name}: F@1 {geo['f1']:.2f}")
    return written


def gauge_table(preset: Preset, cases: list[tuple[str, str]], seeds: list[int], log=print) -> str:
    """Markdown: the gates of the default's final passes on each case's input, one row per shape.

    The input is the grid's (:func:`~dhsp_lite.evaluation.conditions.make_input` with the preset's
    ``n_points``) after :func:`dhsp_lite.pipeline.prepare_input`, as the pipeline reads it. A cell holds
    the noise gauge (min–max over ``seeds``), marked ``**`` where the preset's heavy-noise gate
    (``prior2d.denoise_gauge``) opens, and, where the gauge reaches :data:`~dhsp_lite.denoise.WIDE_KNN_GAUGE`
    (the only inputs the pipeline reads it on), the :func:`~dhsp_lite.denoise.wall_ratio` after a slash,
    marked ``*`` where the wider kNN mean (``prior2d.wide_knn``) opens on some seed: gauge in
    [WIDE_KNN_GAUGE, heavy gate), ratio < :data:`~dhsp_lite.denoise.WIDE_KNN_WALLS` (its density gate,
    which shuts it at 5k points and fewer, is not marked).
    """
    from dhsp_lite.pipeline import prepare_input

    gate = preset.prior2d.denoise_gauge
    heavy = gate if gate is not None else float("inf")
    shapes, conds = list(dict.fromkeys(s for s, _ in cases)), list(dict.fromkeys(c for _, c in cases))
    cells: dict[tuple[str, str], str] = {}

    def span(values: list[float]) -> str:
        lo, hi = min(values), max(values)
        return f"{lo:.2f}" if len(values) == 1 or f"{lo:.2f}" == f"{hi:.2f}" else f"{lo:.2f}–{hi:.2f}"

    for shape in shapes:
        gt = load_gt(shape)
        for cond in conds:
            if (shape, cond) not in cases:
                continue
            readings, walls, wide = [], [], False
            for seed in seeds:
                pc = make_input(gt, get_condition(cond), max_points=preset.n_points, seed=seed)
                points = prepare_input(pc, preset.n_points, seed)[0]
                readings.append(g := noise_gauge(points))
                w, opens = wide_knn_gate(points, g)  # the pipeline's own gate (final_denoise)
                if w is not None:
                    walls.append(w)
                    wide = wide or (g < heavy and opens)
            text = "–" if np.isnan(readings).all() else span(readings)
            if gate is not None and any(g >= gate for g in readings):
                text = f"**{text}**"
            if walls:
                text += f" / {'*' if wide else ''}{span(walls)}{'*' if wide else ''}"
            cells[(shape, cond)] = text
            log(f"{shape}/{cond}: {text}")
    rows = [[shape, *(cells.get((shape, c), "") for c in conds)] for shape in shapes]
    return markdown_table(["shape", *conds], rows, 2)


def main(argv: list[str] | None = None) -> int:
    """Score the passes on every kept mesh of the grid; write the records and the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mesh-dir", help="the --keep-meshes folder of the quality grid (required but with --gauges)")
    p.add_argument("--preset", default="default")
    p.add_argument("--seed", type=int, nargs="+", default=[0])
    p.add_argument("--grid", action="append", default=[], metavar="SHAPES/CONDITIONS", help="e.g. all/noise1")
    p.add_argument("--bases", default="3d_only,hybrid")
    p.add_argument("--passes", default="knn30,knn30n,knn30g,knn10")
    p.add_argument("--results", default=str(RESULTS))
    p.add_argument("--out", default=None,
                   help="markdown table (default: docs/FINAL_PASS.md, with --gauges docs/NOISE_GAUGE.md; '-': print only)")
    p.add_argument("--gauges", action="store_true",
                   help="only read the noise gauge of each input (table to docs/NOISE_GAUGE.md); no --mesh-dir")
    args = p.parse_args(argv)
    preset = load_preset(args.preset)
    command = shown_command("python -m benchmarks.bench_final_pass", argv)
    if args.gauges:
        cases = [c for g in (args.grid or ["all/all"]) for c in _grid(g)]
        gate = preset.prior2d.denoise_gauge
        text = "\n".join([
            "# The noise gauge of the grid's inputs", "",
            f"Made by `{command}` (preset `{preset.name}`, {preset.n_points} points). "
            "`dhsp_lite.denoise.noise_gauge` of each input as the pipeline reads it, min–max over the seeds "
            f"{', '.join(map(str, args.seed))}; in bold where the preset's heavy-noise pass runs "
            f"(gauge ≥ {gate}); – : no ball with 10 points (no reading, no pass). After the slash, where the "
            f"gauge reaches {WIDE_KNN_GAUGE}, `dhsp_lite.denoise.wall_ratio` (the two sheets' distance in noise σ), "
            f"between stars where the wider kNN mean runs (gauge below the heavy gate, ratio < {WIDE_KNN_WALLS}; "
            "it also needs 4 points per mesh vertex, which 5k points and fewer do not have).", "",
            gauge_table(preset, cases, args.seed, log=lambda m: print(m, flush=True)), ""])
        print(text)
        if args.out != "-":
            write_keeping_notes(args.out or str(GAUGE_DOC), text)
        return 0
    if not args.mesh_dir:
        p.error("--mesh-dir is required (but with --gauges)")
    try:
        score_passes(preset, Path(args.mesh_dir).expanduser(), [c for g in (args.grid or ["all/noise1"]) for c in _grid(g)],
                     args.seed, args.bases.split(","), [q for q in args.passes.split(",") if q], Path(args.results),
                     log=lambda m: print(m, flush=True), command=command)  # an unknown pass raises first
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_table(read_records(Path(args.results)), preset.name, args.out or str(DOC), command)
    return 0


def write_table(records: list[dict], preset: str, out: str, command: str) -> None:
    """Mean F@1 per (condition, base, pass) and how often the pass is ahead of its base (``command``: what made it)."""
    by = {(r["shape"], r["condition"], r["seed"], r["base"], r["pass"]): r["f1"] for r in records
          if r.get("preset") == preset}
    passes = list(dict.fromkeys(k[4] for k in by))
    rows = []
    for cond in dict.fromkeys(k[1] for k in by):
        for base in dict.fromkeys(k[3] for k in by):
            runs = sorted({(s, sd) for s, c, sd, b, _ in by if c == cond and b == base})
            if not runs:
                continue
            row: list = [cond, base, len(runs)]
            for q in passes:
                have = [(by[(s, cond, sd, base, q)], by[(s, cond, sd, base, "none")]) for s, sd in runs
                        if (s, cond, sd, base, q) in by and (s, cond, sd, base, "none") in by]
                row.append("–" if not have else f"{fmt(statistics.fmean(a for a, _ in have), 2)} "
                           f"({sum(a > b for a, b in have)}/{len(have)})")
            rows.append(row)
    text = "\n".join([
        "# Final passes on the grid's kept meshes",
        "",
        f"Made by `{command}` (preset `{preset}`). Mean F@1 % over the "
        "(shape, seed) runs of each condition; in brackets, in how many runs the pass is ahead of its base "
        "mesh (`none`). The passes are defined in the script's docstring.",
        "",
        markdown_table(["condition", "base", "runs", *passes], rows, 2) if rows else "(no records yet)",
        "",
    ])
    print(text)
    if out != "-":
        write_keeping_notes(out, text)


if __name__ == "__main__":
    raise SystemExit(main())
