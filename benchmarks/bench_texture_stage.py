"""Time of the texture stage alone, per texture start and thread count, on one kept mesh.

The pipeline's texture stage (the mesh refined as ``texture.subdivide`` says, its atlas, bake, fits) on the quality grid's kept ``hybrid`` mesh of one
case (``python -m benchmarks quality ... --keep-meshes DIR``), so that no geometry is refitted:
the ``baked`` start (the bake and its DIP correction) against ``auto`` (that and the paper's plain
DIP, the better on held-out points kept), one and two torch threads. Prints a markdown table; run
it on an otherwise idle machine.

Usage::

    python -m benchmarks.bench_texture_stage --mesh-dir ~/.cache/dhsp-lite/meshes --shape blob
    python -m benchmarks.bench_texture_stage --mesh-dir ~/.cache/dhsp-lite/meshes --shape blob \
        --starts auto --variant texture.correction_steps=none

With ``--variant``, each start and thread count runs the preset and then each variant, one after
the other (side by side in time); the last column says whether a row's texture is the first row's
of its start and thread count, bit for bit.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from benchmarks.bench_texture import kept_mesh
from dhsp_lite.config import TEXTURE_STARTS, load_preset, with_changes
from dhsp_lite.evaluation.conditions import get_condition, load_gt, make_input
from dhsp_lite.evaluation.methods import cpu_model
from dhsp_lite.evaluation.tables import markdown_table
from dhsp_lite.pipeline import prepare_input
from dhsp_lite.texture.fit import fit_texture
from dhsp_lite.texture.refine import painted_mesh_and_atlas


def main(argv: Sequence[str] | None = None) -> None:
    """Time the texture stage of each start and thread count; print the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mesh-dir", required=True, help="the quality grid's --keep-meshes folder")
    p.add_argument("--shape", default="blob")
    p.add_argument("--condition", default="clean")
    p.add_argument("--preset", default="default")
    p.add_argument("--starts", nargs="+", default=["baked", "auto"], choices=TEXTURE_STARTS)
    p.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--variant", action="append", default=[], metavar="texture.FIELD=VALUE[,...]",
                   help="also time the preset with these texture changes (repeatable: one variant each), "
                        "interleaved with the preset itself, e.g. texture.correction_steps=none")
    args = p.parse_args(argv)
    preset = load_preset(args.preset)
    variants = [preset]
    for text in args.variant:
        changes = dict(item.split("=", 1) for item in text.split(","))
        if any(not k.startswith("texture.") for k in changes):
            p.error(f"--variant takes texture.FIELD=VALUE changes, got {text!r}")
        variants.append(with_changes(preset, changes))
    gt = load_gt(args.shape)
    if gt is None:
        raise SystemExit(f"shape {args.shape!r} not found (shared meshes: set DHSP_DATA)")
    kept = kept_mesh(Path(args.mesh_dir).expanduser(), preset, args.seed, args.shape, args.condition)
    if kept is None:
        raise SystemExit(f"no kept hybrid mesh of {args.shape}/{args.condition} at {args.preset} in {args.mesh_dir}")
    cloud = make_input(gt, get_condition(args.condition), max_points=preset.n_points, seed=args.seed)
    points, colors, norm = prepare_input(cloud, preset.n_points, args.seed)
    vertices, faces = norm.apply(np.asarray(kept.vertices)), np.asarray(kept.faces)
    rows = []
    images: dict[tuple[str, str], np.ndarray] = {}
    for threads in args.threads:
        torch.set_num_threads(threads)
        for start in args.starts:
            for variant in variants:
                cfg = dataclasses.replace(variant.texture, start=start)
                if start == "auto" and not cfg.holdout > 0:
                    cfg = dataclasses.replace(cfg, holdout=0.1)
                t0 = time.perf_counter()  # the stage: refine the mesh (texture.subdivide), its atlas, the fits
                v, f, atlas, _ = painted_mesh_and_atlas(vertices, faces, points, cfg)
                image, info = fit_texture(v, f, atlas, points, colors, cfg, seed=args.seed, progress=False)
                seconds = time.perf_counter() - t0
                first = images.setdefault((start, str(threads)), image)
                same = "yes" if np.array_equal(first, image) else f"no (max {np.abs(first - image).max():.3g})"
                held = ", ".join(f"{k} {v:.4f}" for k, v in info["validation"].items()) or "–"
                rows.append([variant.name, str(threads), start, f"{seconds:.1f}", info["start"], str(info["best_step"]),
                             held, same])  # fmt: skip
                print(f"{variant.name} threads {threads} start {start}: {seconds:.1f} s", flush=True)
    print(f"\n{args.shape}/{args.condition}, {len(points)} points, {cpu_model()}\n")
    print(markdown_table(["preset", "threads", "start", "texture stage s", "kept", "step", "held-out error",
                          "image as the first row's"], rows))  # fmt: skip


if __name__ == "__main__":
    main()
