"""Benchmark the 2D prior: DIP step time, and the UV-map round trip of a mesh.

Part 1 -- DIP steps/s: one step = forward of the skip net on the noise
(+ perturbation), grid_sample at the sparse points, MSE, backward, Adam. The
median over ``--steps`` steps after ``--warmup`` steps is reported per map
resolution x network width.

Part 2 -- round trip: a mesh's own vertex positions written into a dense map
(``mesh_to_map``) and read back at every vertex (``map_to_vertices``, seam
copies averaged) or at the vertices of a twice-subdivided mesh
(``map_to_subdivided_mesh``). Errors are relative to the bounding-box
diagonal; this is the floor any DIP XYZ map inherits at that resolution.

Usage::

    python -m benchmarks.bench_dip                      # both parts, writes docs/BENCH_DIP.md
    python -m benchmarks.bench_dip --quick              # tiny grid, no file written
    python -m benchmarks.bench_dip --threads 1 --part dip --out -   # print only

The other helpers share the 2-core CPU: the load average is recorded in
the report, and numbers taken under load are slower than on an idle machine.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import statistics
import time

import numpy as np
import torch
import torch.nn.functional as F
import trimesh

from benchmarks.flops import efficiency, gemm_gflops, step_gflop
from benchmarks.records import shown_command
from dhsp_lite.evaluation.methods import cpu_capability, cpu_model
from dhsp_lite.evaluation.tables import write_keeping_notes
from dhsp_lite.memory import keep_freed_memory
from dhsp_lite.prior2d.atlas import make_atlas, pixels_per_triangle, subdivide_with_atlas
from dhsp_lite.prior2d.dip import SkipNet, make_input_noise
from dhsp_lite.prior2d.uvmap import map_to_subdivided_mesh, map_to_vertices, mesh_to_map, sample_map
from dhsp_lite.shared_data import shared_file


def time_dip(
    resolution: int, width: int, depth: int, n_points: int, warmup: int, steps: int, bf16: bool = False
) -> float:
    """Median seconds per DIP step (fwd + grid_sample + bwd + Adam); ``bf16``: autocast + channels_last.

    The heap keeps freed memory, as in the fits (:func:`dhsp_lite.memory.keep_freed_memory`).
    """
    keep_freed_memory()
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    net = SkipNet(32, 3, width, depth)
    z = make_input_noise(32, resolution, resolution, "normal", 0.1, gen)
    if bf16:
        net = net.to(memory_format=torch.channels_last)
        z = z.contiguous(memory_format=torch.channels_last)
    uv = torch.rand(n_points, 2, generator=gen)
    values = torch.rand(n_points, 3, generator=gen) - 0.5
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    times = []
    for i in range(warmup + steps):
        t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = net(z + 0.02 * torch.randn(z.shape, generator=gen))[0].float()
        loss = F.mse_loss(sample_map(out, uv), values)
        loss.backward()
        opt.step()
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def dip_gflop(resolution: int, width: int, depth: int, n_points: int) -> float:
    """GFLOP of one DIP step's forward and backward pass (:func:`benchmarks.flops.step_gflop`)."""
    gen = torch.Generator().manual_seed(0)
    net = SkipNet(32, 3, width, depth)
    z = make_input_noise(32, resolution, resolution, "normal", 0.1, gen)
    uv, values = torch.rand(n_points, 2, generator=gen), torch.rand(n_points, 3, generator=gen)
    return step_gflop(lambda: F.mse_loss(sample_map(net(z)[0], uv), values))


def _decimate(mesh: trimesh.Trimesh, n_faces: int) -> trimesh.Trimesh:
    from dhsp_lite.prior3d.remesh import decimate_any

    return trimesh.Trimesh(*decimate_any(mesh.vertices, mesh.faces, n_faces, planar=True), process=True)


def sample_meshes(sizes: tuple[int, ...]) -> dict[str, trimesh.Trimesh]:
    """Icosphere, torus and (when the data folder exists) Spot the cow at about the given face counts."""
    meshes: dict[str, trimesh.Trimesh] = {}
    ico = trimesh.creation.icosphere(subdivisions=5)
    spot = None
    path = shared_file("kc_spot")
    if path is not None:
        loaded = trimesh.load(str(path), force="mesh", process=False)
        spot = trimesh.Trimesh(loaded.vertices, loaded.faces, process=True)  # merge uv-seam duplicates
    for n in sizes:
        meshes[f"icosphere {n // 1000}k"] = _decimate(ico, n)
        major = int(round(np.sqrt(n / 2 * 2.5)))
        minor = max(3, int(round(n / 2 / major)))
        meshes[f"torus {n // 1000}k"] = trimesh.creation.torus(
            1.0, 0.35, major_sections=major, minor_sections=minor
        )
        if spot is not None:
            meshes[f"spot {n // 1000}k"] = _decimate(spot, n)
    return meshes


