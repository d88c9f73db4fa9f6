"""Static matplotlib pictures of UV atlases and UV maps (XYZ, RGB, point counts).

Every picture is drawn in **uv coordinates**: ``imshow`` with ``extent=(0, 1, 0, 1)`` and
``origin="upper"``, so image row 0 sits at v = 1 (the project's convention) and uv triangles,
point uvs and map pixels can be drawn on the same axes without any flipping. Functions draw on
axes they are given and return what they drew; none calls ``plt.show``.
"""

from __future__ import annotations

import numpy as np
import torch
from matplotlib import colormaps
from matplotlib.collections import PolyCollection

from dhsp_lite.prior2d.uvmap import Atlas

__all__ = [
    "MAP_EXTENT",
    "draw_atlas",
    "map_bounds",
    "show_count",
    "show_map",
    "to_hwc",
    "xyz_to_rgb",
    "zoom",
]

MAP_EXTENT = (0.0, 1.0, 0.0, 1.0)  # imshow extent in uv: u from 0 to 1, v from 0 (bottom) to 1 (top)
EMPTY = (1.0, 1.0, 1.0)  # colour of pixels outside the mask


def to_hwc(image: np.ndarray | torch.Tensor) -> np.ndarray:
    """A map as a float64 (H, W, C) array, from (H, W, C) NumPy or a (C, H, W) / (1, C, H, W) tensor.

    Args:
        image: the map; a tensor is taken channels-first, an array channels-last.

    Returns:
        (H, W, C) float64.

    Raises:
        ValueError: for an array that is not 2D or 3D after dropping a batch axis.
    """
    if isinstance(image, torch.Tensor):
        arr = image.detach().cpu().double().numpy()
        if arr.ndim == 4 and arr.shape[0] == 1:
            arr = arr[0]
        if arr.ndim != 3:
            raise ValueError(f"a tensor map must be (C, H, W) or (1, C, H, W), got {tuple(image.shape)}")
        return np.transpose(arr, (1, 2, 0))
    arr = np.asarray(image, dtype=np.float64)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3:
        raise ValueError(f"an array map must be (H, W) or (H, W, C), got {arr.shape}")
    return arr


