"""Set-up of a Dask worker for dhsp-lite tasks (imported only by the Dask executor, or by ``--preload``).

Two things happen in the worker's main thread before its first task:

- one torch (and OpenMP) thread, as in the local process pool;
- ``pymeshlab`` is imported. Imported for the first time in a worker's task thread, where Dask
  runs tasks, it leaves the heap corrupt at exit (glibc aborts with ``malloc_consolidate():
  unaligned fastbin chunk detected``; measured here with pymeshlab 2025.7 on Linux, a plain thread
  does the same); imported once in the main thread first, it does not.

:class:`~dhsp_lite.executors.DaskExecutor` registers :class:`WorkerSetup` on every worker of
the cluster it connects to (restarted ones included). Workers started by hand may also preload it:
``dask worker tcp://HOST:8786 --nthreads 1 --preload dhsp_lite.dask_worker``.
"""

from __future__ import annotations

from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

from dhsp_lite.executors import one_thread


def prepare_worker() -> None:
    """One torch thread, and pymeshlab imported in this (the worker's main) thread."""
    one_thread()
    import pymeshlab  # noqa: F401 - the import itself is the point


class WorkerSetup(WorkerPlugin):
    """The worker plugin doing :func:`prepare_worker` on every worker, restarted ones included."""

    name = "dhsp-lite-worker-setup"

    def setup(self, worker: Any) -> None:
        """Called by Dask on the worker (in its event loop, the main thread)."""
        prepare_worker()


def dask_setup(worker: Any) -> None:
    """The hook ``dask worker --preload dhsp_lite.dask_worker`` calls."""
    prepare_worker()
