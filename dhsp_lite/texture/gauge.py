"""A gauge of the colour noise of a colored point cloud, read from the points alone.

Each point's colour is compared with the mean colour of its nearest neighbours in space. On a
clean scan most points sit in a region of smooth colour and the difference is near zero (colour
edges are a small share of the points, and the median ignores them); with Gaussian colour noise
of σ per channel the difference is Gaussian with σ·sqrt(1 + 1/k). The gauge is the median absolute
difference turned into that σ, so it reads the noise σ on noisy colours and near zero on clean
ones. Detailed colour at the scale of the point spacing reads as noise too: on a sparse cloud the
gauge is an upper bound of the noise.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

#: The median absolute deviation of a standard Gaussian.
_MAD_GAUSSIAN = 0.6744897501960817


def color_noise_gauge(points: np.ndarray, colors: np.ndarray, neighbors: int = 8) -> float:
    """An estimate of the colour noise σ (per channel, colours in [0, 1]).

    Args:
        points: (N, 3) point positions.
        colors: (N, 3) point colours in [0, 1].
        neighbors: the nearest points (the point itself left out) whose mean colour each point's
            colour is compared with.

    Returns:
        median |c_i − mean of its neighbours' colours| over points and channels, divided by
        0.6745 · sqrt(1 + 1/k): the σ of Gaussian colour noise on a constant colour.

    Raises:
        ValueError: for mismatched shapes, colours outside [0, 1], or fewer than ``neighbors`` + 1
            points.
    """
    points = np.asarray(points, dtype=np.float64)
    colors = np.asarray(colors, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or colors.shape != points.shape:
        raise ValueError(f"points and colors must both be (N, 3), got {points.shape} and {colors.shape}")
    if neighbors < 1:
        raise ValueError(f"neighbors must be >= 1, got {neighbors}")
    if len(points) <= neighbors:
        raise ValueError(f"the gauge needs more than {neighbors} points, got {len(points)}")
    if colors.min() < 0 or colors.max() > 1:
        raise ValueError("colors must lie in [0, 1]")
    _, index = cKDTree(points).query(points, neighbors + 1)
    mean = colors[index[:, 1:]].mean(axis=1)  # column 0 is the point itself (or a duplicate of it)
    deviation = np.abs(colors - mean)
    return float(np.median(deviation) / (_MAD_GAUSSIAN * np.sqrt(1.0 + 1.0 / neighbors)))