def map_bounds(
    *images: np.ndarray | torch.Tensor, mask: np.ndarray | None = None, symmetric: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel (low, high) over one or several maps, for one colour scale shared by all of them.

    Args:
        *images: maps (see :func:`to_hwc`) of the same channel count.
        mask: (H, W) bool, pixels that count (None: all); must match every image.
        symmetric: bounds ``(-m, m)`` with ``m`` the largest absolute value (for offset maps).

    Returns:
        low, high: (C,) arrays.

    Raises:
        ValueError: when no image is given or no pixel is selected.
    """
    if not images:
        raise ValueError("map_bounds needs at least one image")
    values = []
    for image in images:
        arr = to_hwc(image)
        values.append(arr[mask] if mask is not None else arr.reshape(-1, arr.shape[-1]))
    stacked = np.concatenate(values, axis=0)
    if len(stacked) == 0:
        raise ValueError("the mask selects no pixel")
    if symmetric:
        m = np.maximum(np.abs(stacked).max(axis=0), 1e-12)
        return -m, m
    return stacked.min(axis=0), stacked.max(axis=0)


def xyz_to_rgb(
    image: np.ndarray | torch.Tensor,
    mask: np.ndarray | None = None,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Colour a 3-channel map: x, y, z normalised to [0, 1] each become r, g, b.

    Args:
        image: (H, W, 3) array or (3, H, W) tensor (positions, offsets, ...).
        mask: (H, W) bool; pixels outside are painted white. None: every pixel is coloured.
        bounds: per-channel (low, high) (e.g. from :func:`map_bounds`, to compare maps);
            None: the map's own range over the mask.

    Returns:
        (H, W, 3) float RGB in [0, 1].

    Raises:
        ValueError: for a map without 3 channels or a mask of another size.
    """
    arr = to_hwc(image)
    if arr.shape[-1] != 3:
        raise ValueError(f"xyz_to_rgb needs a 3-channel map, got {arr.shape[-1]} channels")
    if mask is not None and mask.shape != arr.shape[:2]:
        raise ValueError(f"mask {mask.shape} does not match the map {arr.shape[:2]}")
    lo, hi = map_bounds(arr, mask=mask) if bounds is None else (np.asarray(bounds[0]), np.asarray(bounds[1]))
    rgb = np.clip((arr - lo) / np.maximum(hi - lo, 1e-12), 0.0, 1.0)
    if mask is not None:
        rgb[~mask] = EMPTY
    return rgb


def draw_atlas(
    ax,
    atlas: Atlas,
    mask: np.ndarray | None = None,
    linewidth: float = 0.15,
    alpha: float = 0.75,
    cmap: str = "tab20",
    title: str | None = None,
) -> int:
    """Draw the uv triangles coloured by chart, over the chart mask (grey where pixel centres are inside).

    Args:
        ax: matplotlib axes.
        atlas: the atlas.
        mask: (H, W) bool chart mask (:func:`~dhsp_lite.prior2d.atlas.chart_mask`) drawn underneath; None: none.
        linewidth: width of the triangle edges.
        alpha: opacity of the triangles (the mask shows through).
        cmap: qualitative colormap of the charts.
        title: axes title.

    Returns:
        The number of charts.
    """
    if mask is not None:
        ax.imshow(np.where(mask, 0.55, 1.0), cmap="gray", vmin=0, vmax=1, extent=MAP_EXTENT,
                  origin="upper", interpolation="nearest")
    charts = atlas.face_charts()
    colors = colormaps[cmap](charts % colormaps[cmap].N)
    colors[:, 3] = alpha
    ax.add_collection(
        PolyCollection(atlas.uv[atlas.faces], facecolors=colors, edgecolors=(0, 0, 0, 0.5), linewidths=linewidth)
    )
    _frame(ax, title)
    return int(charts.max() + 1)


def show_map(
    ax,
    image: np.ndarray | torch.Tensor,
    mask: np.ndarray | None = None,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
    title: str | None = None,
):
    """Show a map in uv coordinates: 3 channels as :func:`xyz_to_rgb`, 1 channel with a colormap.

    Args:
        ax: matplotlib axes.
        image: (H, W, C) array or (C, H, W) tensor with C = 1 or 3.
        mask: (H, W) bool; pixels outside are white.
        bounds: (low, high) colour range (per channel for 3 channels).
        title: axes title.

    Returns:
        The ``AxesImage``.
    """
    arr = to_hwc(image)
    if arr.shape[-1] == 3:
        im = ax.imshow(xyz_to_rgb(arr, mask, bounds), extent=MAP_EXTENT, origin="upper", interpolation="nearest")
    else:
        data = np.ma.masked_array(arr[..., 0], mask=None if mask is None else ~mask)
        lo, hi = (None, None) if bounds is None else (float(np.ravel(bounds[0])[0]), float(np.ravel(bounds[1])[0]))
        im = ax.imshow(data, extent=MAP_EXTENT, origin="upper", interpolation="nearest", vmin=lo, vmax=hi)
    _frame(ax, title)
    return im


def show_count(ax, count: np.ndarray, mask: np.ndarray | None = None, title: str | None = None):
    """Show the number of points per pixel (0 in white, outside the mask light grey).

    Args:
        ax: matplotlib axes.
        count: (H, W) int points per pixel (:func:`~dhsp_lite.prior2d.uvmap.rasterize_sparse`).
        mask: (H, W) bool chart mask; None: no grey background.
        title: axes title.

    Returns:
        The ``AxesImage`` of the counts (for a colour bar).
    """
    count = np.asarray(count)
    if mask is not None:
        ax.imshow(np.where(mask, 1.0, 0.85), cmap="gray", vmin=0, vmax=1, extent=MAP_EXTENT,
                  origin="upper", interpolation="nearest")
    shown = np.ma.masked_array(count, mask=count == 0)
    im = ax.imshow(shown, cmap="viridis", vmin=1, vmax=max(int(count.max()), 2), extent=MAP_EXTENT,
                   origin="upper", interpolation="nearest")
    _frame(ax, title)
    return im


def zoom(ax, centre_uv: np.ndarray, half_pixels: float, resolution: int) -> None:
    """Limit uv axes to a square of ``2 * half_pixels`` pixels around ``centre_uv`` (2,)."""
    h = half_pixels / resolution
    ax.set_xlim(centre_uv[0] - h, centre_uv[0] + h)
    ax.set_ylim(centre_uv[1] - h, centre_uv[1] + h)


def _frame(ax, title: str | None) -> None:
    ax.set_xlim(0.0, 1.0)
    ax.set_ylim(0.0, 1.0)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=9)
