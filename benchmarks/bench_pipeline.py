"""Speed budget of the whole pipeline: per-stage wall time, peak memory and quality, per preset and thread count.

Runs ``dhsp-lite reconstruct`` in a fresh process on a data_gen example (25,000 points by
default) and reads the per-stage times and the scores from its report; peak memory is the
child's ``ru_maxrss``. ``--before DIR`` also runs the same cases with the code of another
checkout (``PYTHONPATH=DIR``, e.g. a ``git worktree`` of an earlier commit), interleaved with
this checkout's, so that before and after are measured side by side in one run; ``--variant
KEY=VALUE ...`` runs this checkout once more with those preset settings changed (``with_changes``),
beside the others (repeat ``--variant`` for several, each its own row). Also runs a
1M-point input at the ci preset to show that memory stays bounded when a scan has far more points
than the preset uses. Prints a markdown table and writes it to ``docs/BENCH_PIPELINE.md`` (the
hand notes below the marker are kept).

    python -m benchmarks.bench_pipeline [--presets ci default] [--threads 1 2] [--before DIR] [--variant KEY=VALUE ...]... [--points 25000] [--big 1000000]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from benchmarks.records import ROOT, parse_changes, shown_arg
from data_gen import make_shape, sample_colored_points, write_example
from dhsp_lite.config import load_preset, with_changes
from dhsp_lite.evaluation.methods import cpu_model
from dhsp_lite.evaluation.tables import write_keeping_notes
from dhsp_lite.io import write_point_cloud

# the child reports its own peak resident memory (KiB) as the last line of stderr
# its first argument is a JSON object of preset changes (``--variant``; ``{}`` for none), applied to
# the preset the CLI loads
# (``with_changes`` is imported only for a variant: a ``--before`` checkout older than it runs without one)
_CHILD = (
    "import json, resource, sys; import dhsp_lite.cli as cli\n"
    "changes = json.loads(sys.argv.pop(1)); load = cli.load_preset\n"
    "if changes:\n"
    "    from dhsp_lite.config import with_changes\n"
    "    cli.load_preset = lambda name=None: with_changes(load(name), changes)\n"
    "rc = cli.main(sys.argv[1:])\n"
    "print('peak_rss_kib', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr); sys.exit(rc)"
)


def run_case(
    input_path: Path, out: Path, preset: str, extra: list[str], code: Path | None = None,
    changes: dict[str, str] | None = None,
) -> tuple[dict, float]:
    """Run the CLI in a child process; return its report and its peak RSS in MiB.

    ``code``: a checkout whose ``dhsp_lite`` the child imports instead of this one (None: this one).
    ``changes``: preset settings changed for this run (``with_changes``; None: the preset as it is).
    """
    cmd = [sys.executable, "-c", _CHILD, json.dumps(changes or {}), "reconstruct", str(input_path), "-o", str(out),
           "--preset", preset, "--quiet", *extra]
    env = dict(os.environ)
    if code is not None:  # `python -c` puts the working folder first on sys.path: run it in the checkout
        env["PYTHONPATH"] = os.pathsep.join([str(code), *filter(None, [env.get("PYTHONPATH")])])
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=code or ROOT)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    peak_kib = int(proc.stderr.strip().splitlines()[-1].split()[-1])
    return json.loads((out / "report.json").read_text()), peak_kib / 1024.0


def _split(report: dict) -> str:
    """The iterations' seconds as ``2D / cleanups`` (their 2D steps, their 3D cleanups) from a run's report."""
    its = [s for s in report["stages"] if s["stage"].startswith("hybrid")]
    return f"{sum(s.get('seconds_2d', 0.0) for s in its):.1f} / {sum(s.get('seconds_3d', 0.0) for s in its):.1f}"


def paper_fraction(name: str) -> dict:
    """Rough share of the paper's arithmetic that a preset does (steps x size x width^2 per stage)."""
    def work(p):
        p3, p2, tx = p.prior3d, p.prior2d, p.texture
        w3 = sum(s * f for s, f in zip(p3.stage_steps, p3.stage_faces, strict=True)) * p3.channels**2 * p3.res_blocks
        w3 += p2.iterations * p2.cleanup_steps * p3.stage_faces[-1] * p3.channels**2 * p3.res_blocks
        w2 = p2.iterations * p2.dip.steps * p2.resolution**2 * p2.dip.channels**2
        wt = tx.dip.steps * tx.resolution**2 * tx.dip.channels**2
        return w3, w2 + wt

    ours, paper = work(load_preset(name)), work(load_preset("paper"))
    return {"3d": ours[0] / paper[0], "2d": ours[1] / paper[1]}


