"""The pipeline on the real Kinect scan of the shared data (a milk carton, one view, no ground truth).

There is nothing to score against, so the script reports what can be checked without one and
draws what a user would look at:

- how far the mesh strays from the points: the distance of every mesh vertex to its nearest input
  point, as a fraction of the scan's longest side (a spike is a vertex far from every point);
- the mesh's size, Euler number and connected components (of the mesh welded by position: the OBJ
  repeats seam vertices per chart), and each stage's wall time;
- renders of the textured result (unlit colour, and grey shading for the shape) from a few views,
  into ``docs/results/scan_<name>_<preset>.png``, beside the input points.

Usage::

    python -m benchmarks.bench_scan --preset default           # writes the PNG and docs/results/scan.jsonl
    python -m benchmarks.bench_scan --preset ci --init hull    # the paper's hull start, for comparison
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from benchmarks.records import ROOT, append_record, parse_changes, shown_command, stamp
from dhsp_lite.config import load_preset, with_changes
from dhsp_lite.evaluation.render import Camera, render_albedo
from dhsp_lite.io import read_mesh, read_point_cloud
from dhsp_lite.normalize import Normalization
from dhsp_lite.pipeline import RunSettings, reconstruct
from dhsp_lite.shared_data import data_dir, shared_file


def stray_distances(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """(V,) distance of each mesh vertex to its nearest input point, in units of the points' longest side."""
    size = float(np.ptp(points, axis=0).max())
    dist, _ = cKDTree(points).query(np.asarray(mesh.vertices), k=1)
    return dist / size


def _views(center: np.ndarray, radius: float, n: int = 4) -> list[Camera]:
    """``n`` cameras around the object at 35° elevation, looking at its centre."""
    cams = []
    for k in range(n):
        az = 2 * np.pi * k / n + np.pi / 8
        d = np.array([np.cos(az) * np.cos(0.6), np.sin(az) * np.cos(0.6), np.sin(0.6)])
        cams.append(Camera(position=center + 3.2 * radius * d, target=center, up=np.array([0.0, 0.0, 1.0]),
                           fov_deg=40.0))
    return cams


def _grey(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh with vertex colours from a headlight-like shading of its normals (for the shape)."""
    grey = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    n = grey.vertex_normals
    light = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    shade = 0.25 + 0.75 * np.abs(n @ light)
    grey.visual.vertex_colors = (np.clip(shade, 0, 1)[:, None] * np.array([230, 230, 230])).astype(np.uint8)
    return grey


def draw(mesh: trimesh.Trimesh, points: np.ndarray, colors: np.ndarray | None, path: Path, title: str) -> None:
    """Renders of the mesh (colour and grey) from four views, and the input points, into one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    norm = Normalization.fit(points)
    m = trimesh.Trimesh(norm.apply(np.asarray(mesh.vertices)), mesh.faces, visual=mesh.visual, process=False)
    cams = _views(np.zeros(3), 0.5)
    colour, _ = render_albedo(m, cams, size=320, background=1.0)
    shape, _ = render_albedo(_grey(m), cams, size=320, background=1.0)
    fig, axes = plt.subplots(3, 4, figsize=(12, 9.4))
    p = norm.apply(points)
    for k, cam in enumerate(cams):
        axes[0, k].imshow(colour[k])
        axes[1, k].imshow(shape[k])
        # the input points seen from the same side (orthographic, for orientation)
        fwd = cam.target - cam.position
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, cam.up)
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        depth = p @ fwd
        order = np.argsort(-depth)
        axes[2, k].scatter(p[order] @ right, p[order] @ up, s=0.6,
                           c=None if colors is None else colors[order], color="k" if colors is None else None)
        axes[2, k].set_aspect("equal")
        for row in range(3):
            axes[row, k].set_xticks([])
            axes[row, k].set_yticks([])
    axes[0, 0].set_ylabel("texture")
    axes[1, 0].set_ylabel("shape")
    axes[2, 0].set_ylabel("input points")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="default")
    ap.add_argument("--init", default=None, choices=("hull", "wrap"), help="start mesh (default: the preset's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scan", default="scan_pcl_milk", help="a shared scan (dhsp_lite.shared_data.SHARED_SCANS)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results"))
    ap.add_argument("--set", action="append", default=[], metavar="STAGE.FIELD=VALUE",
                    help="change one setting of the preset (repeatable), e.g. prior2d.final_quadric=false: an "
                         "ablation, recorded under the preset name with the change in brackets")
    args = ap.parse_args(argv)
    path = shared_file(args.scan)
    if path is None:
        print(f"the scan {args.scan!r} is not in {data_dir()} (set $DHSP_DATA): nothing to do")
        return 0
    torch.set_num_threads(1)
    preset = load_preset(args.preset)
    changes = parse_changes(args.set)
    if args.init not in (None, preset.prior3d.init):
        changes["prior3d.init"] = args.init
    if changes:
        preset = with_changes(preset, changes)
    pc = read_point_cloud(path)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        report = reconstruct(path, tmp, RunSettings(preset=preset, device="cpu", seed=args.seed), progress=False)
        wall = time.perf_counter() - t0
        mesh = read_mesh(Path(tmp) / "mesh.obj")
    stray = stray_distances(mesh, pc.points)
    out = Path(args.out).resolve()
    png = out / f"scan_{args.scan}_{preset.name.replace('[', '_').replace(']', '').replace('=', '-').replace(';', '_')}.png"
    draw(mesh, pc.points, pc.colors, png,
         f"{args.scan}, preset {preset.name}: {len(mesh.faces)} faces; vertex to nearest point: "
         f"median {100 * np.median(stray):.2f} %, max {100 * stray.max():.2f} % of the size")
    # the OBJ repeats a vertex on every chart it borders (its uv differs): weld by position first, or
    # every atlas chart would count as a component
    welded = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    welded.merge_vertices(merge_tex=True, merge_norm=True)
    sizes = sorted((len(part.faces) for part in welded.split(only_watertight=False)), reverse=True)
    record = {
        "shape": args.scan, "condition": "scan", "preset": preset.name, "seed": args.seed, "method": "hybrid",
        **stamp(shown_command("python -m benchmarks.bench_scan", argv)), "n_points": len(pc),
        "faces": int(len(mesh.faces)), "euler_number": int(welded.euler_number),
        "components": len(sizes), "faces_outside_largest": int(sum(sizes[1:])),
        "stray_median": float(np.median(stray)), "stray_p99": float(np.quantile(stray, 0.99)),
        "stray_max": float(stray.max()), "vertices_beyond_5pct": int((stray > 0.05).sum()),
        "seconds": wall, "stages": {s["stage"]: s["seconds"] for s in report["stages"]},
        "final_pass": next((s["denoise"] for s in reversed(report["stages"]) if "denoise" in s), None), "png": str(png.relative_to(ROOT) if png.is_relative_to(ROOT) else png),
    }
    append_record(out / "scan.jsonl", record)
    print(json.dumps({k: record[k] for k in ("preset", "faces", "euler_number", "components", "faces_outside_largest",
                                             "stray_median",
                                             "stray_p99", "stray_max", "vertices_beyond_5pct", "seconds", "png")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
