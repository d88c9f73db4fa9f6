"""Shared test fixtures."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture
def one_torch_thread():
    """Run with one intra-op torch thread, then restore the count.

    These small fits gain little from two threads, and two threads spin and run
    several times slower when other processes share the two cores (measured here).
    """
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)
