"""Arithmetic of one training step and the CPU's matrix-multiply rate: the efficiency columns.

:func:`step_gflop` counts the floating-point operations of one forward + backward pass with
``torch.utils.flop_counter.FlopCounterMode`` (convolutions and matrix products, the network's
arithmetic; gathers, element-wise ops and the optimizer are not counted). :func:`gemm_gflops` is
the rate this CPU reaches on a large square matrix product in one dtype, with the current torch
thread count: the ceiling a network step could approach. ``step_gflop / seconds`` over that
ceiling is the share of the machine's arithmetic a step uses.

The bf16 rate depends on the CPU more than anything else measured here: on a CPU with AVX-512
bf16 torch multiplies bf16 matrices faster than float32, on one with AVX2 only it emulates them
and runs tens of times slower. :func:`dhsp_lite.evaluation.methods.cpu_capability` names what torch found.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import torch
from torch.utils.flop_counter import FlopCounterMode


def step_gflop(step: Callable[[], torch.Tensor]) -> float:
    """GFLOP of ``step()`` (which returns a scalar loss) and of the backward pass of that loss.

    Args:
        step: the forward pass of one training step, returning the loss.

    Returns:
        Counted GFLOP (1e9 floating-point operations; a multiply-add counts 2).
    """
    with FlopCounterMode(display=False) as counter:
        step().backward()
    return counter.get_total_flops() / 1e9


def gemm_gflops(dtype: torch.dtype = torch.float32, n: int = 1024, repeats: int = 5) -> float:
    """GFLOP/s of an ``n x n`` by ``n x n`` matrix product in ``dtype`` (median of ``repeats``)."""
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(n, n, generator=gen).to(dtype)
    b = torch.randn(n, n, generator=gen).to(dtype)
    a @ b  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t0)
    return 2.0 * n**3 / statistics.median(times) / 1e9


def efficiency(gflop: float, seconds: float, ceiling: float) -> str:
    """``"21.0 GF/s, 37 %"``: the step's rate and its share of the GEMM ceiling."""
    rate = gflop / seconds
    return f"{rate:.1f} GF/s, {100 * rate / ceiling:.0f} %"
