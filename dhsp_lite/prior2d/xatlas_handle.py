"""xatlas objects that are destroyed late, so that destroying one cannot hang the process.

Every ``xatlas.Atlas`` starts a task scheduler with worker threads (one on a 2-core machine), and
its destructor tells them to stop and joins them. In xatlas (the C++ library under the Python
bindings, 0.0.11) a worker checks its wake-up flag and then blocks on a condition variable without
the destructor holding the same mutex: a stop signal sent in between is lost, the worker never
wakes, and the join waits forever. The window is a few instructions wide, right after the worker
finishes its part of ``generate()``; on a loaded machine a preempted worker can sit in it for
milliseconds. It was seen here: a notebook's sweep hung for good in
``TaskScheduler::~TaskScheduler`` while other jobs kept both cores busy.

:func:`atlas_object` therefore does not let an atlas die when its user is done with it. It keeps
the object for :data:`RELEASE_AFTER_S` seconds, long enough for its workers to be asleep for good,
and destroys it on a later call (or at exit, waiting out the rest of that time). Nothing about the
atlas's output changes.
"""

from __future__ import annotations

import atexit
import threading
import time
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager

import xatlas

__all__ = ["RELEASE_AFTER_S", "atlas_object", "release_retired"]

#: Seconds an ``xatlas.Atlas`` is kept after its last use before it is destroyed.
RELEASE_AFTER_S = 1.0

_retired: deque[tuple[float, xatlas.Atlas]] = deque()
_lock = threading.Lock()


def release_retired(now: float | None = None, wait: bool = False) -> int:
    """Destroy the kept atlases whose last use is at least :data:`RELEASE_AFTER_S` seconds old.

    Args:
        now: the time (``time.monotonic()``) to judge by; None: now.
        wait: first sleep until every kept atlas is old enough, then destroy them all (at exit).

    Returns:
        How many were destroyed.
    """
    with _lock:
        if wait and _retired:
            time.sleep(max(0.0, _retired[-1][0] + RELEASE_AFTER_S - time.monotonic()))
        now = time.monotonic() if now is None else now
        done = 0
        while _retired and (wait or now - _retired[0][0] >= RELEASE_AFTER_S):
            _retired.popleft()  # the last reference: the destructor runs here, its workers long asleep
            done += 1
    return done


@contextmanager
def atlas_object() -> Iterator[xatlas.Atlas]:
    """A new ``xatlas.Atlas`` for a ``with`` block, kept alive for a while after it.

    Yields:
        The atlas. Take what it produced (``atlas[0]``, ``width``...) inside the block.
    """
    release_retired()
    atlas = xatlas.Atlas()
    try:
        yield atlas
    finally:
        with _lock:
            _retired.append((time.monotonic(), atlas))


atexit.register(release_retired, wait=True)
