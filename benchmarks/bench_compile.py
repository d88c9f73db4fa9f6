"""Does ``torch.compile`` pay for itself on this CPU? The two networks of a run, eager vs compiled.

For each network at the preset's sizes -- the 3D prior's MeshConv net on a closed mesh of the
first stage's face count, and the XYZ map's DIP skip net at the map's resolution and width -- one
training step (forward, a scalar loss, backward, Adam) is timed ``--steps`` times eager, then the
same network wrapped in ``torch.compile`` (inductor, static shapes) is timed the same way. The
compiled net's first step holds the compilation. A run of the preset takes the steps its config
says (3D prior: every stage; XYZ map: the DIP steps of every 3D <-> 2D iteration), so the table
says how many seconds compiling would save in one run, net of its compile time (a run starts a
fresh process: the compile is paid every run, and the second stage's mesh has other shapes).

Usage::

    python -m benchmarks.bench_compile                     # default preset, 1 thread -> docs/BENCH_COMPILE.md
    python -m benchmarks.bench_compile --preset ci --out -  # print only
"""

from __future__ import annotations

import argparse
import datetime
import os
import statistics
import time
from collections.abc import Callable

import torch
import trimesh

from benchmarks.records import shown_command
from dhsp_lite.config import Preset, load_preset
from dhsp_lite.evaluation.methods import cpu_capability, cpu_model
from dhsp_lite.evaluation.tables import markdown_table, write_keeping_notes
from dhsp_lite.prior2d.dip import SkipNet
from dhsp_lite.prior3d.fit import MeshPriorModel
from dhsp_lite.prior3d.remesh import decimate


def time_steps(loss_fn: Callable[[], torch.Tensor], params, steps: int) -> list[float]:
    """Seconds of each of ``steps`` training steps (zero_grad, loss, backward, Adam)."""
    opt = torch.optim.Adam(params, lr=1e-4)
    out = []
    for _ in range(steps):
        t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        loss_fn().backward()
        opt.step()
        out.append(time.perf_counter() - t0)
    return out


def prior3d_net(preset: Preset) -> tuple[torch.nn.Module, Callable[[torch.nn.Module], Callable]]:
    """The 3D prior's model on a sphere of the first stage's face count, and its loss maker."""
    sphere = trimesh.creation.icosphere(subdivisions=5)
    v, f = decimate(sphere.vertices, sphere.faces, preset.prior3d.stage_faces[0])
    model = MeshPriorModel(v, f, preset.prior3d, seed=0)
    return model, lambda m: (lambda: m().square().sum())


def compile_prior_nets(model: MeshPriorModel) -> MeshPriorModel:
    """Compile each part's MeshConv net in place (the KD-tree Chamfer and the gathers around it stay eager)."""
    for i, net in enumerate(model.nets):
        model.nets[i] = torch.compile(net, dynamic=False)
    return model


def compare(name: str, model: torch.nn.Module, compiled: Callable, loss_of, steps: int, run_steps: int) -> list:
    """One table row: eager vs compiled (``compiled(model)``) step time, and what compiling saves in a run."""
    eager = time_steps(loss_of(model), model.parameters(), steps)
    comp = time_steps(loss_of(compiled(model)), model.parameters(), steps)
    e, c = statistics.median(eager[2:]), statistics.median(comp[2:])
    compile_s = comp[0] - e
    saved = run_steps * (e - c) - compile_s
    return [name, f"{e:.3f}", f"{c:.3f}", f"{e / c:.2f}×", f"{compile_s:.1f}", run_steps, f"{saved:+.1f}",
            "yes" if saved > 0 else "no"]


def main(argv: list[str] | None = None) -> int:
    """Time both networks eager and compiled; print and write the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="default")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--steps", type=int, default=15, help="timed steps per network and mode (first 2 skipped)")
    p.add_argument("--out", default="docs/BENCH_COMPILE.md", help="'-': print only")
    p.add_argument("--warm-cache", action="store_true",
                   help="let inductor use its on-disk caches (a second run on one machine); default: "
                        "caches off, the compile a fresh machine pays")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    import torch._inductor.config as inductor_config

    inductor_config.force_disable_caches = not args.warm_cache
    preset = load_preset(args.preset)
    rows = []
    model, loss_of = prior3d_net(preset)
    rows.append(compare(f"3D prior net, {preset.prior3d.stage_faces[0]} faces, {preset.prior3d.channels} ch",
                        model, compile_prior_nets, loss_of, args.steps,
                        sum(preset.prior3d.stage_steps)))
    dip, res = preset.prior2d.dip, preset.prior2d.resolution
    net = SkipNet(dip.input_channels, 3, dip.channels, dip.depth)
    z = torch.randn(1, dip.input_channels, res, res, generator=torch.Generator().manual_seed(0))
    rows.append(compare(f"XYZ-map DIP, {res}², {dip.channels} ch", net, lambda m: torch.compile(m, dynamic=False),
                        lambda m: (lambda: m(z).square().mean()),
                        args.steps, dip.steps * preset.prior2d.iterations))
    table = markdown_table(["network", "eager s/step", "compiled s/step", "speed-up", "compile s",
                            "steps per run", "s saved per run (net)", "pays back in one run?"], rows)
    text = "\n".join([
        "# torch.compile on the CPU", "",
        f"`{shown_command('python -m benchmarks.bench_compile', argv)}` on {datetime.date.today()}; "
        f"{cpu_model()} ({cpu_capability()}), {os.cpu_count()} cores, {args.threads} torch thread(s), torch "
        f"{torch.__version__}, preset `{preset.name}`; 1-minute load average at the end "
        f"{os.getloadavg()[0]:.1f} (other jobs slow both columns alike). Median of {args.steps - 2} steps; "
        "the compile time is the compiled net's first step less an eager step, "
        + ("inductor's on-disk caches on (warm if an earlier run compiled the same net)." if args.warm_cache
           else "inductor's caches off (what a fresh machine pays)."), "", table, ""])
    print(text)
    if args.out != "-":
        write_keeping_notes(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
