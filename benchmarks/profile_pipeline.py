"""Where the pipeline's time goes: a cProfile of one in-memory run, grouped by kind of work.

Runs :func:`dhsp_lite.pipeline.reconstruct_points` on a data_gen example under ``cProfile``
and sorts every function's *own* time into groups: network arithmetic (torch forward and
backward, optimiser), nearest-neighbour search (scipy KD-trees), UV atlas (xatlas), surface
projection (trimesh / embree closest points), remeshing (pymeshlab) and everything else.
``--step-scale`` multiplies every stage's step count (e.g. 0.1 for a quick look: the per-step
work shrinks, the once-per-stage work does not), so a short profile shows the fixed costs at
full size. Prints markdown and writes ``docs/PROFILE.md`` (``--out -`` prints only).

    python -m benchmarks.profile_pipeline [--preset default] [--step-scale 1.0] [--shape blob]
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import datetime
import os
import platform
import pstats
import sys
import time
from pathlib import Path

import torch

from benchmarks.records import ROOT
from data_gen import make_shape, sample_colored_points
from dhsp_lite.config import Preset, load_preset
from dhsp_lite.evaluation.tables import write_keeping_notes
from dhsp_lite.io import PointCloud
from dhsp_lite.pipeline import RunSettings, reconstruct_points

#: (group, substrings of "file:function") — first match wins; order matters.
GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    # scipy's KD-tree queries run in worker threads (``workers=2``): the main thread waits on a lock
    ("nearest neighbours (scipy KD-tree)", ("cKDTree", "_ckdtree", "scipy/spatial", "'acquire' of '_thread.lock")),
    ("UV atlas (xatlas)", ("xatlas",)),
    ("remeshing (pymeshlab, point-cloud-utils watertight)",
     ("pymeshlab", "meshing_", "generate_", "apply_filter", "filter_function", "make_mesh_watertight")),
    ("surface projection (closest points)",
     ("closest_points_on_mesh", "trimesh/proximity", "trimesh/triangles", "embree", "rtree")),
    ("torch backward (autograd)", ("run_backward", "torch/autograd", "_engine_run_backward")),
    ("optimiser (Adam)", ("torch/optim",)),
    ("torch forward ops", ("torch/", "built-in method torch.", "torch._C", "of 'torch._C", "method 'index_", "'torch.")),
)


def _group(key: tuple[str, int, str]) -> str:
    text = f"{key[0]}:{key[2]}"
    for name, needles in GROUPS:
        if any(n in text for n in needles):
            return name
    return "other Python / numpy"


def scaled(preset: Preset, factor: float) -> Preset:
    """The preset with every stage's step count multiplied by ``factor`` (at least 1 step)."""
    if factor == 1.0:
        return preset

    def s(n: int) -> int:
        return max(1, round(n * factor))

    p3 = dataclasses.replace(preset.prior3d, stage_steps=tuple(s(n) for n in preset.prior3d.stage_steps))
    p2 = dataclasses.replace(preset.prior2d, dip=dataclasses.replace(preset.prior2d.dip, steps=s(preset.prior2d.dip.steps)),
                             cleanup_steps=s(preset.prior2d.cleanup_steps))
    tx = dataclasses.replace(preset.texture, dip=dataclasses.replace(preset.texture.dip, steps=s(preset.texture.dip.steps)))
    return dataclasses.replace(preset, prior3d=p3, prior2d=p2, texture=tx)


def profile_run(preset: Preset, shape: str, n_points: int, seed: int) -> tuple[pstats.Stats, float, list[dict]]:
    """Profile one run; return the stats, the wall time and the per-stage log."""
    gt = make_shape(shape)
    pc: PointCloud = sample_colored_points(gt, n_points, seed=seed)
    settings = RunSettings(preset=preset, device="cpu", seed=seed)
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    _, state = reconstruct_points(pc, settings, progress=False)
    prof.disable()
    return pstats.Stats(prof), time.perf_counter() - t0, state.log


def tables(stats: pstats.Stats, wall: float, top: int) -> str:
    """Markdown: time per group, then the top functions by own time."""
    groups: dict[str, float] = {}
    rows = []
    for key, (_, ncalls, tottime, cumtime, _) in stats.stats.items():  # type: ignore[attr-defined]
        g = _group(key)
        groups[g] = groups.get(g, 0.0) + tottime
        rows.append((tottime, ncalls, cumtime, key, g))
    total = sum(groups.values())
    out = ["| group | own s | share |", "|---|---:|---:|"]
    for g, t in sorted(groups.items(), key=lambda kv: -kv[1]):
        out.append(f"| {g} | {t:.1f} | {100 * t / total:.1f} % |")
    out.append(f"| **total (profiled)** | {total:.1f} | wall {wall:.1f} s |")
    out += ["", f"Top {top} functions by own time:", "", "| own s | calls | cum s | function | group |",
            "|---:|---:|---:|---|---|"]
    for tottime, ncalls, cumtime, key, g in sorted(rows, reverse=True)[:top]:
        where = f"{Path(key[0]).name}:{key[1]}" if key[1] else key[0]
        out.append(f"| {tottime:.2f} | {ncalls} | {cumtime:.2f} | `{key[2]}` ({where}) | {g} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="default")
    p.add_argument("--step-scale", type=float, default=1.0, help="multiply every stage's steps by this")
    p.add_argument("--shape", default="blob")
    p.add_argument("--points", type=int, default=25000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--top", type=int, default=25)
    p.add_argument("--out", default=str(ROOT / "docs" / "PROFILE.md"), help="'-' prints only")
    a = p.parse_args(argv)
    if a.step_scale <= 0:
        raise SystemExit("--step-scale must be > 0")
    torch.set_num_threads(a.threads)
    preset = scaled(load_preset(a.preset), a.step_scale)
    stats, wall, log = profile_run(preset, a.shape, a.points, a.seed)
    stage_lines = ["| stage | s |", "|---|---:|"] + [f"| {s['stage']} | {s['seconds']:.1f} |" for s in log]
    text = "\n".join([
        "# Pipeline profile",
        "",
        f"`python -m benchmarks.profile_pipeline --preset {a.preset} --step-scale {a.step_scale} "
        f"--shape {a.shape} --points {a.points} --threads {a.threads}` on {datetime.date.today()}; "
        f"{platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
        f"load average {os.getloadavg()[0]:.2f} at the end. Times are cProfile's (its overhead included).",
        "",
        "\n".join(stage_lines),
        "",
        tables(stats, wall, a.top),
        "",
    ])
    print(text)
    if a.out != "-":
        print(f"wrote {write_keeping_notes(a.out, text)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
