"""Benchmark one Adam step of the 3D self-prior at several mesh sizes.

One step = network forward (first MeshConv, ``res_blocks`` x 3 MeshConvs, last
MeshConv) + vertex averaging + 10k differentiable surface samples + KD-tree
Chamfer against 25k points + edge loss + backward + Adam. Median seconds per
step over ``--steps`` steps after ``--warmup`` steps, and the peak resident
memory added by the fit (``resource.getrusage(RUSAGE_SELF).ru_maxrss`` after the
steps minus before the model is built; each size runs in a fresh process so
the peaks do not mix). Torch's CPU allocations are inside that number;
tracemalloc would not see them.

Usage::

    python -m benchmarks.bench_prior3d                 # table to stdout and docs/BENCH_PRIOR3D.md
    python -m benchmarks.bench_prior3d --threads 1 2   # one table per thread count
    python -m benchmarks.bench_prior3d --faces 500 2000 --no-write

``--malloc`` picks how the child processes' heap behaves: ``kept`` (what the fits do,
:func:`dhsp_lite.memory.keep_freed_memory`), ``default`` (glibc's own thresholds) or ``both`` (one
row each, every size in a fresh process). The system-time and page-fault columns show what
``default`` costs: the pages of each step's freed tensors handed back to the kernel and faulted in
again.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

EARLIER_REFERENCE = {500: 0.068, 2000: 0.13, 4000: 0.26, 6000: 0.40, 20000: 1.36}
DOC = Path(__file__).resolve().parents[1] / "docs" / "BENCH_PRIOR3D.md"


def _cpu_name() -> str:
    from dhsp_lite.evaluation.methods import cpu_model  # imported here: the timed child processes skip it

    return cpu_model()


def run_one(
    n_faces: int,
    threads: int,
    steps: int,
    warmup: int,
    channels: int,
    res_blocks: int,
    n_samples: int,
    n_points: int,
    max_part_faces: int,
    keep_memory: bool = True,
) -> dict:
    """Time ``steps`` steps at ``n_faces`` faces in this process; returns a result dict.

    ``keep_memory``: call :func:`dhsp_lite.memory.keep_freed_memory` first, as the fits do.
    """
    import dataclasses

    import numpy as np
    import torch
    import trimesh
    from scipy.spatial import cKDTree

    from dhsp_lite.config import Prior3DConfig
    from dhsp_lite.memory import keep_freed_memory
    from dhsp_lite.prior3d.fit import MeshPriorModel
    from dhsp_lite.prior3d.losses import chamfer_kdtree, edge_loss
    from dhsp_lite.prior3d.meshnet import build_edge_topology
    from dhsp_lite.prior3d.remesh import decimate
    from dhsp_lite.prior3d.sampling import sample_surface_points

    torch.set_num_threads(threads)
    kept = keep_freed_memory() if keep_memory else False
    sphere = trimesh.creation.icosphere(subdivisions=6)  # 81920 faces
    vertices, faces = decimate(sphere.vertices * 0.5, sphere.faces, n_faces)
    # Target near the mesh, as in the middle of a fit: KD-tree queries from far-away points
    # (e.g. a sphere against a torus) are several times slower.
    target_mesh = trimesh.creation.icosphere(subdivisions=5)
    target_mesh.vertices *= np.array([0.55, 0.45, 0.5])
    points = trimesh.sample.sample_surface(target_mesh, n_points, seed=0)[0]
    cfg = dataclasses.replace(
        Prior3DConfig(),
        channels=channels,
        res_blocks=res_blocks,
        n_samples=n_samples,
        max_part_faces=max_part_faces,
    )
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tree = cKDTree(points)
    model = MeshPriorModel(vertices, faces, cfg, seed=0)
    target = torch.as_tensor(points, dtype=torch.float32)
    faces_t = torch.as_tensor(faces)
    edges_t = torch.as_tensor(build_edge_topology(faces).edges)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(0)
    step_times, chamfer_times, cpu_times = [], [], []
    for i in range(warmup + steps):
        if i == warmup:
            usage0 = resource.getrusage(resource.RUSAGE_SELF)
        c0 = time.process_time()
        t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        verts = model()
        samples = sample_surface_points(verts, faces_t, cfg.n_samples, gen)
        t1 = time.perf_counter()
        chamfer = chamfer_kdtree(samples, target, tree)
        t2 = time.perf_counter()
        loss = chamfer + cfg.edge_weight * edge_loss(verts, edges_t)
        loss.backward()
        opt.step()
        t3 = time.perf_counter()
        if i >= warmup:
            step_times.append(t3 - t0)
            chamfer_times.append(t2 - t1)
            cpu_times.append(time.process_time() - c0)
    usage1 = resource.getrusage(resource.RUSAGE_SELF)
    rss1 = usage1.ru_maxrss
    from benchmarks.flops import gemm_gflops, step_gflop
    from dhsp_lite.evaluation.methods import cpu_capability

    def loss_of_one_step() -> torch.Tensor:
        verts = model()
        samples = sample_surface_points(verts, faces_t, cfg.n_samples, gen)
        return chamfer_kdtree(samples, target, tree) + cfg.edge_weight * edge_loss(verts, edges_t)

    gflop = step_gflop(loss_of_one_step)
    return {
        "gflop": gflop,
        "gemm_gflops": gemm_gflops(),
        "capability": cpu_capability(),
        "faces": len(faces),
        "edges": int(edges_t.shape[0]),
        "parts": model.n_parts,
        "step_s": statistics.median(step_times),
        "chamfer_s": statistics.median(chamfer_times),
        "cpu_s": statistics.median(cpu_times),
        "sys_s": (usage1.ru_stime - usage0.ru_stime) / steps,
        "faults": (usage1.ru_minflt - usage0.ru_minflt) / steps,
        "malloc": "kept" if kept else "default",
        "peak_mb": (rss1 - rss0) / 1024.0,
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }


def quality(preset: str, n_points: int, threads: int, seed: int) -> dict:
    """Fit ``preset``'s 3D prior to a torus sampled with ``n_points`` points; score hull and result."""
    import numpy as np
    import torch
    import trimesh

    from dhsp_lite.config import load_preset
    from dhsp_lite.prior3d.fit import fit_prior3d
    from dhsp_lite.prior3d.remesh import convex_hull_mesh

    torch.set_num_threads(threads)
    gt = trimesh.creation.torus(0.35, 0.15)  # bounding box 1 x 1 x 0.3: already the scoring frame
    points = trimesh.sample.sample_surface(gt, n_points, seed=seed + 1)[0]
    cfg = load_preset(preset).prior3d
    t0 = time.perf_counter()
    hull = convex_hull_mesh(points, cfg.init_faces)
    hull_s = time.perf_counter() - t0
    res = fit_prior3d(points, cfg, seed=seed, progress=False)
    wall = time.perf_counter() - t0
    try:
        from dhsp_lite.evaluation.metrics import geometry_metrics

        def score(v: np.ndarray, f: np.ndarray) -> dict:
            m = geometry_metrics(trimesh.Trimesh(v, f, process=False), gt, seed=0)
            return {k: float(m[k]) for k in m}

        scorer = "dhsp_lite.evaluation.metrics.geometry_metrics"
    except ImportError:  # pragma: no cover
        from scipy.spatial import cKDTree

        def score(v: np.ndarray, f: np.ndarray) -> dict:
            a = trimesh.sample.sample_surface(trimesh.Trimesh(v, f, process=False), 100_000, seed=0)[0]
            b = trimesh.sample.sample_surface(gt, 100_000, seed=1)[0]
            da, db = cKDTree(b).query(a)[0], cKDTree(a).query(b)[0]
            p, r = (da < 0.01).mean(), (db < 0.01).mean()
            f1 = 200 * p * r / max(p + r, 1e-12)
            return {"f1": f1, "precision1": 100 * p, "recall1": 100 * r, "cd": da.mean() + db.mean()}

        scorer = "local KD-tree F-score"
    return {
        "preset": preset,
        "hull": score(*hull),
        "fit": score(res.vertices, res.faces),
        "faces": len(res.faces),
        "hull_s": hull_s,
        "seconds": wall,
        "steps": list(load_preset(preset).prior3d.stage_steps),
        "stage_faces": [cfg.init_faces, *cfg.stage_faces[1:]],
        "scorer": scorer,
        "threads": threads,
    }


