"""Where the cases of a grid run: this process, a local process pool, or a Dask cluster.

The quality benchmark (:func:`benchmarks.quality.run_quality`) and the notebooks' sweep helper
(:func:`dhsp_lite.sweep.run_sweep`) hand each case to an :class:`Executor` as one task and read
the results back as they complete. Three executors sit behind that one small interface
(``submit(fn, *args)`` returns a future, ``as_completed(futures)`` yields them as they finish, and
``map_unordered(fn, items)`` does both for a list of tasks, keeping no more of them in flight than
the workers can run):

- :class:`InlineExecutor`: every task in this process, one after the other (``jobs=1``);
- :class:`ProcessExecutor`: a pool of spawned processes on this machine (``jobs > 1``, the default
  of ``python -m benchmarks quality --jobs N``); nothing to start;
- :class:`DaskExecutor`: `Dask distributed <https://distributed.dask.org>`_, either a
  ``LocalCluster`` started here with the requested workers (``scheduler="local"``) or an existing
  cluster (``scheduler="tcp://HOST:8786"``). Needs the ``dask`` extra
  (``pip install -e ".[dask]"``); it is imported only when asked for.

Every worker runs one torch thread: the pool's processes from their start (:func:`one_thread`),
the Dask workers from their start (a worker plugin, :mod:`dhsp_lite.dask_worker`) and each
Dask task again from its own start (:func:`call_in_one_thread`). With Dask the workers need not share the client's
files: a task returns its results and the client writes them (``shares_files`` tells which).

Example::

    with open_executor("local", jobs=2) as ex:
        futures = [ex.submit(pow, 2, k) for k in range(4)]
        print(sorted(f.result() for f in ex.as_completed(futures)))
"""

from __future__ import annotations

import contextlib
import importlib.util
import multiprocessing
import os
import uuid
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures import as_completed as _futures_as_completed
from multiprocessing import get_context
from typing import Any

#: The value of ``scheduler`` that starts a Dask ``LocalCluster`` here.
LOCAL_CLUSTER = "local"
#: What to install for the Dask executor.
DASK_INSTALL_HINT = 'pip install -e ".[dask]"  (or: pip install "dask[distributed]")'


def one_thread() -> None:
    """Use one torch (and OpenMP) thread in this process: the initializer of the pool's workers."""
    import torch

    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")


#: Exit status of a worker that found its parent gone (:func:`exit_if_orphaned`).
ORPHAN_EXIT = 3


def parent_alive() -> bool:
    """False in a worker process whose parent has died; True in a process started by hand.

    A spawned worker holds the read end of a pipe whose write end only its parent keeps open; the
    parent's death closes it (``multiprocessing.parent_process().is_alive()``).
    """
    parent = multiprocessing.parent_process()
    return parent is None or parent.is_alive()


def exit_if_orphaned() -> None:
    """End this process at once when it is a worker whose parent has died.

    Killing ``python -m benchmarks quality`` leaves the pool's spawned workers running: each would
    finish its case, and the case queued behind it, and append their records beside those of the
    grid restarted after it. A task that calls this before each write stops instead, writing
    nothing more. Nothing it computes reads the check, so results do not depend on it.
    """
    if not parent_alive():
        os._exit(ORPHAN_EXIT)


