"""The quality benchmark: every method on every (shape, condition) case, one JSON line per result.

:func:`run_quality` runs the cases of a grid (:func:`plan_cases`) with
:func:`dhsp_lite.evaluation.methods.run_case` and appends each record (under a file lock) to a JSON-lines file
as soon as it is scored; a rerun skips the (shape, condition, method) triples already there
(:func:`done_keys`). Where the cases run is an executor (:mod:`dhsp_lite.executors`): this process,
a local process pool (whose workers append as they score) or a Dask cluster (each case is one task
that returns its records, and the client alone appends them, so a worker that dies loses its case
and nothing else). A method that failed is recorded with an ``error`` field: a resumed grid tries
it again. Every record names the package source that made it (``source``,
:func:`dhsp_lite.cache.source_fingerprint_now` when the grid started), and a case whose worker finds
the ``dhsp_lite`` files changed since then (an edit while a grid runs: each worker imports the package
afresh) writes nothing more and reports the change, so one grid's records never mix two versions.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from benchmarks.records import ROOT, append_record, read_records, shown_command
from dhsp_lite.cache import source_fingerprint_now
from dhsp_lite.config import Preset
from dhsp_lite.evaluation.methods import METHODS, ScoreConfig, cpu_capability, cpu_model, run_case
from dhsp_lite.executors import Executor, exit_if_orphaned, open_executor
from dhsp_lite.io import atomic_path

#: The results file of the repository (``docs/results/quality.jsonl`` beside this folder).
DEFAULT_RESULTS = ROOT / "docs" / "results" / "quality.jsonl"


# ----------------------------------------------------------------------------- results file


def done_keys(
    path: Path, preset_name: str | None = None, seed: int | None = None, cpu: str | None = None,
    capability: str | None = None,
) -> set[tuple[str, str, str]]:
    """(shape, condition, method) triples already in ``path`` (of ``preset_name``, ``seed``, ``cpu`` and
    ``capability`` when given).

    A method that failed (its record holds ``error``) is not done: a resumed grid tries it again.
    A record without a ``seed`` field counts as seed 0; with ``cpu`` given, a record made on another
    CPU model, or one that does not name its CPU, is not done either (results differ across machines);
    with ``capability`` given, the same for the torch kernels (``cpu_capability``: one CPU model name
    can run AVX2 kernels on one host and AVX-512 ones on another, and the fits then differ).
    """
    return {
        (r["shape"], r["condition"], r["method"])
        for r in read_records(path)
        if "error" not in r
        and (preset_name is None or r.get("preset") == preset_name)
        and (seed is None or r.get("seed", 0) == seed)
        and (cpu is None or r.get("cpu_model") == cpu)
        and (capability is None or r.get("cpu_capability") == capability)
    }


# ----------------------------------------------------------------------------- the grid


def plan_cases(grids: list[tuple[list[str], list[str]]]) -> list[tuple[str, str]]:
    """(shape, condition) cases of several grids, in order: grid by grid, condition-major, no repeats.

    Args:
        grids: (shapes, conditions) pairs; each is a full cross product.
    """
    seen: set[tuple[str, str]] = set()
    out = []
    for shapes, conditions in grids:
        for cond in conditions:
            for shape in shapes:
                if (shape, cond) not in seen:
                    seen.add((shape, cond))
                    out.append((shape, cond))
    return out


def mesh_path(mesh_dir: Path, preset: str, seed: int, shape: str, condition: str, method: str) -> Path:
    """Where :func:`save_meshes` keeps one method's mesh of one case."""
    return Path(mesh_dir) / preset / f"seed{seed}" / f"{shape}_{condition}_{method}.npz"


def save_meshes(meshes: dict, mesh_dir: Path, preset: str, seed: int, shape: str, condition: str) -> list[Path]:
    """Write each method's mesh of a case (``vertices`` (V, 3) float64, ``faces`` (F, 3) int64, GT frame) as NPZ.

    The input and the GT are not written (:func:`dhsp_lite.evaluation.conditions.make_input` remakes the input
    from the seed). Each file is written to a temporary name and renamed.

    Returns:
        The paths written.
    """
    written = []
    for method, mesh in meshes.items():
        if method in ("input", "gt") or not hasattr(mesh, "faces"):
            continue
        path = mesh_path(mesh_dir, preset, seed, shape, condition, method)
        with atomic_path(path) as tmp:
            np.savez_compressed(tmp, vertices=np.asarray(mesh.vertices, dtype=np.float64),
                                faces=np.asarray(mesh.faces, dtype=np.int64))
        written.append(path)
    return written


def check_source(expected: str | None) -> None:
    """Raise ``RuntimeError`` when the ``dhsp_lite`` source on disk is no longer ``expected`` (None: no check)."""
    if expected is None:
        return
    now = source_fingerprint_now()
    if now != expected:
        raise RuntimeError(
            f"the dhsp_lite source changed while the grid ran (fingerprint {expected} at its start, {now} now): "
            "this case writes nothing more; run the grid from a checkout nobody edits (e.g. a git worktree) "
            "and resume it"
        )


