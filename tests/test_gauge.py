"""Tests of dhsp_lite.texture.gauge: the colour-noise gauge reads σ on noisy colours, ~0 on clean ones."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from dhsp_lite.texture.gauge import color_noise_gauge


def _cloud(n: int = 20000) -> tuple[np.ndarray, np.ndarray]:
    mesh = trimesh.creation.icosphere(3)
    points, _ = trimesh.sample.sample_surface(mesh, n, seed=0)
    # two flat colours split by a sharp edge, and a slow gradient: clean colours a scan could have
    left = points[:, :1] > 0.2
    colors = np.where(left, [0.8, 0.3, 0.2], [0.2, 0.4, 0.7]) + 0.1 * points[:, 1:2]
    return points, np.clip(colors, 0, 1)


def test_gauge_reads_the_colour_noise_sigma() -> None:
    points, clean = _cloud()
    rng = np.random.default_rng(1)
    assert color_noise_gauge(points, clean) < 0.005  # the edge and the gradient are not noise
    for sigma in (0.03, 0.05, 0.1):
        noisy = np.clip(clean + sigma * rng.standard_normal(clean.shape), 0, 1)
        assert abs(color_noise_gauge(points, noisy) - sigma) < 0.15 * sigma
        assert abs(color_noise_gauge(points, noisy, quantile=0.5) - sigma) < 0.15 * sigma


def test_fine_colour_detail_reads_clean_in_the_lower_quartile() -> None:
    points, _ = _cloud()
    # stripes about three point spacings wide: most points have a neighbour across an edge, so the
    # median reads them as strong noise; the quarter of points farthest from an edge do not
    stripes = np.clip(0.5 + 0.3 * np.sign(np.sin(40 * points[:, :1])) * np.ones((1, 3)), 0, 1)
    assert color_noise_gauge(points, stripes, quantile=0.5) > 0.05
    assert color_noise_gauge(points, stripes) < 0.005


def test_gauge_checks_its_input() -> None:
    points, colors = _cloud(100)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        color_noise_gauge(points, colors[:, :2])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        color_noise_gauge(points, colors * 300)
    with pytest.raises(ValueError, match="more than 8 points"):
        color_noise_gauge(points[:8], colors[:8])
    with pytest.raises(ValueError, match="quantile"):
        color_noise_gauge(points, colors, quantile=1.0)
    with pytest.raises(ValueError, match="neighbors"):
        color_noise_gauge(points, colors, neighbors=0)
