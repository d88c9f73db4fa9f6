"""Keep freed memory in the process, so the training loops do not page-fault on every step.

Each step of the 3D prior and of the DIPs allocates its activations and gradients afresh, tensors of
1-8 MB at the default sizes, and frees them at the end of the step. glibc's ``malloc`` gives such
blocks back to the kernel when the top of its heap holds more than its trim threshold (twice the
largest block it has seen, by default), and takes them again on the next step: each of the 4 KiB
pages is then faulted in and zeroed by the kernel again. Measured on a 3D-prior step (64 channels,
6 blocks, ``python -m benchmarks.bench_prior3d --malloc both``): 2,000-7,900 page faults and
0.006-0.027 s of system time per step at 2,000-6,000 faces, against 300-900 faults and
0.001-0.005 s once the heap keeps what it frees (``docs/BENCH_PRIOR3D.md``; a DIP step at 128², 32
channels: 11-14 ms of system time per step before, none after, ``docs/BENCH_DIP.md``).

:func:`keep_freed_memory` sets glibc's two thresholds with ``mallopt`` (what the environment
variables ``MALLOC_TRIM_THRESHOLD_`` and ``MALLOC_MMAP_THRESHOLD_`` do when a process starts): blocks
up to 32 MiB come from the heap, and freed memory stays there for the next step until 1 GiB of it
is free. The process's peak memory does not grow (the next step reuses the same memory); what it
freed at the end of a stage is returned only when it exits. Numbers are unchanged: only where the
tensors live changes. Elsewhere than on glibc (macOS, Windows, musl) it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import sys

__all__ = ["keep_freed_memory", "MMAP_THRESHOLD", "TRIM_THRESHOLD"]

#: Blocks up to this size come from the heap (glibc's largest allowed value on 64-bit systems).
MMAP_THRESHOLD = 32 * 1024 * 1024
#: The heap gives memory back to the system only when this much of its top is free.
TRIM_THRESHOLD = 1024 * 1024 * 1024

# mallopt's parameter numbers (glibc's malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3


@functools.cache
def keep_freed_memory() -> bool:
    """Ask glibc's ``malloc`` to keep freed blocks for reuse (once per process; later calls are free).

    Returns:
        True when both thresholds were set (Linux with glibc), False where there is no glibc
        ``mallopt`` or it refused a value.
    """
    return _set_thresholds()


def _set_thresholds() -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
        libc.gnu_get_libc_version  # noqa: B018 -- glibc only: musl has no such symbol
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    # the mmap threshold first: setting either one switches glibc's self-adjusting thresholds off
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
