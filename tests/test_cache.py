"""dhsp_lite.cache: a result computed once per key, kept on disk, invalidated by any key change."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dhsp_lite.cache import cache_dir, cached
from dhsp_lite.config import load_preset


def test_cached_computes_once_per_key_and_reads_it_back(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("DHSP_CACHE", str(tmp_path))
    calls = []

    def compute(tag):
        calls.append(tag)
        return {"vertices": np.arange(6.0).reshape(2, 3) + len(calls), "tag": tag}

    points = np.random.default_rng(0).random((50, 3))
    cfg = load_preset("ci").prior3d
    first = cached("fit", {"points": points, "cfg": cfg, "seed": 0}, lambda: compute("a"))
    again = cached("fit", {"points": points.copy(), "cfg": cfg, "seed": 0}, lambda: compute("b"))
    assert calls == ["a"] and again["tag"] == "a"
    np.testing.assert_array_equal(again["vertices"], first["vertices"])
    # any change of the key computes again: the seed, one point, one setting
    cached("fit", {"points": points, "cfg": cfg, "seed": 1}, lambda: compute("seed"))
    moved = points.copy()
    moved[3, 1] += 1e-12
    cached("fit", {"points": moved, "cfg": cfg, "seed": 0}, lambda: compute("point"))
    cached("fit", {"points": points, "cfg": replace(cfg, lr=cfg.lr / 2), "seed": 0}, lambda: compute("cfg"))
    assert calls == ["a", "seed", "point", "cfg"]
    assert len(list(tmp_path.glob("fit-*.pkl"))) == 4 and not [p for p in tmp_path.iterdir() if ".tmp" in p.name]


def test_a_broken_file_is_computed_again_and_off_means_off(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("DHSP_CACHE", str(tmp_path))
    assert cached("x", {"k": 1}, lambda: 1) == 1
    (path,) = tmp_path.glob("x-*.pkl")
    path.write_bytes(b"not a pickle")
    assert cached("x", {"k": 1}, lambda: 2) == 2
    assert cached("x", {"k": 1}, lambda: 3) == 2  # rewritten by the recomputation
    monkeypatch.setenv("DHSP_CACHE", "off")
    assert cache_dir() is None
    assert cached("x", {"k": 1}, lambda: 4) == 4
    with pytest.raises(ValueError, match="cache key"):
        cached("x", {"k": object()}, lambda: 5)