def _case_task(args: tuple) -> tuple[str, str, list[dict], float, str | None]:
    """One case as one task: (shape, condition, its records, seconds, error or None).

    ``args`` is the tuple :func:`run_quality` builds. When its results path is set (a worker on this
    machine) every record is also appended there as soon as it is scored; otherwise (Dask) the
    client appends the returned records. Records scored before a failure of the whole case are
    returned too. Before it starts and before each record is kept, the package source is checked
    against ``extra["source"]`` (:func:`check_source`), and a pool worker whose grid was killed
    ends there without writing (:func:`dhsp_lite.executors.exit_if_orphaned`).
    """
    shape, condition, preset, methods, seed, results, score, skip, extra, texture, mesh_dir = args
    t0 = time.perf_counter()
    records: list[dict] = []
    meshes: dict = {}
    try:
        exit_if_orphaned()
        check_source(extra.get("source"))

        def keep(rec: dict) -> None:
            exit_if_orphaned()
            check_source(extra.get("source"))
            if results is not None:
                append_record(results, rec)
            records.append(rec)

        run_case(shape, condition, preset, methods, seed, score, skip, False, extra, texture=texture, on_record=keep,
                 meshes=meshes)
        if mesh_dir is not None:
            exit_if_orphaned()
            save_meshes(meshes, Path(mesh_dir), preset.name, seed, shape, condition)
        return shape, condition, records, time.perf_counter() - t0, None
    except Exception as exc:  # noqa: BLE001 - reported by the client, the grid goes on
        return shape, condition, records, time.perf_counter() - t0, f"{type(exc).__name__}: {exc}"


def run_quality(
    preset: Preset,
    cases: list[tuple[str, str]],
    methods: Iterable[str] = METHODS,
    jobs: int = 1,
    results: Path = DEFAULT_RESULTS,
    seed: int = 0,
    score: ScoreConfig | None = None,
    log=print,
    same_machine: bool = False,
    texture: bool = True,
    scheduler: str | Executor | None = None,
    task: Callable[[tuple], tuple] | None = None,
    mesh_dir: Path | None = None,
    rerun: bool = False,
) -> int:
    """Run every case not yet (fully) in ``results``, one task per case.

    Args:
        preset: stage sizes.
        cases: (shape, condition) pairs, most important first.
        methods: methods to run.
        jobs: worker processes (each with one torch thread): of a process pool on this machine, or
            of the Dask ``LocalCluster`` with ``scheduler="local"``; 1 without a scheduler runs in
            this process, also with one torch thread (restored afterwards).
        results: the JSON-lines file (appended to; resumed from).
        seed: seed.
        score: scoring sizes (None: :func:`~dhsp_lite.evaluation.methods.score_config_for` the preset).
        log: where progress lines go.
        same_machine: count as done only the records made on this CPU model with this machine's torch
            kernels (:func:`~dhsp_lite.evaluation.methods.cpu_model`, :func:`~dhsp_lite.evaluation.methods.cpu_capability`),
            so that cases first run elsewhere are run again here; the report keeps the newest record.
        texture: run and score the hybrid's texture stage (False: geometry only).
        scheduler: where the cases run (:func:`dhsp_lite.executors.make_executor`): None, this
            machine; ``"local"``, a Dask ``LocalCluster`` of ``jobs`` workers started for this call;
            ``"tcp://HOST:8786"``, an existing Dask cluster; or an open
            :class:`~dhsp_lite.executors.Executor` (left open). With Dask each case returns its
            records and they are appended here, in this process only.
        task: the function run per case with the argument tuple (None: :func:`_case_task`; tests
            wrap it, e.g. to hold one case back).
        mesh_dir: also keep every method's mesh of every case run now under this folder
            (:func:`save_meshes`, :func:`mesh_path`), so that a later post-processing pass can be
            scored without fitting again; None: keep none. Needs workers that share this machine's
            files (not a remote Dask cluster).
        rerun: run every asked method of every case again, records or not (the report keeps the
            newest): for records the resume key cannot tell are stale, e.g. made before a texture
            setting changed (the key is the preset's name).

    Returns:
        Number of new records written.

    Raises:
        ImportError: a Dask scheduler was asked for and Dask is not installed (the message names
            the extra).
    """
    methods = list(methods)
    results = Path(results)
    skip = set() if rerun else done_keys(results, preset.name, seed, cpu_model() if same_machine else None,
                                         cpu_capability() if same_machine else None)
    todo = [(s, c) for s, c in cases if any((s, c, m) not in skip for m in methods)]
    log(f"{len(cases)} cases, {len(cases) - len(todo)} already done, {len(todo)} to run with {jobs} job(s)"
        if scheduler is None else f"{len(cases)} cases, {len(cases) - len(todo)} already done, {len(todo)} to run")
    if not todo:
        return 0
    extra = {"command": shown_command("python -m benchmarks"), "source": source_fingerprint_now()}
    total = 0
    t_start = time.perf_counter()
    with open_executor(scheduler, jobs, threads=1) as ex:
        if scheduler is not None:
            log(f"running {ex.describe()}")
        # a worker of this machine appends as it scores; elsewhere the records come back to be appended here
        target = results if ex.shares_files else None
        if mesh_dir is not None and not ex.shares_files:
            raise ValueError("mesh_dir needs workers on this machine: a remote Dask cluster writes its own disks")
        items = [((s, c, preset, methods, seed, target, score, {k for k in skip if k[:2] == (s, c)}, extra,
                   texture, mesh_dir),) for s, c in todo]
        for i, fut in ex.map_unordered(task or _case_task, items, [f"case-{s}-{c}" for s, c in todo]):
            try:
                shape, cond, records, secs, err = fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. its worker died: the case runs again on resume
                log(f"[{time.perf_counter() - t_start:7.0f} s] {'/'.join(todo[i])}: lost, {type(exc).__name__}: {exc}")
                continue
            if target is None:
                for rec in records:
                    append_record(results, rec)
            total += len(records)
            log(f"[{time.perf_counter() - t_start:7.0f} s] {shape}/{cond}: {len(records)} records in {secs:.0f} s"
                + (f"  ERROR {err}" if err else ""))
    return total