def _write(path: Path, name: str, body: str) -> None:
    from dhsp_lite.evaluation.tables import write_section  # imported here: the timed child processes skip it

    write_section(path, name, body, title="# 3D-prior benchmarks")


def main(argv: list[str] | None = None) -> None:
    """Parse arguments, run every size in a subprocess, print and write the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--faces", type=int, nargs="+", default=list(EARLIER_REFERENCE))
    parser.add_argument("--threads", type=int, nargs="+", default=[2])
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--channels", type=int, default=64)
    parser.add_argument("--res-blocks", type=int, default=6)
    parser.add_argument("--samples", type=int, default=10000)
    parser.add_argument("--points", type=int, default=25000)
    parser.add_argument(
        "--max-part-faces",
        type=int,
        default=10**9,
        help="split meshes above this size into parts (default: never)",
    )
    parser.add_argument("--no-write", action="store_true", help="do not write docs/BENCH_PRIOR3D.md")
    parser.add_argument(
        "--quality",
        type=str,
        nargs="+",
        default=None,
        metavar="PRESET",
        help="instead of timing steps, fit these presets to a torus and score them",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--malloc", choices=("kept", "default", "both"), default="both",
                        help="the heap of the timed processes: kept as the fits keep it, glibc's default, or one row each")
    parser.add_argument("--_child", type=str, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--_malloc", type=str, default="kept", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args._child is not None:
        n_faces, threads = (int(x) for x in args._child.split(","))
        res = run_one(
            n_faces,
            threads,
            args.steps,
            args.warmup,
            args.channels,
            args.res_blocks,
            args.samples,
            args.points,
            args.max_part_faces,
            keep_memory=args._malloc == "kept",
        )
        print(json.dumps(res))
        return

    load_before = os.getloadavg()
    from benchmarks.records import shown_command  # imported here: the timed child processes skip it

    cmdline = shown_command("python -m benchmarks.bench_prior3d", argv)
    if args.quality:
        rows = []
        for preset in args.quality:
            q = quality(preset, args.points, args.threads[0], args.seed)
            h, f = q["hull"], q["fit"]
            rows.append(
                f"| {preset} | {q['stage_faces']} / {q['steps']} | {h['f1']:.1f} | {f['f1']:.1f} | "
                f"{f['precision1']:.1f} / {f['recall1']:.1f} | "
                f"{h.get('f05', float('nan')):.1f} | {f.get('f05', float('nan')):.1f} | "
                f"{h['cd']:.4f} | {f['cd']:.4f} | {f.get('nc', float('nan')):.3f} | "
                f"{q['seconds']:.0f} |"
            )
            print(rows[-1], flush=True)
        load_after = os.getloadavg()
        body = (
            "## Quality: torus (non-convex, genus 1)\n\n"
            f"- command: `{cmdline.strip()}`; date {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}; "
            f"{_cpu_name()}; torch threads {args.threads[0]}; seed {args.seed}\n"
            f"- load average before {load_before[0]:.2f}, after {load_after[0]:.2f} (other jobs on the CPU "
            "inflate the wall time)\n"
            f"- input: {args.points} points sampled on `trimesh.creation.torus(0.35, 0.15)` (box 1 x 1 x 0.3, "
            f"the scoring frame); scores by {q['scorer']} (docs/EVALUATION.md protocol: 100k samples each side).\n"
            "- the fit stays genus 0 (hull topology): the hole is spanned by a membrane, which costs precision.\n\n"
            "| preset | faces / steps per stage | hull F@1% | fit F@1% | fit P / R @1% | hull F@0.5% "
            "| fit F@0.5% | hull CD | fit CD | fit NC | wall s (hull + fit + remesh) |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows)
        )
        print(body)
        if not args.no_write:
            _write(DOC, "quality", body)
        return
    from benchmarks.flops import efficiency

    tables = []
    torch_version = "?"
    mallocs = ("kept", "default") if args.malloc == "both" else (args.malloc,)
    for threads in args.threads:
        rows = []
        for n_faces, malloc in ((n, m) for n in args.faces for m in mallocs):
            cmd = [
                sys.executable,
                "-m",
                "benchmarks.bench_prior3d",
                "--_child",
                f"{n_faces},{threads}",
                "--steps",
                str(args.steps),
                "--warmup",
                str(args.warmup),
                "--channels",
                str(args.channels),
                "--res-blocks",
                str(args.res_blocks),
                "--samples",
                str(args.samples),
                "--points",
                str(args.points),
                "--max-part-faces",
                str(args.max_part_faces),
                "--_malloc",
                malloc,
            ]
            out = subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=DOC.parents[1]).stdout
            res = json.loads(out.strip().splitlines()[-1])
            torch_version = res["torch"]
            ref = EARLIER_REFERENCE.get(n_faces)
            rows.append(
                f"| {n_faces} | {res['faces']} | {res['edges']} | {res['parts']} | {res['malloc']} | "
                f"{res['step_s']:.3f} | {res['cpu_s']:.3f} | {res['sys_s']:.3f} | {res['faults']:,.0f} | "
                f"{res['chamfer_s']:.3f} | {res['gflop']:.2f} | "
                f"{efficiency(res['gflop'], res['step_s'], res['gemm_gflops'])} | {res['peak_mb']:.0f} | "
                f"{ref if ref is not None else '-'} |"
            )
            print(rows[-1], flush=True)
        header = (
            f"### {threads} torch thread(s)\n\n"
            f"float32 GEMM ceiling (1024² matrix product): {res['gemm_gflops']:.1f} GFLOP/s; torch kernels "
            f"{res['capability']}\n\n"
            "| target faces | faces | edges | parts | heap | s / step (median) | CPU s / step | of which system s "
            "| page faults / step | of which Chamfer s | GFLOP / step | rate, share of GEMM | peak RSS added (MB) "
            "| earlier reference s / step |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
        )
        tables.append(header + "\n" + "\n".join(rows))
    load_after = os.getloadavg()
    text = (
        "## Step time\n\n"
        f"- command: `{cmdline.strip()}`\n"
        f"- date: {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}\n"
        f"- machine: {_cpu_name()}, {os.cpu_count()} logical CPUs; Python {platform.python_version()}, "
        f"torch {torch_version}\n"
        f"- load average (1/5/15 min) before: {load_before[0]:.2f} / {load_before[1]:.2f} / {load_before[2]:.2f}, "
        f"after: {load_after[0]:.2f} / {load_after[1]:.2f} / {load_after[2]:.2f}. Other jobs shared the CPU "
        "when the load is above ~0.5: timings are then inflated; rerun on a quiet machine.\n"
        f"- one step: PriorNet ({args.channels} channels, {args.res_blocks} residual blocks x 3 MeshConvs) "
        f"forward + vertex averaging + {args.samples} differentiable surface samples + KD-tree Chamfer "
        f"vs {args.points} points + edge loss + backward + Adam; median of {args.steps} steps after "
        f"{args.warmup} warm-up steps; mesh = decimated icosphere; each size in a fresh process.\n"
        "- GFLOP / step: the matrix products and convolutions of one step's forward and backward pass "
        "(`torch.utils.flop_counter`; gathers, the KD-tree and Adam are not arithmetic it counts); rate = "
        "GFLOP / s per step, and its share of the float32 GEMM ceiling at the same thread count.\n"
        "- heap: `kept` = the fits' `dhsp_lite.memory.keep_freed_memory` (glibc keeps freed blocks for "
        "reuse), `default` = glibc's thresholds; system s and page faults: `getrusage` over the timed steps, "
        "per step (the kernel's time, mostly faulting in and zeroing the pages of freed tensors).\n"
        "- memory: `ru_maxrss` after the steps minus before the model was built (peak resident set "
        "added by the model, its activations and gradients, and the KD-trees; includes torch's CPU "
        "allocator, which tracemalloc does not see).\n"
        "- reference column: measured before the project started (a throw-away prototype, other machine "
        "state).\n- target: 25k points on an ellipsoid (semi-axes 0.55 / 0.45 / 0.5) around the sphere mesh (radius 0.5), i.e. close to the surface as mid-fit; far-apart clouds make the KD-tree queries several times slower.\n\n"
        + "\n\n".join(tables)
        + "\n"
    )
    print()
    print(text)
    if not args.no_write:
        _write(DOC, "steps", text)
        print(f"wrote {DOC}")


if __name__ == "__main__":
    main()
