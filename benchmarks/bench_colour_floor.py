"""How far under the nearest-point colours can a colouring read from the points go?

Issue-style targets ask the texture for a surface colour error of at most 0.8 x that of the
nearest-point vertex colours on the same mesh (``bench_texture``). This benchmark asks what the
points themselves allow, apart from texels and networks: it evaluates the bake's estimators
(:func:`dhsp_lite.texture.bake.bake_at`, the bake at an unbounded texture resolution) at 50k
surface samples of the mesh and scores them as ``bench_texture`` scores a colouring
(:func:`dhsp_lite.evaluation.render.color_error`: each sample against the ground truth's colour at
its closest ground-truth surface point, mean absolute channel error, colours in [0, 1]).

Colourings, all on the same mesh and samples:

* ``vertex``: the nearest-point vertex colours interpolated over the faces (the target's baseline,
  :func:`~dhsp_lite.texture.vertex_color.nearest_point_colors`);
* ``nearest``: every sample the colour of its nearest input point (``bandwidth=0``): a Voronoi
  colouring, what the vertex colours tend to as the mesh gets finer;
* ``bake``: the texture's bake estimator as the preset runs it (16 neighbours, local-linear,
  the width its leave-one-out rule picks), without texels;
* ``best width``: the bake's estimator of either order (the weighted mean, local-linear) at the width
  of 0 (the nearest point) and :data:`~dhsp_lite.texture.bake.BANDWIDTHS` that scores best against
  the ground truth (an oracle: no run can pick it; a lower bound for every width rule of these
  estimators);
* ``texture``: beside them, the texture stage's own error on the same mesh where ``bench_texture``
  has a current row of the case (its rows file; on ``own`` geometry only a row that painted the same
  kept mesh by its checksum, or one made before the rows recorded checksums, as ``bench_texture``
  itself resumes): what the texels and the DIP make of the points.

Geometry ``gt``: the ground-truth mesh as ``bench_texture --geometry gt`` paints it (decimated to the
preset's final face count). ``own``: the pipeline's kept hybrid mesh of the case (``--mesh-dir``,
the quality grid's ``--keep-meshes``), refined as the texture stage refines it, as ``bench_texture
--geometry own --mesh-dir`` paints it; a case without a kept mesh is skipped (listed).

Usage::

    python -m benchmarks.bench_colour_floor --conditions pts5k clean color10 --geometry gt own \\
        --mesh-dir ~/.cache/dhsp-lite/meshes --out docs/COLOUR_FLOOR.md
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np
import point_cloud_utils as pcu
from tqdm.auto import tqdm

from benchmarks.bench_texture import (
    ROWS,
    SHARED_MESHES,
    TEXTURE,
    _colored_gt,
    current_rows,
    kept_mesh,
    mesh_checksum,
    paint_mesh,
)
from benchmarks.records import read_records, shown_command
from data_gen import SHAPES
from dhsp_lite.config import load_preset
from dhsp_lite.evaluation.conditions import get_condition, make_input
from dhsp_lite.evaluation.methods import stamp
from dhsp_lite.evaluation.render import sample_surface_points, surface_colors
from dhsp_lite.evaluation.tables import markdown_table, write_keeping_notes
from dhsp_lite.pipeline import prepare_input
from dhsp_lite.prior2d.uvmap import project_points
from dhsp_lite.texture.bake import BANDWIDTHS, bake_at
from dhsp_lite.texture.refine import painted_mesh_and_atlas
from dhsp_lite.texture.vertex_color import nearest_point_colors, vertex_colored_mesh

COLOURINGS = ("vertex", "nearest", "bake", "best width")
#: Surface samples per case (as ``bench_texture``'s colour error).
SAMPLES = 50_000


def truth_at(gt, samples: np.ndarray) -> np.ndarray:
    """(M, 3) the ground truth's colour at the closest GT surface point of each of the (M, 3) samples."""
    gv = np.ascontiguousarray(gt.vertices, dtype=np.float64)
    gf = np.ascontiguousarray(gt.faces, dtype=np.int64)
    _, face, bary = pcu.closest_points_on_mesh(np.ascontiguousarray(samples), gv, gf)
    bary = np.clip(np.nan_to_num(np.asarray(bary, dtype=np.float64)), 0.0, 1.0)
    bary /= np.maximum(bary.sum(axis=1, keepdims=True), 1e-12)
    return surface_colors(gt, np.asarray(face, dtype=np.int64), bary)


def run_case(name: str, condition: str, geometry: str, args: argparse.Namespace) -> dict | None:
    """The colour error of every colouring of one case (None: no colours, or no kept mesh)."""
    gt, _ = _colored_gt(name)
    if gt is None:
        return None
    preset = load_preset(args.preset)
    sha = None
    cloud = make_input(gt, get_condition(condition), max_points=preset.n_points, seed=args.seed)
    points, colors, norm = prepare_input(cloud, preset.n_points, args.seed)
    if geometry == "gt":
        v, f = paint_mesh(gt, preset.prior3d.stage_faces[-1])
        v = norm.apply(v)
    else:
        kept = kept_mesh(args.mesh_dir.expanduser(), preset, args.seed, name, condition)
        if kept is None:
            return None
        sha = mesh_checksum(kept)
        v, f, _, _ = painted_mesh_and_atlas(norm.apply(np.asarray(kept.vertices)), np.asarray(kept.faces), points,
                                            preset.texture)
    mesh_gt_frame = vertex_colored_mesh(norm.invert(v), f, nearest_point_colors(v, points, colors))
    samples, face, bary = sample_surface_points(mesh_gt_frame, SAMPLES, seed=0)
    want = truth_at(gt, samples)
    places = norm.apply(samples)
    cfg = preset.texture
    got = {"vertex": surface_colors(mesh_gt_frame, face, bary)}
    projection = project_points(v, f, points)
    got["bake"], width = bake_at(v, f, places, face, points, colors, cfg.bake_neighbors, cfg.bake_bandwidth,
                                 projection, cfg.bake_order)
    errors = {k: float(np.abs(c - want).mean()) for k, c in got.items()}
    # width 0 is the nearest point's colour whatever the order: measured once, as order 0
    by_width = {(order, bw): float(np.abs(bake_at(v, f, places, face, points, colors, cfg.bake_neighbors, bw,
                                                  projection, order)[0] - want).mean())
                for order in (0, 1) for bw in ((0.0, *BANDWIDTHS) if order == 0 else BANDWIDTHS)}
    errors["nearest"] = by_width[(0, 0.0)]
    best = min(by_width, key=lambda key: (by_width[key], key[1], key[0]))
    errors["best width"] = by_width[best]
    return {"shape": name, "condition": condition, "geometry": geometry, "points": len(points), "faces": len(f),
            "width": width, "best_order": best[0], "best_width": best[1], "mesh_sha": sha, **errors}


