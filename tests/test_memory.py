"""keep_freed_memory: glibc keeps what the training loops free, and nothing else changes."""

from __future__ import annotations

import subprocess
import sys

import pytest

from dhsp_lite.memory import keep_freed_memory

# A training step's pattern: buffers of 2-8 MB allocated, written and freed together, 20 times. By
# default glibc hands the freed top of its heap back to the kernel (it holds more than the trim
# threshold, twice the largest block seen) and every round faults part of it in again. Prints the
# page faults of the 20 rounds.
_CHURN = """
import resource, sys
import numpy as np
from dhsp_lite.memory import keep_freed_memory
if sys.argv[1] == "keep":
    assert keep_freed_memory()
def rounds(n):
    for _ in range(n):
        bufs = [np.ones(n, dtype=np.float32) for n in (1 << 21, 1 << 20, 3 << 19, 1 << 21, 1 << 19, 1 << 21)]
        del bufs
rounds(2)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
rounds(20)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", _CHURN, mode], capture_output=True, text=True, check=True)
    return int(out.stdout.strip())


def test_returns_the_same_answer_every_call():
    assert keep_freed_memory() is keep_freed_memory()


@pytest.mark.skipif(not sys.platform.startswith("linux") or not keep_freed_memory(),
                    reason="glibc's mallopt only")
def test_freed_blocks_are_reused_without_page_faults():
    default, kept = _faults("default"), _faults("keep")
    pages_per_round = 9 * (1 << 20) * 4 // 4096  # 9,216 pages of 4 KiB (measured: 61,040 faults by default, 0 kept)
    assert default > 2 * pages_per_round  # by default freed blocks go back to the kernel and fault in again
    assert kept < pages_per_round // 20  # kept: the same memory serves every round
