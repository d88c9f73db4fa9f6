"""Texture from colored points: project to the mesh, fit a sigmoid DIP, fill the gutter.

The texture is an (H, W, 3) float image in [0, 1] laid out by a
:class:`~dhsp_lite.uvmap.Atlas` (row 0 at v = 1). Inside the charts it is the
DIP output; the gutter pixels within ``cfg.gutter`` pixels of a chart copy
the color of their nearest chart pixel so that bilinear / mip-mapped reads at
chart borders do not bleed gutter colors.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import ndimage

from dhsp_lite.config import TextureConfig
from dhsp_lite.dip import fit_dip_config
from dhsp_lite.uvmap import Atlas, chart_mask, points_uv, project_points

__all__ = ["fill_gutter", "fit_texture"]


def fill_gutter(image: np.ndarray, mask: np.ndarray, pixels: int | None = None) -> np.ndarray:
    """Dilate the chart colors outward.

    Every pixel outside ``mask`` whose Euclidean distance (in pixels) to the
    nearest inside pixel is at most ``pixels`` (all outside pixels when
    ``None``) gets the color of that nearest inside pixel
    (``scipy.ndimage.distance_transform_edt`` with ``return_indices``).
    Inside pixels and farther outside pixels are unchanged.

    Args:
        image: (H, W, C) image.
        mask: (H, W) bool, True inside the charts.
        pixels: dilation radius in pixels, or ``None`` for no limit.

    Returns:
        A new (H, W, C) image.

    Raises:
        ValueError: for mismatched shapes, an empty mask or a negative radius.
    """
    image = np.asarray(image)
    mask = np.asarray(mask, dtype=bool)
    if image.ndim != 3 or image.shape[:2] != mask.shape:
        raise ValueError(
            f"image must be (H, W, C) and mask (H, W) of the same size, got {image.shape}, {mask.shape}"
        )
    if not mask.any():
        raise ValueError("the chart mask is empty: nothing to dilate from")
    if pixels is not None and pixels < 0:
        raise ValueError(f"pixels must be >= 0 or None, got {pixels}")
    dist, (ii, jj) = ndimage.distance_transform_edt(~mask, return_indices=True)
    fill = ~mask if pixels is None else (~mask & (dist <= pixels))
    out = image.copy()
    out[fill] = image[ii[fill], jj[fill]]
    return out


def fit_texture(
    mesh_vertices: np.ndarray,
    mesh_faces: np.ndarray,
    atlas: Atlas,
    points: np.ndarray,
    colors: np.ndarray,
    cfg: TextureConfig,
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: bool = True,
) -> tuple[np.ndarray, dict]:
    """Fit a texture to colored points.

    Steps: nearest surface point of every point -> sub-pixel uv -> DIP with
    sigmoid output fitted to the colors at those uvs -> image ->
    :func:`fill_gutter` over ``cfg.gutter`` pixels beyond the chart mask.

    Args:
        mesh_vertices: (V, 3) mesh vertices.
        mesh_faces: (F, 3) mesh faces.
        atlas: atlas of the mesh at ``cfg.resolution``.
        points: (N, 3) point positions.
        colors: (N, 3) point colors in [0, 1].
        cfg: texture settings (resolution, network size, steps, gutter).
        seed: seed of the DIP.
        device: torch device.
        progress: show a progress bar.

    Returns:
        texture: (H, W, 3) float32 image in [0, 1].
        info: ``history`` (loss per step), ``uv`` (N, 2) point uvs,
            ``distance`` (N,) point-to-surface distances, ``mask`` (H, W)
            chart mask, ``raw`` (H, W, 3) DIP output before the gutter fill.

    Raises:
        ValueError: for mismatched inputs or an atlas at another resolution.
    """
    points = np.asarray(points, dtype=np.float64)
    colors = np.asarray(colors, dtype=np.float64)
    if colors.shape != points.shape or points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points and colors must both be (N, 3), got {points.shape} and {colors.shape}")
    if colors.min() < 0 or colors.max() > 1:
        raise ValueError("colors must lie in [0, 1]")
    if atlas.resolution != cfg.resolution:
        raise ValueError(f"atlas resolution {atlas.resolution} differs from cfg.resolution {cfg.resolution}")
    face_index, bary, closest = project_points(mesh_vertices, mesh_faces, points)
    uv = points_uv(atlas, face_index, bary)
    result = fit_dip_config(
        torch.as_tensor(uv, dtype=torch.float32),
        torch.as_tensor(colors, dtype=torch.float32),
        cfg,
        output="sigmoid",
        seed=seed,
        device=device,
        progress=progress,
    )
    raw = result.image.detach().cpu().permute(1, 2, 0).numpy().astype(np.float32)
    mask = chart_mask(atlas)
    texture = np.clip(fill_gutter(raw, mask, cfg.gutter), 0.0, 1.0)
    info = {
        "history": result.history,
        "uv": uv,
        "distance": np.linalg.norm(points - closest, axis=1),
        "mask": mask,
        "raw": raw,
    }
    return texture, info