def texture_error(rows: list[dict], case: dict, preset: str, seed: int) -> float | None:
    """The colour error of ``bench_texture``'s newest current texture row of ``case`` (None: no such row;
    on ``own`` geometry, none that painted the same mesh: another checksum; a row without one was made
    before checksums were recorded and stands for the case, as in ``bench_texture.painted_before``)."""
    for r in reversed(rows):
        if (r["method"] == TEXTURE and r["preset"] == preset and r["seed"] == seed and r["shape"] == case["shape"]
                and r["geometry"] == case["geometry"] and r["condition"] == case["condition"]
                and (case["geometry"] == "gt" or r.get("mesh_sha") in (None, case["mesh_sha"]))):
            return float(r["color_mae"])
    return None


def table(rows: list[dict]) -> str:
    """The markdown table of one (condition, geometry): a row per shape and the means."""
    body = []
    for r in rows:
        tex = r.get("texture")
        body.append([r["shape"], r["faces"], *(f"{r[c]:.4f}" for c in COLOURINGS),
                     f"{r['nearest'] / r['vertex']:.2f}", f"{r['best width'] / r['nearest']:.3f}",
                     f"{r['best width'] / r['vertex']:.2f}", f"{r['width']:g} / {r['best_width']:g} (order {r['best_order']})",
                     "–" if tex is None else f"{tex:.4f}", "–" if tex is None else f"{tex / r['best width']:.2f}"])
    mean = {c: statistics.fmean(r[c] for r in rows) for c in COLOURINGS}
    body.append(["**mean**", "", *(f"{mean[c]:.4f}" for c in COLOURINGS),
                 f"{statistics.fmean(r['nearest'] / r['vertex'] for r in rows):.2f}",
                 f"{statistics.fmean(r['best width'] / r['nearest'] for r in rows):.3f}",
                 f"{statistics.fmean(r['best width'] / r['vertex'] for r in rows):.2f}", "", "", ""])
    return markdown_table(["shape", "faces", "vertex err", "nearest err", "bake err", "best width err",
                           "nearest ÷ vertex", "best width ÷ nearest", "best width ÷ vertex",
                           "width: the bake's / best", "texture err", "texture ÷ best width"], body, 1)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_colour_floor", description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="default")
    p.add_argument("--conditions", nargs="+", default=["pts5k", "clean", "color10"])
    p.add_argument("--geometry", nargs="+", choices=("gt", "own"), default=["gt"])
    p.add_argument("--shapes", nargs="+", default=None, help="default: the data_gen shapes and the shared meshes")
    p.add_argument("--mesh-dir", type=Path, default=None, help="the quality grid's kept meshes (geometry own)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="also write the tables to this markdown file")
    args = p.parse_args(argv)
    if "own" in args.geometry and args.mesh_dir is None:
        p.error("--geometry own needs --mesh-dir (the quality grid's --keep-meshes folder)")
    shapes = args.shapes or [*SHAPES, *SHARED_MESHES]
    command = shown_command("python -m benchmarks.bench_colour_floor", argv)
    machine = stamp(command)
    lines = ["# The colour floor: what the points allow, apart from texels and networks", "",
             (__doc__.split("\n\n", 1)[1].split("Usage::")[0]).strip(), "",
             f"Run: `{command}` on {machine['date'][:10]}, {machine['cpu_model']}; preset `{args.preset}`, seed "
             f"{args.seed}. Errors are mean absolute channel errors (lower is better).", ""]
    skipped: list[str] = []
    texture_rows = current_rows(read_records(ROWS), load_preset(args.preset))
    for geometry in args.geometry:
        for condition in args.conditions:
            rows = []
            for name in tqdm(shapes, desc=f"{geometry} {condition}"):
                row = run_case(name, condition, geometry, args)
                if row is None:
                    skipped.append(f"{name} ({geometry}, {condition})")
                else:
                    row["texture"] = texture_error(texture_rows, row, args.preset, args.seed)
                    rows.append(row)
                    tqdm.write(f"  {name:10s} {condition:8s} {geometry:3s} " + "  ".join(
                        f"{c} {row[c]:.4f}" for c in COLOURINGS))
            if rows:
                lines += [f"## {geometry} geometry, {condition} ({rows[0]['points']:,} points)", "", table(rows)]
    if skipped:
        lines += [f"Not scored (no colours, or no kept mesh): {', '.join(skipped)}.", ""]
    text = "\n".join(lines)
    print(text)
    if args.out:
        write_keeping_notes(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
