"""The executor seam: this process, the local process pool and Dask give the same records.

A Dask ``LocalCluster`` of 2 worker processes runs a tiny grid and must write exactly the records
of the process pool (every field but the dates and timings); a worker killed while it runs a case
loses that case only, and the resumed grid completes. Skipped with a message where Dask is not
installed (``pip install -e ".[dask]"``).
"""

from __future__ import annotations

import functools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch
import trimesh

from benchmarks.__main__ import main as bench_main
from benchmarks.quality import done_keys, run_quality
from benchmarks.records import read_records
from dhsp_lite.evaluation.methods import ScoreConfig, cpu_model
from dhsp_lite.executors import (
    DASK_INSTALL_HINT,
    InlineExecutor,
    ProcessExecutor,
    import_distributed,
    make_executor,
)
from dhsp_lite.sweep import tiny_preset

#: The pipeline methods (torch arithmetic, where threads could change the digits) and the start meshes.
METHODS = ("hull", "start", "3d_only", "p2m_s", "hybrid", "hybrid_vc")
SCORE = ScoreConfig(n_samples=20_000, emd_samples=100, render_size=32, n_views=2, niqe_size=None)
CASES = [("sphere", "pts1k"), ("torus", "pts1k")]
#: Fields that legitimately differ between two runs of the same case: when and how long.
VOLATILE = {"date", "seconds", "tuning_seconds", "prior3d_seconds", "texture_seconds", "seconds_2d"}


def _by_key(path: Path) -> dict[tuple[str, str, str], dict]:
    out: dict[tuple[str, str, str], dict] = {}
    for rec in read_records(path):
        key = (rec["shape"], rec["condition"], rec["method"])
        assert key not in out, f"{key} recorded twice"
        out[key] = {k: v for k, v in rec.items() if k not in VOLATILE}
    return out


def _dask_available() -> bool:
    try:
        import_distributed()
    except ImportError:
        return False
    return True


needs_dask = pytest.mark.skipif(not _dask_available(), reason=f"Dask is not installed: {DASK_INSTALL_HINT}")


# ----------------------------------------------------------------------------- without Dask


def test_inline_executor_runs_in_order_with_its_threads() -> None:
    before = torch.get_num_threads()
    seen: list[tuple[int, int]] = []

    def task(k: int) -> int:
        seen.append((k, torch.get_num_threads()))
        if k == 2:
            raise RuntimeError("boom")
        return k * k

    ex = InlineExecutor(threads=1)
    futures = [ex.submit(task, k) for k in range(4)]
    assert seen == []  # nothing runs before it is waited for
    done = list(ex.as_completed(futures))
    assert done == futures and seen == [(0, 1), (1, 1), (2, 1), (3, 1)]
    assert [f.result() for f in done if f.exception() is None] == [0, 1, 9]
    with pytest.raises(RuntimeError, match="boom"):
        futures[2].result()
    assert torch.get_num_threads() == before
    assert isinstance(make_executor(None, jobs=1), InlineExecutor)
    with make_executor(None, jobs=2) as pool:
        assert isinstance(pool, ProcessExecutor) and pool.workers == 2 and pool.shares_files


