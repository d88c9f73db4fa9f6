"""The bake's kernel width against the render: which width scores best, and which one the bake picks.

The texture's bake (:func:`dhsp_lite.texture.bake.bake_texture`) colours each texel with a
Gaussian-weighted mean of its nearest input points; with ``bandwidth=None`` the width is the
candidate of :data:`dhsp_lite.texture.bake.BANDWIDTHS` whose leave-one-out prediction of the points'
own colours has the smallest mean absolute error (:func:`dhsp_lite.texture.bake.choose_bandwidth`,
:func:`dhsp_lite.texture.bake.leave_one_out_errors`).
This benchmark bakes the ground-truth mesh (as ``bench_texture --geometry gt`` paints it: decimated
to the preset's final face count, the preset's texture resolution and padding, 16 neighbours) at
every candidate width and scores each as ``bench_texture`` does (render PSNR / SSIM over 16 views
at 256², surface colour error at 50k samples), beside each width's leave-one-out errors, absolute
and squared. It prints one table per condition: the mean over shapes per width, and per shape the
width each rule picks and the best-scoring one.

Usage::

    python -m benchmarks.bench_bake_width --conditions clean pts5k [--shapes blob mug] [--out FILE.md]
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from benchmarks.bench_texture import SHARED_MESHES, _colored_gt, paint_mesh, score
from data_gen import SHAPES
from dhsp_lite.config import load_preset
from dhsp_lite.evaluation.conditions import get_condition, make_input
from dhsp_lite.evaluation.tables import markdown_table
from dhsp_lite.export import textured_mesh
from dhsp_lite.prior2d.atlas import make_atlas
from dhsp_lite.texture.bake import BANDWIDTHS, bake_texture, leave_one_out_errors
from dhsp_lite.texture.fit import fill_gutter


def run_shape(name: str, condition: str, preset_name: str, args: argparse.Namespace) -> list[dict] | None:
    """One row per candidate width for one shape (None: the shape has no colours or no file)."""
    gt, _ = _colored_gt(name)
    if gt is None:
        return None
    preset = load_preset(preset_name)
    cloud = make_input(gt, get_condition(condition), max_points=preset.n_points, seed=args.seed)
    v, f = paint_mesh(gt, preset.prior3d.stage_faces[-1])
    atlas = make_atlas(v, f, preset.texture.resolution, preset.texture.padding)
    bakes = {bw: bake_texture(v, f, atlas, cloud.points, cloud.colors, neighbors=16, bandwidth=bw) for bw in BANDWIDTHS}
    loo = leave_one_out_errors(cloud.points, cloud.colors, bakes[BANDWIDTHS[0]].spacing)  # the spacing is the mesh's
    rows = []
    for bw, bake in bakes.items():
        image = np.clip(fill_gutter(bake.image, bake.mask, None), 0.0, 1.0)
        m = score(textured_mesh(v, f, atlas.vmapping, atlas.faces, atlas.uv, image), gt, args)
        rows.append({"shape": name, "width": bw, "psnr": m["psnr"], "ssim": m["ssim"], "err": m["color_mae"],
                     "loo_mae": loo[bw][0], "loo_mse": loo[bw][1]})
    return rows


def tables(condition: str, per_shape: dict[str, list[dict]]) -> list[str]:
    """The markdown of one condition: means per width, then each shape's picks."""
    widths = list(BANDWIDTHS)
    mean = [[w, statistics.fmean(r[i]["psnr"] for r in per_shape.values()),
             statistics.fmean(r[i]["ssim"] for r in per_shape.values()),
             statistics.fmean(r[i]["err"] for r in per_shape.values())] for i, w in enumerate(widths)]
    picks = []
    for name, rows in per_shape.items():
        by = {r["width"]: r for r in rows}
        mae = min(widths, key=lambda w: (by[w]["loo_mae"], w))
        mse = min(widths, key=lambda w: (by[w]["loo_mse"], w))
        narrower = widths[max(widths.index(mse) - 1, 0)]
        best = max(widths, key=lambda w: by[w]["psnr"])
        picks.append([name, mae, f"{by[mae]['psnr']:.2f} / {by[mae]['err']:.4f}", mse,
                      f"{by[mse]['psnr']:.2f} / {by[mse]['err']:.4f}", narrower,
                      f"{by[narrower]['psnr']:.2f} / {by[narrower]['err']:.4f}", best, f"{by[best]['psnr']:.2f}"])
    return [f"### {condition}", "", markdown_table(["width (spacings)", "PSNR dB", "SSIM", "colour error"], mean, 1), "",
            markdown_table(["shape", "LOO MAE pick", "PSNR / err", "LOO MSE pick", "PSNR / err",
                            "one narrower than the MSE pick", "PSNR / err", "best PSNR width", "PSNR"], picks, 1), ""]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_bake_width", description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="default")
    p.add_argument("--conditions", nargs="+", default=["clean", "pts5k"])
    p.add_argument("--shapes", nargs="+", default=None, help="default: the data_gen shapes and the shared meshes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="also write the tables to this markdown file")
    args = p.parse_args(argv)
    args.size, args.views, args.samples = 256, 16, 50_000
    torch.set_num_threads(args.threads)
    shapes = args.shapes or [*SHAPES, *SHARED_MESHES]
    lines = [f"`python -m benchmarks.bench_bake_width --preset {args.preset} --conditions {' '.join(args.conditions)}`", ""]
    for condition in args.conditions:
        per_shape = {}
        for name in tqdm(shapes, desc=condition):
            rows = run_shape(name, condition, args.preset, args)
            if rows:
                per_shape[name] = rows
        lines += tables(condition, per_shape)
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