def call_in_one_thread(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` with one torch thread: how every Dask task runs (workers started by hand too)."""
    one_thread()
    return fn(*args)


def import_distributed():
    """The ``distributed`` module; ImportError naming the extra when Dask is not installed."""
    try:
        import distributed
    except ImportError as exc:
        raise ImportError(f"the Dask executor needs dask[distributed]: {DASK_INSTALL_HINT}") from exc
    return distributed


class Executor(ABC):
    """Runs tasks somewhere and hands their futures back as they complete.

    Attributes:
        workers: how many tasks run at once.
        shares_files: True when the tasks run on this machine and may write the client's files
            (the benchmark's records); False for Dask, whose workers may be elsewhere.
        dashboard_link: the address of a dashboard showing the tasks (Dask with bokeh), else None.
    """

    workers: int = 1
    shares_files: bool = True
    dashboard_link: str | None = None

    @abstractmethod
    def submit(self, fn: Callable[..., Any], *args: Any, label: str | None = None) -> Future:
        """Start ``fn(*args)``; ``label`` names the task where the engine shows names (Dask)."""

    @abstractmethod
    def as_completed(self, futures: Iterable[Future]) -> Iterator[Future]:
        """The futures in the order they finish (``result()`` raises what the task raised)."""

    def map_unordered(
        self, fn: Callable[..., Any], items: Sequence[tuple], labels: Sequence[str] | None = None
    ) -> Iterator[tuple[int, Future]]:
        """``fn(*item)`` for every item: yields (index of the item, its finished future) as each finishes.

        Here every task is submitted at once (the pool queues them); :class:`DaskExecutor` keeps no
        more tasks on the cluster than it has worker threads.
        """
        futures = {self.submit(fn, *item, label=labels[i] if labels else None): i for i, item in enumerate(items)}
        for fut in self.as_completed(futures):
            yield futures[fut], fut

    def describe(self) -> str:
        """One line for a log: where the tasks run."""
        return f"with {self.workers} job(s)"

    def close(self) -> None:  # noqa: B027 - nothing to release for most executors
        """Release the workers (a no-op where there is nothing to release)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _DeferredFuture(Future):
    """A future whose call runs in this thread when it is first waited for."""

    def __init__(self, call: Callable[[], Any]) -> None:
        super().__init__()
        self._call: Callable[[], Any] | None = call

    def run(self) -> None:
        call, self._call = self._call, None
        if call is None or not self.set_running_or_notify_cancel():
            return
        try:
            self.set_result(call())
        except Exception as exc:  # noqa: BLE001 - handed to whoever reads the future
            self.set_exception(exc)

    def result(self, timeout: float | None = None) -> Any:
        self.run()
        return super().result(timeout)

    def exception(self, timeout: float | None = None) -> BaseException | None:
        self.run()
        return super().exception(timeout)


class InlineExecutor(Executor):
    """Every task in this process, in submission order, each when its future is first waited for.

    Args:
        threads: torch threads while a task runs (restored afterwards); None leaves them alone.
    """

    def __init__(self, threads: int | None = 1) -> None:
        self.threads = threads

    def submit(self, fn: Callable[..., Any], *args: Any, label: str | None = None) -> Future:
        def call() -> Any:
            if self.threads is None:
                return fn(*args)
            import torch

            before = torch.get_num_threads()
            torch.set_num_threads(self.threads)
            try:
                return fn(*args)
            finally:
                torch.set_num_threads(before)

        return _DeferredFuture(call)

    def as_completed(self, futures: Iterable[Future]) -> Iterator[Future]:
        for fut in futures:
            if isinstance(fut, _DeferredFuture):
                fut.run()
            yield fut


class ProcessExecutor(Executor):
    """A pool of ``jobs`` spawned processes on this machine, each with one torch thread.

    Args:
        jobs: worker processes.
    """

    def __init__(self, jobs: int) -> None:
        self.workers = max(1, int(jobs))
        self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=get_context("spawn"),
                                         initializer=one_thread)

    def submit(self, fn: Callable[..., Any], *args: Any, label: str | None = None) -> Future:
        return self._pool.submit(fn, *args)

    def as_completed(self, futures: Iterable[Future]) -> Iterator[Future]:
        return _futures_as_completed(list(futures))

    def close(self) -> None:
        self._pool.shutdown(wait=True)


class DaskExecutor(Executor):
    """Tasks on a Dask cluster: a ``LocalCluster`` started here, or an existing scheduler.

    Every task runs with one torch thread (:func:`call_in_one_thread`); the local cluster has one
    thread per worker process. A remote cluster's workers need dhsp-lite (same version) and, for the
    benchmark, its data (``../shared``): start them from a checkout, see the README.

    Args:
        address: the scheduler, e.g. ``"tcp://10.0.0.5:8786"``; None or ``"local"`` starts a
            ``LocalCluster`` of ``workers`` processes here (closed with the executor).
        workers: worker processes of the local cluster (ignored for an existing cluster).
        config: Dask settings while the local cluster starts, e.g.
            ``{"distributed.scheduler.allowed-failures": 0}``: a task whose worker died is not run
            again (Dask's default: 3 more tries on other workers).
        **cluster_kwargs: passed to ``LocalCluster`` (e.g. ``dashboard_address=":8787"``).

    Raises:
        ImportError: Dask is not installed (the message names the extra).
    """

    shares_files = False

    def __init__(self, address: str | None = None, workers: int = 2, config: dict[str, Any] | None = None,
                 **cluster_kwargs: Any) -> None:
        distributed = import_distributed()
        import dask

        self._distributed = distributed
        self._cluster = None
        if address in (None, LOCAL_CLUSTER):
            with dask.config.set(config or {}):
                kwargs = {"n_workers": max(1, int(workers)), "threads_per_worker": 1, "processes": True,
                          **cluster_kwargs}
                self._cluster = distributed.LocalCluster(**kwargs)
                try:
                    self.client = distributed.Client(self._cluster)
                except Exception:
                    self._cluster.close()
                    raise
            self.address = self._cluster.scheduler_address
        else:
            self.client = distributed.Client(address)
            self.address = address
        from dhsp_lite.dask_worker import WorkerSetup

        self.client.register_plugin(WorkerSetup())  # one torch thread, pymeshlab imported in the main thread
        self.workers = max(1, sum(self.client.nthreads().values()))
        self.dashboard_link = _dashboard_link(self.client)

    @property
    def local(self) -> bool:
        """Whether the cluster was started here (a ``LocalCluster``)."""
        return self._cluster is not None

    def submit(self, fn: Callable[..., Any], *args: Any, label: str | None = None) -> Future:
        name = label or getattr(fn, "__name__", "task")
        key = f"{name}-{uuid.uuid4().hex[:12]}"
        return self.client.submit(call_in_one_thread, fn, *args, key=key, pure=False)

    def as_completed(self, futures: Iterable[Future]) -> Iterator[Future]:
        return iter(self._distributed.as_completed(list(futures)))

    def map_unordered(
        self, fn: Callable[..., Any], items: Sequence[tuple], labels: Sequence[str] | None = None
    ) -> Iterator[tuple[int, Future]]:
        """As :meth:`Executor.map_unordered`, with at most one task per worker thread on the cluster.

        A task is handed to the scheduler only when a thread is free for it (the count is read
        again as tasks finish, so workers that join or leave are followed). Each worker thus holds
        only the task it runs: a worker that dies takes one task with it, never a queue of them.
        """
        done = self._distributed.as_completed()
        waiting = iter(enumerate(items))
        running: dict[Any, int] = {}

        def top_up() -> None:
            free = max(1, sum(self.client.nthreads().values())) - len(running)
            for _ in range(free):
                nxt = next(waiting, None)
                if nxt is None:
                    return
                i, item = nxt
                fut = self.submit(fn, *item, label=labels[i] if labels else None)
                running[fut] = i
                done.add(fut)

        top_up()
        for fut in done:
            i = running.pop(fut)
            top_up()  # the next task starts while this one's result is read
            yield i, fut

    def worker_pids(self) -> dict[str, int]:
        """Process id of each worker (address -> pid), e.g. to stop one on purpose in a test."""
        return self.client.run(os.getpid)

    def describe(self) -> str:
        where = f"a LocalCluster at {self.address}" if self.local else f"the Dask cluster at {self.address}"
        text = f"on {where} ({self.workers} worker thread(s))"
        if self.dashboard_link:
            text += f", dashboard {self.dashboard_link}"
            if self.local and importlib.util.find_spec("bokeh") is None:
                text += " (its pages need bokeh: pip install bokeh)"
        return text

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.client.close()
        if self._cluster is not None:
            with contextlib.suppress(Exception):
                self._cluster.close()


def _dashboard_link(client: Any) -> str | None:
    """The client's dashboard address, or None when the scheduler serves none (bokeh missing)."""
    try:
        services = client.scheduler_info().get("services", {})
    except Exception:  # noqa: BLE001 - a missing dashboard is not an error
        return None
    return client.dashboard_link if "dashboard" in services else None


def make_executor(scheduler: str | None = None, jobs: int = 1, threads: int | None = 1) -> Executor:
    """The executor for a ``scheduler`` value of the command line or of :func:`open_executor`.

    Args:
        scheduler: None: this machine (``jobs`` > 1: a process pool, else this process);
            ``"local"``: a Dask ``LocalCluster`` of ``jobs`` workers; anything else: the address of
            a Dask scheduler (``tcp://HOST:8786``).
        jobs: worker processes (this machine or the local cluster).
        threads: torch threads of the in-process executor (None: leave them as they are).

    Raises:
        ImportError: a Dask scheduler was asked for and Dask is not installed.
        ValueError: an empty scheduler address.
    """
    if scheduler is None:
        return ProcessExecutor(jobs) if jobs > 1 else InlineExecutor(threads)
    scheduler = scheduler.strip()
    if not scheduler:
        raise ValueError("empty scheduler address: give 'local' or tcp://HOST:PORT")
    if scheduler == LOCAL_CLUSTER:
        return DaskExecutor(None, workers=max(1, jobs))
    return DaskExecutor(scheduler)


@contextlib.contextmanager
def open_executor(
    scheduler: str | Executor | None = None, jobs: int = 1, threads: int | None = 1
) -> Iterator[Executor]:
    """An executor for a ``with`` block: made by :func:`make_executor` and closed after, or, when
    ``scheduler`` is already an :class:`Executor`, that one, left open for its owner.
    """
    if isinstance(scheduler, Executor):
        yield scheduler
        return
    ex = make_executor(scheduler, jobs, threads)
    try:
        yield ex
    finally:
        ex.close()
