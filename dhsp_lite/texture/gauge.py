"""A gauge of the colour noise of a colored point cloud, read from the points alone.

Each point's colour is compared with the mean colour of its nearest neighbours in space. With
Gaussian colour noise of σ per channel the difference is Gaussian with σ·sqrt(1 + 1/k) at every
point. Clean colour differs only where a colour edge or fine detail passes through the
neighbourhood; elsewhere the difference is near zero. The gauge reads the lower quartile of the
absolute differences and turns it into that σ: noise raises every point's difference, detail only
some, so colour detail reads as noise only where it touches more than three quarters of the points
(fine stripes a few spacings wide, which the median would already read as noise, still read
clean). Detail at the scale of the point spacing everywhere reads as noise: on a sparse cloud the
gauge is an upper bound of the noise.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import ndtri


def color_noise_gauge(points: np.ndarray, colors: np.ndarray, neighbors: int = 8, quantile: float = 0.25) -> float:
    """An estimate of the colour noise σ (per channel, colours in [0, 1]).

    Args:
        points: (N, 3) point positions.
        colors: (N, 3) point colours in [0, 1].
        neighbors: the nearest points (the point itself left out) whose mean colour each point's
            colour is compared with.
        quantile: the share of the absolute differences at or below the one read (0.5: the median).

    Returns:
        that quantile of |c_i − mean of its neighbours' colours| over points and channels, divided by
        the same quantile of |N(0, 1 + 1/k)|: the σ of Gaussian colour noise on a constant colour.

    Raises:
        ValueError: for mismatched shapes, colours outside [0, 1], fewer than ``neighbors`` + 1
            points, or a quantile outside (0, 1).
    """
    points = np.asarray(points, dtype=np.float64)
    colors = np.asarray(colors, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or colors.shape != points.shape:
        raise ValueError(f"points and colors must both be (N, 3), got {points.shape} and {colors.shape}")
    if not 0.0 < quantile < 1.0:
        raise ValueError(f"quantile must lie in (0, 1), got {quantile}")
    if neighbors < 1:
        raise ValueError(f"neighbors must be >= 1, got {neighbors}")
    if len(points) <= neighbors:
        raise ValueError(f"the gauge needs more than {neighbors} points, got {len(points)}")
    if colors.min() < 0 or colors.max() > 1:
        raise ValueError("colors must lie in [0, 1]")
    _, index = cKDTree(points).query(points, neighbors + 1)
    mean = colors[index[:, 1:]].mean(axis=1)  # column 0 is the point itself (or a duplicate of it)
    deviation = np.abs(colors - mean)
    gaussian = ndtri(0.5 + quantile / 2.0) * np.sqrt(1.0 + 1.0 / neighbors)  # that quantile of |N(0, 1 + 1/k)|
    return float(np.quantile(deviation, quantile) / gaussian)
