"""Texture quality: dhsp-lite's DIP texture vs the vertex-color baseline vs Poisson vertex colors.

Follows ``/work/shared/EVALUATION.md`` (*Texture*): 16 unlit albedo renders at 256² of each result
and of the ground truth from the same cameras (``dhsp_lite.render.texture_metrics``): PSNR and SSIM
on the pixels both cover, silhouette IoU, NIQE of the renders (lower is better).

To separate texture error from geometry error, the DIP texture and the vertex-color baseline
paint the **same geometry**: the ground-truth mesh (seam vertices merged), decimated to the
default preset's final face count when it is much larger. 25k colored points are sampled from the
GT (clean). The texture is fitted on that mesh's own xatlas atlas (``make_atlas``, not the GT's uv
layout) with the ``default`` preset's ``TextureConfig``; the baseline is
``fit_vertex_colors`` (MeshCNN-style prior predicting per-vertex RGB). Screened Poisson
(``peers.screened_poisson``, depth 8, k = 10 normals: clean input) reconstructs its own geometry
from the points, with colors at its vertices, so its scores mix geometry and color.

Usage::

    python benchmarks/bench_texture.py                       # all shapes, writes docs/TEXTURE_RESULTS.md
    python benchmarks/bench_texture.py --shapes star kc_spot --out -   # print only
    python benchmarks/bench_texture.py --quick --out -       # ci-sized smoke run

Every row goes to ``docs/results/texture.jsonl`` (with its date, command, load average and thread
count) as soon as its shape is done, and a rerun skips the shapes already there (``--fresh``
starts over), so the table can be built over several sessions; the markdown is rebuilt from all
rows each time.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pymeshlab
import torch
import trimesh

from data_gen import SHAPES, sample_colored_points
from dhsp_lite.bench.cases import load_gt as bench_load_gt
from dhsp_lite.bench.quality import append_record, read_records
from dhsp_lite.bench.tables import write_keeping_notes
from dhsp_lite.config import load_preset
from dhsp_lite.export import textured_mesh
from dhsp_lite.io import PointCloud
from dhsp_lite.peers import screened_poisson
from dhsp_lite.remesh import decimate
from dhsp_lite.render import texture_metrics
from dhsp_lite.texture import fit_texture
from dhsp_lite.uvmap import make_atlas
from dhsp_lite.vertex_color import fit_vertex_colors, vertex_colored_mesh

#: Shared meshes with a texture, scored beside the data_gen shapes.
SHARED_MESHES = ("kc_spot", "kc_bob", "trimesh_capsule", "gltf_duck")
METHODS = ("dhsp-lite texture", "vertex colors (MeshCNN)", "Poisson vertex colors")
ROWS = Path("docs/results/texture.jsonl")


def read_rows(path: Path) -> list[dict]:
    """Rows of earlier runs, the last one per (shape, method) (empty when the file does not exist)."""
    return list({(r["shape"], r["method"]): r for r in read_records(path)}.values())


def load_gt(name: str) -> trimesh.Trimesh | None:
    """A data_gen shape or a shared textured mesh (None when the shared file is missing)."""
    try:
        return bench_load_gt(name)
    except ValueError:
        return None


def paint_mesh(gt: trimesh.Trimesh, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """The GT geometry with seam vertices merged, decimated to ``max_faces`` if it has over 1.5x that."""
    mesh = trimesh.Trimesh(np.asarray(gt.vertices), np.asarray(gt.faces), process=False)
    mesh.merge_vertices()
    mesh.remove_unreferenced_vertices()
    v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    if len(f) > 1.5 * max_faces:
        try:
            v, f = decimate(v, f, max_faces)
        except (RuntimeError, ValueError):  # open or non-manifold GT: plain quadric decimation
            ms = pymeshlab.MeshSet()
            ms.add_mesh(pymeshlab.Mesh(v, f))
            ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(max_faces), preservenormal=True)
            v, f = ms.current_mesh().vertex_matrix(), ms.current_mesh().face_matrix()
    return np.ascontiguousarray(v, dtype=np.float64), np.ascontiguousarray(f, dtype=np.int64)


def run_shape(name: str, gt: trimesh.Trimesh, args: argparse.Namespace, tex_cfg, max_faces: int) -> list[dict]:
    cloud = sample_colored_points(gt, args.points, seed=args.seed)
    v, f = paint_mesh(gt, max_faces)
    rows = []

    def score(method: str, mesh: trimesh.Trimesh | None, seconds: float, note: str = "") -> None:
        if mesh is None:
            rows.append({"shape": name, "method": method, "faces": 0, "note": note, "seconds": seconds})
            print(f"  {method:26s} failed: {note}", flush=True)
            return
        t0 = time.perf_counter()
        m = texture_metrics(mesh, gt, size=args.size, n_views=args.views, niqe_size=args.niqe_size)
        rows.append({"shape": name, "method": method, "faces": len(mesh.faces), "seconds": seconds,
                     "note": note, **m})  # fmt: skip
        print(f"  {method:26s} PSNR {m['psnr']:6.2f}  SSIM {m['ssim']:.3f}  IoU {m['iou']:.3f}  "
              f"NIQE {m['niqe']:6.2f}  fit {seconds:6.1f} s  score {time.perf_counter() - t0:5.1f} s",
              flush=True)  # fmt: skip

    t0 = time.perf_counter()
    atlas = make_atlas(v, f, tex_cfg.resolution, tex_cfg.padding)
    texture, _ = fit_texture(v, f, atlas, cloud.points, cloud.colors, tex_cfg, seed=args.seed, progress=False)
    tex_mesh = textured_mesh(v, f, atlas.vmapping, atlas.faces, atlas.uv, texture)
    score(METHODS[0], tex_mesh, time.perf_counter() - t0)

    t0 = time.perf_counter()
    try:
        vc = fit_vertex_colors(v, f, cloud.points, cloud.colors, steps=args.vc_steps, seed=args.seed, progress=False)
        score(METHODS[1], vertex_colored_mesh(v, f, vc), time.perf_counter() - t0)
    except ValueError as err:
        score(METHODS[1], None, time.perf_counter() - t0, str(err)[:80])

    t0 = time.perf_counter()
    poisson = screened_poisson(PointCloud(cloud.points, cloud.colors), k_normals=10, depth=8)
    score(METHODS[2], poisson, time.perf_counter() - t0, "own geometry")
    return rows


def _fmt(x: float, digits: int) -> str:
    return "–" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def markdown(rows: list[dict], header: str) -> str:
    lines = [header, "", "| shape | method | faces | PSNR ↑ | SSIM ↑ | IoU ↑ | NIQE ↓ | fit s |", "|---|---|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    for r in rows:
        lines.append(
            f"| {r['shape']} | {r['method']} | {r['faces']} | {_fmt(r.get('psnr'), 2)} | {_fmt(r.get('ssim'), 3)} "
            f"| {_fmt(r.get('iou'), 3)} | {_fmt(r.get('niqe'), 1)} | {r['seconds']:.1f} |"
        )
    lines += ["", "**Mean over shapes** (shapes where all three ran)", "",
              "| method | PSNR ↑ | SSIM ↑ | IoU ↑ | NIQE ↓ | fit s |", "|---|---:|---:|---:|---:|---:|"]  # fmt: skip
    shapes = [s for s in dict.fromkeys(r["shape"] for r in rows)
              if sum(1 for r in rows if r["shape"] == s and "psnr" in r) == len(METHODS)]  # fmt: skip
    for method in METHODS:
        sel = [r for r in rows if r["method"] == method and r["shape"] in shapes]
        if not sel:
            continue

        def mean(key: str, sel=sel) -> float:
            vals = [r[key] for r in sel if np.isfinite(r.get(key, np.nan))]
            return float(np.mean(vals)) if vals else float("nan")

        lines.append(f"| {method} | {_fmt(mean('psnr'), 2)} | {_fmt(mean('ssim'), 3)} | {_fmt(mean('iou'), 3)} "
                     f"| {_fmt(mean('niqe'), 1)} | {mean('seconds'):.1f} |")  # fmt: skip
    wins = sum(
        1 for s in shapes
        if max((r for r in rows if r["shape"] == s), key=lambda r: r["psnr"])["method"] == METHODS[0]
    )  # fmt: skip
    lines += ["", f"dhsp-lite texture has the best PSNR on {wins} of {len(shapes)} shapes."]
    return "\n".join(lines) + "\n"


def _header(rows: list[dict], preset: str, tex_cfg, args: argparse.Namespace, max_faces: int, done: bool) -> str:
    runs: dict[tuple, list[float]] = {}
    for r in rows:
        key = (r.get("date", "?"), r.get("command", "?"), r.get("threads", 0))
        runs.setdefault(key, []).append(float(r.get("load", float("nan"))))
    lines = [
        "# Texture quality: DIP texture vs vertex colors vs Poisson",
        "",
        f"- preset: `{preset}` TextureConfig ({tex_cfg.resolution}², {tex_cfg.channels} ch, depth "
        f"{tex_cfg.depth}, {tex_cfg.steps} steps, gutter {tex_cfg.gutter}); vertex colors {args.vc_steps} steps "
        f"(32 ch, 3 res blocks); {args.points} clean points; renders {args.views} views at {args.size}²",
        f"- geometry: texture and vertex colors paint the GT mesh (seams merged, decimated to {max_faces} faces "
        "when over 1.5x that); Poisson (depth 8, k = 10) builds its own",
        f"- machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}",
        "- rows from `docs/results/texture.jsonl`; runs (date, command, highest load average at a shape's "
        "end, torch threads):" + ("" if done else " (**the last run is partial: still running or interrupted**)"),
    ]
    lines += [f"  - {d}: `{c.strip()}` (load ≤ {max(ld):.1f}, {t} threads)" for (d, c, t), ld in sorted(runs.items())]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--shapes", nargs="*", default=[*SHAPES, *SHARED_MESHES])
    parser.add_argument("--points", type=int, default=25000)
    parser.add_argument("--size", type=int, default=256, help="render side (EVALUATION.md: 256)")
    parser.add_argument("--views", type=int, default=16)
    parser.add_argument("--niqe-size", type=int, default=None, help="NIQE render side (default: --size)")
    parser.add_argument("--vc-steps", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    parser.add_argument("--quick", action="store_true", help="ci texture, 2 shapes, 4 views at 128²")
    parser.add_argument("--out", default="docs/TEXTURE_RESULTS.md", help="'-' prints only (and keeps no rows)")
    parser.add_argument("--rows", default=str(ROWS), help="JSON-lines file of all rows (resumed from)")
    parser.add_argument("--fresh", action="store_true", help="ignore the rows already measured")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    preset = load_preset("ci" if args.quick else "default")
    tex_cfg = preset.texture
    max_faces = preset.prior3d.stage_faces[-1]
    if args.quick:
        args.shapes, args.points, args.size, args.views, args.vc_steps = ["star", "torus"], 5000, 128, 4, 50
        tex_cfg = replace(tex_cfg, resolution=128, steps=100)
    keep = args.out != "-"
    rows_path = Path(args.rows)
    # the table shows every shape measured so far; only the shapes asked for are (re)run
    rows = [] if not keep else [r for r in read_rows(rows_path) if not (args.fresh and r["shape"] in args.shapes)]
    done_shapes = {s for s in args.shapes if sum(r["shape"] == s for r in rows) >= len(METHODS)}
    cmd = "python benchmarks/bench_texture.py " + " ".join(argv if argv is not None else sys.argv[1:])
    names = [n for n in args.shapes if n not in done_shapes]
    if done_shapes:
        print(f"already measured (skipped): {', '.join(sorted(done_shapes))}", flush=True)
    text = markdown(rows, _header(rows, preset.name, tex_cfg, args, max_faces, True))
    for k, name in enumerate(names):
        gt = load_gt(name)
        if gt is None:
            print(f"{name}: not found, skipped", flush=True)
            continue
        print(f"{name}: {len(gt.faces)} GT faces", flush=True)
        new = run_shape(name, gt, args, tex_cfg, max_faces)
        stamp = {"date": _dt.date.today().isoformat(), "command": cmd, "load": os.getloadavg()[0],
                 "threads": torch.get_num_threads()}  # fmt: skip
        new = [{**r, **stamp} for r in new]
        rows = [r for r in rows if r["shape"] != name] + new
        text = markdown(rows, _header(rows, preset.name, tex_cfg, args, max_faces, k + 1 == len(names)))
        if keep:  # after every shape, so an interrupted run keeps what it measured
            for r in new:
                append_record(rows_path, r)
            write_keeping_notes(args.out, text)
    print(text)
    if keep:
        write_keeping_notes(args.out, text)
        print(f"written {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
