"""Benchmark the executors of the quality benchmark: the local process pool vs a Dask LocalCluster.

The same small grid (``--cases`` tiny cases: the ``ci`` preset cut to a couple of seconds per case,
as in the tests) runs through both executors with 2 workers each, back to back, ``--rounds`` times
in alternating order. Each run is timed in three parts:

- **start**: from making the executor until the workers have imported the benchmark (one 2-s
  warm-up task per worker; the pool may hand both to one worker, counted as ``workers warmed``):
  process spawn, imports, and for Dask the scheduler, the nannies and the worker plugin;
- **grid**: :func:`benchmarks.quality.run_quality` on the warm executor (the per-task cost:
  sending the case, and for Dask returning the records to the client, which appends them);
- **close**: shutting the workers down.

For scale, the same grid first runs once in this process, one case after the other (``--jobs 1``):
with 2 workers a grid cannot take much less than half of that. Every record of the two executors
is also compared (all fields but dates and timings), as in ``tests/test_executors.py``.

Usage::

    python -m benchmarks.bench_executors                 # writes docs/BENCH_EXECUTORS.md
    python -m benchmarks.bench_executors --out -         # print only

The machine is shared with other jobs: the load average is recorded with every run.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import torch

from benchmarks.quality import run_quality
from benchmarks.records import read_records, shown_command
from dhsp_lite.evaluation.methods import ScoreConfig, cpu_model
from dhsp_lite.evaluation.tables import write_keeping_notes
from dhsp_lite.executors import Executor, make_executor
from dhsp_lite.sweep import tiny_preset

METHODS = ("hull", "start", "3d_only", "p2m_s", "hybrid", "hybrid_vc")
SCORE = ScoreConfig(n_samples=20_000, emd_samples=100, render_size=32, n_views=2, niqe_size=None)
SHAPES = ("sphere", "torus", "star", "blob", "plane", "table", "mug", "kc_spot")
VOLATILE = {"date", "seconds", "tuning_seconds", "prior3d_seconds", "texture_seconds", "seconds_2d"}


def _warm(seconds: float) -> int:
    """A warm-up task: import the benchmark and hold the worker ``seconds`` (so each worker gets one)."""
    import benchmarks.quality  # noqa: F401

    time.sleep(seconds)
    return os.getpid()


def time_run(kind: str, cases: list[tuple[str, str]], results: Path, workers: int) -> dict:
    """One timed run of the grid through ``kind`` ("pool", "dask" or "inline": this process) into ``results``."""
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    if kind == "inline":
        workers = 1
    ex: Executor = make_executor("local" if kind == "dask" else None, jobs=workers)
    pids = {fut.result() for _, fut in ex.map_unordered(_warm, [(2.0,)] * workers)}
    t1 = time.perf_counter()
    n = run_quality(tiny_preset(), cases, METHODS, jobs=workers, results=results, score=SCORE, log=lambda m: None,
                    scheduler=ex)
    t2 = time.perf_counter()
    ex.close()
    t3 = time.perf_counter()
    return {"kind": kind, "load": load, "start": t1 - t0, "grid": t2 - t1, "close": t3 - t2, "total": t3 - t0,
            "records": n, "workers_seen": len(pids)}


def _comparable(path: Path) -> dict:
    return {(r["shape"], r["condition"], r["method"]): {k: v for k, v in r.items() if k not in VOLATILE}
            for r in read_records(path)}


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=4, help=f"tiny cases (shapes of {', '.join(SHAPES)}, at pts1k)")
    p.add_argument("--rounds", type=int, default=2, help="pool and Dask runs each, alternating")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default="docs/BENCH_EXECUTORS.md", help="report file, or - to print only")
    args = p.parse_args(argv)
    cases = [(s, "pts1k") for s in SHAPES[: args.cases]]
    load_before = os.getloadavg()
    runs = []
    same = True
    with tempfile.TemporaryDirectory() as tmp:
        serial = time_run("inline", cases, Path(tmp) / "inline.jsonl", 1)
        print(f"this process, one case after the other: grid {serial['grid']:.1f} s (load {serial['load']:.1f})",
              flush=True)
        for r in range(args.rounds):
            order = ("pool", "dask") if r % 2 == 0 else ("dask", "pool")
            paths = {}
            for kind in order:
                paths[kind] = Path(tmp) / f"{kind}-{r}.jsonl"
                run = {"round": r + 1, **time_run(kind, cases, paths[kind], args.workers)}
                runs.append(run)
                print(f"round {run['round']} {kind:4s}: start {run['start']:5.1f} s, grid {run['grid']:5.1f} s, "
                      f"close {run['close']:4.1f} s, total {run['total']:5.1f} s (load {run['load']:.1f})", flush=True)
            same &= _comparable(paths["pool"]) == _comparable(paths["dask"])
    load_after = os.getloadavg()

    def mean(kind: str, key: str) -> float:
        vals = [run[key] for run in runs if run["kind"] == kind]
        return sum(vals) / len(vals)

    lines = [
        "# Executors: local process pool vs Dask LocalCluster",
        "",
        "- command: `" + shown_command("python -m benchmarks.bench_executors", argv) + "`",
        f"- date: {_dt.datetime.now().isoformat(timespec='minutes')}",
        f"- torch {torch.__version__}, CPU: {cpu_model()} ({os.cpu_count()} cores), {platform.python_version()}",
        f"- grid: {len(cases)} tiny cases ({', '.join(s for s, _ in cases)} at pts1k; the `ci` preset cut to "
        f"seconds, methods {', '.join(METHODS)}), {args.workers} workers of one torch thread each",
        f"- load average at start (1/5/15 min): {load_before[0]:.2f} / {load_before[1]:.2f} / {load_before[2]:.2f}, "
        f"at the end {load_after[0]:.2f}: the 2 cores were shared with other jobs, so the times are upper bounds "
        "and only runs next to each other compare",
        f"- records of the two executors identical in every field but dates and timings: {'yes' if same else 'NO'}",
        f"- the same grid in this process, one case after the other: {serial['grid']:.1f} s (load "
        f"{serial['load']:.1f}); half of it, {serial['grid'] / 2:.1f} s, is about the least 2 workers can take",
        "",
        "| round | executor | start (s) | grid (s) | close (s) | total (s) | workers warmed | load (1 min) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for run in runs:
        name = "process pool" if run["kind"] == "pool" else "Dask LocalCluster"
        lines.append(f"| {run['round']} | {name} | {run['start']:.1f} | {run['grid']:.1f} | {run['close']:.1f} | "
                     f"{run['total']:.1f} | {run['workers_seen']} | {run['load']:.1f} |")
    lines += [
        "",
        f"Means over the rounds: process pool {mean('pool', 'total'):.1f} s total ({mean('pool', 'start'):.1f} s "
        f"start, {mean('pool', 'grid'):.1f} s grid), Dask LocalCluster {mean('dask', 'total'):.1f} s total "
        f"({mean('dask', 'start'):.1f} s start, {mean('dask', 'grid'):.1f} s grid).",
        "",
    ]
    text = "\n".join(lines)
    if args.out == "-":
        print(text)
    else:
        write_keeping_notes(Path(args.out), text)
        print(f"wrote {args.out}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
