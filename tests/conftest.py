"""Shared test fixtures."""

from __future__ import annotations

import os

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
    # shown only in a failure's report: the state a full-suite run may differ in from an isolated one
    # (three of these tests once missed their floats in one full CI run and passed in isolation)
    print(f"one_torch_thread setup: torch threads {old} -> 1, interop {torch.get_num_interop_threads()}, "
          f"deterministic {torch.are_deterministic_algorithms_enabled()}, "
          f"OMP_NUM_THREADS {os.environ.get('OMP_NUM_THREADS')}, load {os.getloadavg()[0]:.2f}")
    yield
    print(f"one_torch_thread teardown: torch threads {torch.get_num_threads()} (set 1), "
          f"load {os.getloadavg()[0]:.2f}")
    torch.set_num_threads(old)


@pytest.fixture
def tiny_hybrid():
    """``make(**prior2d_changes)``: the ``ci`` preset shrunk to a seconds-long run of two 3D <-> 2D iterations
    (1,500 points, one 300-face 3D stage of 10 steps, 5 DIP steps, 3 cleanup steps), with those changes."""
    import dataclasses

    from dhsp_lite.config import load_preset

    def make(**prior2d_changes):
        ci = load_preset("ci")
        return dataclasses.replace(
            ci, n_points=1500,
            prior3d=dataclasses.replace(ci.prior3d, init_faces=300, stage_faces=(300,), stage_steps=(10,),
                                        n_samples=1500),
            prior2d=dataclasses.replace(ci.prior2d, dip=dataclasses.replace(ci.prior2d.dip, steps=5), iterations=2,
                                        cleanup_steps=3, **prior2d_changes),
        )

    return make