def round_trip(mesh: trimesh.Trimesh, resolution: int, padding: int, levels: int) -> dict[str, float]:
    """Round-trip errors (relative to the bbox diagonal) of one mesh at one resolution."""
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    size = float(np.linalg.norm(v.max(0) - v.min(0)))
    t0 = time.perf_counter()
    atlas = make_atlas(v, f, resolution, padding)
    t_atlas = time.perf_counter() - t0
    row: dict[str, float] = {"faces": len(f), "charts": atlas.n_charts, "ppt": pixels_per_triangle(atlas)}
    row["t_atlas"] = t_atlas
    seam = np.bincount(atlas.vmapping, minlength=len(v)) > 1
    for fill in ("extrapolate", "nearest"):
        image = torch.as_tensor(mesh_to_map(v, atlas, fill=fill)).permute(2, 0, 1)
        err = np.linalg.norm(map_to_vertices(image, atlas, len(v)).numpy() - v, axis=1) / size
        row[f"{fill}_max"] = float(err.max())
        row[f"{fill}_mean"] = float(err.mean())
        row[f"{fill}_seam_mean"] = float(err[seam].mean()) if seam.any() else float("nan")
        row[f"{fill}_inner_mean"] = float(err[~seam].mean())
        if fill == "extrapolate":
            v_ref, _, _ = subdivide_with_atlas(v, f, atlas, levels)
            v_sub, _ = map_to_subdivided_mesh(image, atlas, v, f, levels)
            err_s = np.linalg.norm(v_sub - v_ref, axis=1) / size
            row["sub_max"] = float(err_s.max())
            row["sub_mean"] = float(err_s.mean())
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--part", choices=("all", "dip", "roundtrip"), default="all")
    parser.add_argument("--resolutions", type=int, nargs="+", default=[64, 128, 256, 512])
    parser.add_argument("--widths", type=int, nargs="+", default=[16, 32, 64])
    parser.add_argument("--depth", type=int, default=5)
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument(
        "--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts to time the DIP with"
    )
    parser.add_argument(
        "--bf16", action="store_true", help="also time bf16 autocast + channels_last (1 thread)"
    )
    parser.add_argument("--rt-resolutions", type=int, nargs="+", default=[128, 256, 512])
    parser.add_argument("--rt-faces", type=int, nargs="+", default=[1000, 4000])
    parser.add_argument("--padding", type=int, default=4)
    parser.add_argument(
        "--levels", type=int, default=2, help="subdivision levels of the subdivided read-back"
    )
    parser.add_argument("--quick", action="store_true", help="tiny grid, print only")
    parser.add_argument("--out", default="docs/BENCH_DIP.md", help="markdown file, '-' to only print")
    args = parser.parse_args(argv)
    if args.quick:
        args.resolutions, args.widths, args.steps, args.warmup, args.threads = [64, 128], [16], 2, 1, [1]
        args.rt_resolutions, args.rt_faces, args.out = [128], [1000], "-"

    load_before = os.getloadavg()
    lines = [
        "# DIP and UV-map benchmark",
        "",
        f"- command: `{shown_command('python -m benchmarks.bench_dip', argv)}`",
        f"- date: {_dt.datetime.now().isoformat(timespec='minutes')}",
        f"- torch {torch.__version__} (default {torch.get_num_threads()} threads), CPU: {cpu_model()}"
        f" ({os.cpu_count()} cores, torch kernels: {cpu_capability()})",
        f"- load average at start (1/5/15 min): {load_before[0]:.2f} / {load_before[1]:.2f} / {load_before[2]:.2f}"
        " -- above ~0.5 other processes share these cores and timings are upper bounds",
        "",
    ]
    print("\n".join(lines), flush=True)

    if args.part in ("all", "dip"):
        sec = [
            f"## DIP step time (s / step; depth {args.depth}, {args.points} points, median of {args.steps} after"
            f" {args.warmup} warm-up)",
            "",
            "One step = skip-net forward on z + eps, grid_sample at the points, MSE, backward, Adam. Each cell:"
            " seconds per step (steps per second); the step's arithmetic rate (its convolutions' FLOPs,"
            " forward + backward, counted by `torch.utils.flop_counter`, over the time) and that rate's share"
            " of this CPU's matrix-multiply rate in the same dtype and thread count (the GEMM ceiling below).",
            "",
            "| threads | resolution | " + " | ".join(f"{w} ch" for w in args.widths) + " | load (1 min) |",
            "|---|---|" + "---|" * (len(args.widths) + 1),
        ]
        print("\n".join(sec), flush=True)
        default_threads = torch.get_num_threads()
        runs = [(t, False) for t in args.threads] + ([(1, True)] if args.bf16 else [])
        gflop = {(r, w): dip_gflop(r, w, args.depth, args.points) for r in args.resolutions for w in args.widths}
        ceilings = []
        for threads, bf16 in runs:
            torch.set_num_threads(threads)
            ceiling = gemm_gflops(torch.bfloat16 if bf16 else torch.float32)
            ceilings.append(f"{threads} thread(s) {'bf16' if bf16 else 'float32'}: {ceiling:.1f} GFLOP/s")
            for res in args.resolutions:
                cells = []
                for w in args.widths:
                    s = time_dip(res, w, args.depth, args.points, args.warmup, args.steps, bf16)
                    cells.append(f"{s:.3f} ({1 / s:.1f}/s) · {efficiency(gflop[res, w], s, ceiling)}")
                label = f"{threads} bf16+CL" if bf16 else str(threads)
                row = f"| {label} | {res}² | " + " | ".join(cells) + f" | {os.getloadavg()[0]:.1f} |"
                print(row, flush=True)
                sec.append(row)
        torch.set_num_threads(default_threads)
        sec += [
            "",
            "GFLOP per step (forward + backward): "
            + "; ".join(f"{r}² {w} ch {g:.2f}" for (r, w), g in gflop.items()) + ".",
            "GEMM ceiling (1024² float32 / bf16 matrix product, median of 5): " + "; ".join(ceilings) + ".",
            "",
            "Reference measured before the project (32 ch): 128² / 256² / 512² = 0.069 / 0.16 / 1.15 s/step.",
            "When other processes load the 2 cores, 2 torch threads spin-wait and can be several times slower"
            " than 1 thread: compare rows only at similar load, and prefer `torch.set_num_threads(1)` on a"
            " shared machine.",
            "",
        ]
        lines += sec

    if args.part in ("all", "roundtrip"):
        sec = [
            f"## Round trip mesh -> map -> mesh (padding {args.padding} px)",
            "",
            "Vertex error of `map_to_vertices(mesh_to_map(V))` relative to the bounding-box diagonal; `ppt` ="
            " mean uv area of a face in pixels. Gutter filled by *extrapolating* the nearest face's plane"
            " (default) or by copying the *nearest* chart pixel. `seam`/`inner`: mean over vertices with"
            f" several / one atlas copies. `sub`: read-back at the vertices of the mesh subdivided {args.levels}x"
            " (`map_to_subdivided_mesh`), against the exact midpoints.",
            "",
            "| mesh | faces | res | charts | ppt | extrap. max | extrap. mean | seam / inner mean | nearest max |"
            " nearest mean | sub max | sub mean | atlas s |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        print("\n".join(sec), flush=True)
        for name, mesh in sample_meshes(tuple(args.rt_faces)).items():
            for res in args.rt_resolutions:
                r = round_trip(mesh, res, args.padding, args.levels)
                row = (
                    f"| {name} | {r['faces']} | {res} | {r['charts']} | {r['ppt']:.1f} | {r['extrapolate_max']:.1e} |"
                    f" {r['extrapolate_mean']:.1e} | {r['extrapolate_seam_mean']:.1e} /"
                    f" {r['extrapolate_inner_mean']:.1e} | {r['nearest_max']:.1e} | {r['nearest_mean']:.1e} |"
                    f" {r['sub_max']:.1e} | {r['sub_mean']:.1e} | {r['t_atlas']:.2f} |"
                )
                print(row, flush=True)
                sec.append(row)
        lines += sec + [""]

    load_after = os.getloadavg()
    lines.append(f"Load average at the end: {load_after[0]:.2f} / {load_after[1]:.2f} / {load_after[2]:.2f}.")
    if args.out != "-":
        out = write_keeping_notes(args.out, "\n".join(lines) + "\n")
        print(f"\nwritten {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