def _revision(code: Path) -> str:
    """The short commit of a checkout (and '+' when its work tree has changes), or '?'."""
    try:
        rev = subprocess.run(["git", "-C", str(code), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(code), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "?"
    return rev + ("+" if dirty else "")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["ci", "default"])
    parser.add_argument("--threads", nargs="+", type=int, default=[1], help="torch threads of each run")
    parser.add_argument("--before", default=None, help="a checkout of earlier code, run beside this one")
    parser.add_argument("--points", type=int, default=25000)
    parser.add_argument("--shape", default="blob")
    parser.add_argument("--big", type=int, default=1_000_000, help="points of the large-input case (0: skip)")
    parser.add_argument("--variant", nargs="+", action="append", default=None, metavar="KEY=VALUE",
                        help="also run this checkout with these preset settings changed, beside it "
                             "(e.g. prior3d.channels=48); repeat for several variants")
    parser.add_argument("--out", default=str(ROOT / "docs" / "BENCH_PIPELINE.md"), help="the report ('-': print only)")
    args = parser.parse_args(argv)
    if any(t < 1 for t in args.threads):
        parser.error("--threads must be >= 1")
    codes = [("after", ROOT)]
    if args.before:
        before = Path(args.before).resolve()
        if not (before / "dhsp_lite" / "__init__.py").exists():
            parser.error(f"--before {before}: no dhsp_lite package there")
        codes.insert(0, ("before", before))
    revisions = {name: _revision(code) for name, code in codes}
    labels = {name: f"{name} ({rev})" for name, rev in revisions.items()}
    variants: dict[str, dict[str, str]] = {}
    for number, items in enumerate(args.variant or [], start=1):
        try:
            variant = parse_changes(items, "--variant")
        except ValueError as exc:
            parser.error(str(exc))
        for preset in args.presets:
            with_changes(load_preset(preset), variant)  # a bad key fails here, not after an hour
        name = f"variant{number}"
        variants[name] = variant
        codes.append((name, ROOT))
        labels[name] = f"after ({revisions['after']}) [{';'.join(f'{k}={v}' for k, v in variant.items())}]"

    rows, notes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        inp, gt = write_example(tmp / "ex", shape=args.shape, n_points=args.points, seed=0)
        for preset in args.presets:
            for threads in args.threads:
                for name, code in codes:  # before and after next to each other
                    load = os.getloadavg()[0]
                    report, peak = run_case(inp, tmp / f"{preset}-{threads}-{name}", preset,
                                            ["--gt", str(gt), "--threads", str(threads)],
                                            code if name == "before" else None,
                                            variants.get(name))
                    st = {s["stage"]: s["seconds"] for s in report["stages"]}
                    hybrid = sum(v for k, v in st.items() if k.startswith("hybrid"))
                    m, tm = report["metrics"], report.get("texture_metrics", {})
                    rows.append((labels[name], preset, threads, args.points, st.get("prior3d", 0.0), hybrid,
                                 st.get("texture", 0.0), report["seconds_total"], peak, m["f1"], tm.get("psnr"),
                                 tm.get("color_error"), max(load, os.getloadavg()[0]), _split(report)))
                    print(" | ".join(str(x) for x in rows[-1]), flush=True)
        if args.big:
            pc = sample_colored_points(make_shape(args.shape), args.big, seed=1)
            big = tmp / "big.ply"
            write_point_cloud(big, pc)
            load = os.getloadavg()[0]
            report, peak = run_case(big, tmp / "big", "ci", ["--threads", str(args.threads[0])])
            st = {s["stage"]: s["seconds"] for s in report["stages"]}
            hybrid = sum(v for k, v in st.items() if k.startswith("hybrid"))
            rows.append((labels["after"], "ci", args.threads[0], args.big, st.get("prior3d", 0.0), hybrid,
                         st.get("texture", 0.0), report["seconds_total"], peak, float("nan"), None, None,
                         max(load, os.getloadavg()[0]), _split(report)))
            notes.append(f"The {args.big:,}-point input is read, checked and subsampled to the preset's "
                         f"{load_preset('ci').n_points:,} points; its peak memory is the row's peak.")

    header = ("| code | preset | threads | input points | 3D prior s | 3D↔2D iterations s (2D / cleanups) | texture s "
              "| total s | peak MiB | F@1 % | texture PSNR dB | colour error | load |\n"
              "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    lines = [header]
    for r in rows:
        psnr = "–" if r[10] is None else f"{r[10]:.2f}"
        err = "–" if r[11] is None else f"{r[11]:.4f}"
        f1 = "–" if np.isnan(r[9]) else f"{r[9]:.1f}"
        lines.append(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:,} | {r[4]:.1f} | {r[5]:.1f} ({r[13]}) | {r[6]:.1f} | {r[7]:.1f} "
                     f"| {r[8]:.0f} | {f1} | {psnr} | {err} | {r[12]:.1f} |")
    fractions = [f"`{p}`: {100 * f['3d']:.2g} % of the paper's 3D-prior arithmetic, {100 * f['2d']:.2g} % of its "
                 f"2D-prior arithmetic" for p, f in ((p, paper_fraction(p)) for p in args.presets)]
    # the command as run, with the earlier checkout named by its commit instead of this machine's path
    shown_args = [f"CHECKOUT_OF_{revisions['before']}" if args.before and a == args.before else shown_arg(a)
                  for a in (sys.argv[1:] if argv is None else argv)]
    machine = (f"{cpu_model()}, {os.cpu_count()} cores, torch {torch.__version__}; the load column is the "
               "highest 1-minute load average seen around the run (other jobs: the times are upper bounds)")
    text = "\n".join([
        "# Pipeline speed budget",
        "",
        f"`python -m benchmarks.bench_pipeline {' '.join(shown_args)}` on {datetime.date.today()}, "
        f"shape `{args.shape}`; {machine}.",
        "",
        *lines,
        "",
        *[f"- {n}" for n in notes],
        *[f"- {f}" for f in fractions],
        "- Budget: `default` ≤ 600 s, `ci` ≤ 60 s for a 25k-point input on this 2-core machine.",
        "",
    ])
    print(text)
    if args.out != "-":  # "-": print only
        write_keeping_notes(args.out, text)


if __name__ == "__main__":
    main()