def test_missing_dask_names_the_extra(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(ImportError, match=r'pip install -e "\.\[dask\]"'):
        make_executor("local", jobs=2)
    assert bench_main(["quality", "--grid", "sphere/pts1k", "--scheduler", "local", "--out", "unused"]) == 2
    assert '.[dask]' in capsys.readouterr().err
    with pytest.raises(ValueError, match="empty scheduler"):
        make_executor("  ", jobs=2)


def test_cli_hands_the_scheduler_to_run_quality(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    import benchmarks.quality as quality

    seen: dict = {}
    monkeypatch.setattr(quality, "run_quality", lambda preset, cases, methods, **kw: seen.update(kw) or 0)
    argv = ["quality", "--grid", "sphere/pts1k", "--methods", "hull", "--out", str(tmp_path)]
    assert bench_main(argv) == 0 and seen["scheduler"] is None and seen["jobs"] == 1  # the default: this machine
    if _dask_available():
        assert bench_main([*argv, "--scheduler", "tcp://10.0.0.5:8786", "--jobs", "3"]) == 0
        assert seen["scheduler"] == "tcp://10.0.0.5:8786" and seen["jobs"] == 3


# ----------------------------------------------------------------------------- Dask


@pytest.fixture(scope="module")
def pool_records(tmp_path_factory) -> Path:
    """The tiny grid through the process pool of 2 workers (the reference)."""
    path = tmp_path_factory.mktemp("pool") / "quality.jsonl"
    n = run_quality(tiny_preset(), CASES, METHODS, jobs=2, results=path, score=SCORE, log=lambda m: None)
    assert n == len(read_records(path)) == len(CASES) * len(METHODS)
    return path


@pytest.fixture(scope="module")
def cluster():
    """A LocalCluster of 2 worker processes; a case whose worker dies is not retried (allowed-failures 0)."""
    if not _dask_available():
        pytest.skip(f"Dask is not installed: {DASK_INSTALL_HINT}")
    from dhsp_lite.executors import DaskExecutor

    ex = DaskExecutor(workers=2, config={"distributed.scheduler.allowed-failures": 0}, dashboard_address=":0")
    yield ex
    ex.close()


@needs_dask
def test_local_cluster_writes_the_records_of_the_process_pool(pool_records: Path, cluster, tmp_path: Path) -> None:
    assert cluster.workers == 2 and not cluster.shares_files and cluster.local
    assert len(set(cluster.worker_pids().values())) == 2  # two processes, one thread each
    # the worker plugin ran: one torch thread, pymeshlab imported outside the task thread
    setup = cluster.client.run(lambda: (__import__("torch").get_num_threads(), "pymeshlab" in sys.modules))
    assert set(setup.values()) == {(1, True)}
    path = tmp_path / "quality.jsonl"
    logs: list[str] = []
    n = run_quality(tiny_preset(), CASES, METHODS, jobs=2, results=path, score=SCORE, log=logs.append,
                    scheduler=cluster)
    assert n == len(CASES) * len(METHODS)
    assert any("LocalCluster" in line for line in logs)
    dask_recs, pool_recs = _by_key(path), _by_key(pool_records)
    assert set(dask_recs) == set(pool_recs) == {(s, c, m) for s, c in CASES for m in METHODS}
    for key, rec in pool_recs.items():
        assert "error" not in rec and "error" not in dask_recs[key], key
        assert dask_recs[key] == rec, key  # metrics to the last digit, seeds, faces, machine, threads
    hybrid = dask_recs[("sphere", "pts1k", "hybrid")]
    assert hybrid["seed"] == 0 and hybrid["torch_threads"] == 1 and hybrid["cpu_model"] == cpu_model()
    assert 0.0 < hybrid["f1"] <= 100.0 and "psnr" in hybrid  # the texture was scored too
    assert run_quality(tiny_preset(), CASES, METHODS, results=path, score=SCORE, log=lambda m: None,
                       scheduler=cluster) == 0  # resumed: nothing left, nothing appended
    assert len(read_records(path)) == len(CASES) * len(METHODS)


def _held_task(marker: str, held: str, args: tuple) -> tuple:
    """The benchmark's task, except that the case of shape ``held`` writes its pid and waits (to be killed)."""
    from benchmarks.quality import _case_task

    if args[0] == held:
        tmp = Path(marker + ".tmp")
        tmp.write_text(str(os.getpid()))
        tmp.replace(marker)
        time.sleep(600)
    return _case_task(args)


@needs_dask
def test_a_killed_worker_loses_its_case_only_and_the_grid_resumes(pool_records: Path, cluster,
                                                                    tmp_path: Path) -> None:
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the held task travels by value
    held = ("star", "pts1k")
    cases = [held, *CASES]
    path, marker = tmp_path / "quality.jsonl", tmp_path / "held.pid"
    logs: list[str] = []
    out: dict = {}

    def grid() -> None:
        out["n"] = run_quality(tiny_preset(), cases, METHODS, results=path, score=SCORE, log=logs.append,
                               scheduler=cluster, task=functools.partial(_held_task, str(marker), held[0]))

    runner = threading.Thread(target=grid, daemon=True)
    runner.start()
    deadline = time.monotonic() + 180
    while not marker.exists():  # the held case has started on a worker
        assert runner.is_alive() and time.monotonic() < deadline, f"the held case never started: {logs}"
        time.sleep(0.2)
    pid = int(marker.read_text())
    assert pid in cluster.worker_pids().values() and pid != os.getpid()
    os.kill(pid, signal.SIGKILL)
    runner.join(timeout=300)
    assert not runner.is_alive(), f"the grid did not finish after the kill: {logs}"
    # the other cases were written, whole and equal to the pool's; the held one is lost, no error line
    recs, reference = _by_key(path), _by_key(pool_records)
    assert out["n"] == len(CASES) * len(METHODS) and set(recs) == set(reference)
    assert all(recs[key] == rec for key, rec in reference.items())
    assert any(line.startswith("[") and f"{held[0]}/{held[1]}: lost" in line for line in logs), logs
    # resumed with the ordinary task: only the lost case runs, and the grid is complete
    n = run_quality(tiny_preset(), cases, METHODS, results=path, score=SCORE, log=lambda m: None,
                    scheduler=cluster)
    assert n == len(METHODS)
    final = _by_key(path)  # (no record twice)
    assert set(final) == {(s, c, m) for s, c in cases for m in METHODS}
    assert all(final[key] == rec for key, rec in reference.items())
    assert not [r for r in final.values() if "error" in r]
    assert done_keys(path, "tiny", 0) == set(final)
    lines = path.read_text().splitlines()
    assert all(json.loads(line) for line in lines)  # every line whole


def _hull_config(pc, seed: int) -> trimesh.Trimesh:
    """A callable sweep configuration: the convex hull of the points."""
    return trimesh.Trimesh(pc.points).convex_hull


@needs_dask
def test_sweep_on_the_cluster_gives_the_table_of_a_fresh_process(cluster, one_torch_thread) -> None:
    import cloudpickle

    from dhsp_lite.sweep import run_sweep

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    configs = {"tiny": tiny_preset(), "hull": _hull_config}
    kwargs = {"shapes": ["sphere", "torus"], "condition": "pts1k", "metrics": ("f1", "cd"), "score": SCORE,
              "progress": False}
    here = run_sweep(configs, **kwargs)
    there = run_sweep(configs, scheduler=cluster, **kwargs)
    fresh = ProcessExecutor(1)  # a new spawned process, one torch thread: what a user's new session gives
    try:
        fresh_rows = run_sweep({"tiny": tiny_preset()}, scheduler=fresh, **kwargs).rows
    finally:
        fresh.close()
    # The cluster must give the table of a fresh process to every digit, in the table's order.
    fresh_tiny = [(r["f1"], r["cd"], len(r["mesh"].faces)) for r in fresh_rows]
    there_tiny = [(r["f1"], r["cd"], len(r["mesh"].faces)) for r in there.rows if r["config"] == "tiny"]
    assert there_tiny == fresh_tiny
    assert [(r["config"], r["shape"]) for r in there.rows] == [(r["config"], r["shape"]) for r in here.rows]
    assert [(r["config"], r["shape"]) for r in here.rows][:2] == [("tiny", "sphere"), ("hull", "sphere")]
    hull_here = [(r["f1"], r["cd"]) for r in here.rows if r["config"] == "hull"]
    assert hull_here == [(r["f1"], r["cd"]) for r in there.rows if r["config"] == "hull"]  # no fit: no chaos
    # This long-lived pytest process should give the fresh table too, and nearly always does; in 2 of about
    # 10 full CI runs on 2026-12-24 it gave the tiny sphere F@1 20.83 (180 faces) against 23.47 (200 faces)
    # in every fresh process of the same run: the open case of README's "Determinism". The same 20.83 came
    # out of 2 of 39 fresh processes run with MKL_CBWR=AVX512_E1 (both while other tests loaded the machine)
    # and of none of about 60 with AUTO: one discrete outcome of this chaotic fit that some MKL code path
    # reaches, not a fault of the cluster. Reported as an expected failure, with what each process ran.
    workers = cluster.client.run(lambda: (__import__("torch").get_num_threads(),
                                          __import__("torch").backends.cpu.get_cpu_capability(),
                                          os.environ.get("MKL_CBWR")))
    here_state = (torch.get_num_threads(), torch.backends.cpu.get_cpu_capability(), os.environ.get("MKL_CBWR"))
    here_tiny = [(r["f1"], r["cd"], len(r["mesh"].faces)) for r in here.rows if r["config"] == "tiny"]
    if here_tiny != fresh_tiny:
        pytest.xfail(f"open (README, Determinism): this process's history changed a fit: {here_tiny} here, "
                     f"{fresh_tiny} in fresh processes; here {here_state}, workers {workers}")


ORPHAN_PARENT = '''
import os, sys, time
from pathlib import Path

from dhsp_lite.executors import ProcessExecutor, exit_if_orphaned


def task(folder):
    folder = Path(folder)
    (folder / "pid").write_text(str(os.getpid()))
    while not (folder / "go").exists():
        time.sleep(0.05)
    exit_if_orphaned()
    (folder / "written").write_text("x")
    return os.getpid()


if __name__ == "__main__":
    folder, mode = Path(sys.argv[1]), sys.argv[2]
    ex = ProcessExecutor(1)
    fut = ex.submit(task, str(folder))
    while not (folder / "pid").exists():
        time.sleep(0.05)
    if mode == "die":
        os._exit(0)  # as a killed grid: no shutdown, the worker is left running
    (folder / "go").write_text("")
    print(fut.result())
    ex.close()
'''


def _ended(pid: int) -> bool:
    """True once ``pid`` has exited (gone, or a zombie nobody has reaped yet)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc to see the worker end")
@pytest.mark.parametrize("mode", ["live", "die"])
def test_a_pool_worker_whose_parent_died_writes_nothing_more(tmp_path: Path, mode: str) -> None:
    """The worker of a killed parent ends at its next write (exit_if_orphaned); with its parent alive it writes."""
    script = tmp_path / "parent.py"
    script.write_text(ORPHAN_PARENT)
    folder = tmp_path / "work"
    folder.mkdir()
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    subprocess.run([sys.executable, str(script), str(folder), mode], check=True, timeout=120, env=env)
    pid = int((folder / "pid").read_text())
    if mode == "live":
        assert (folder / "written").exists()
        return
    assert not _ended(pid), "the worker should outlive its parent until its next write"
    (folder / "go").write_text("")
    deadline = time.monotonic() + 30
    while not _ended(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _ended(pid)
    assert not (folder / "written").exists()
