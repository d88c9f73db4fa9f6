"""UV maps on an atlas: sparse maps of the input points, dense maps read and written per vertex.

Conventions (uv, image rows, pixel coordinates) are those of :mod:`dhsp_lite.prior2d.atlas`.

* :func:`project_points` / :func:`points_uv` -- nearest surface point of each
  input point and its sub-pixel uv (the sparse map, :class:`SparseMap`).
* :func:`sample_map` -- bilinear read of a dense (C, H, W) map at uvs.
* :func:`mesh_to_map` / :func:`map_to_vertices` -- write a per-vertex
  attribute into a dense map (gutter filled) and read it back per vertex,
  averaging the copies of seam vertices.
* :func:`map_to_subdivided_mesh` -- read the map at the vertices of the mesh
  subdivided together with its atlas.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import point_cloud_utils as pcu
import torch
import torch.nn.functional as F
import trimesh
from scipy import ndimage

from dhsp_lite.meshcheck import check_mesh
from dhsp_lite.prior2d.atlas import (
    Atlas,
    rasterize_atlas,
    subdivide_with_atlas,
    triangle_barycentrics,
    uv_to_pixel,
)

__all__ = [
    "SparseMap",
    "face_normals",
    "map_to_subdivided_mesh",
    "map_to_vertices",
    "mesh_to_map",
    "points_uv",
    "project_points",
    "rasterize_sparse",
    "sample_map",
    "seam_mean",
    "tangent_frame",
]


@dataclass
class SparseMap:
    """Values known at scattered uv positions (one per input point).

    Attributes:
        uv: (N, 2) sub-pixel uv of each point.
        values: (N, C) value of each point (XYZ position, RGB color, ...).
    """

    uv: np.ndarray
    values: np.ndarray


# --------------------------------------------------------------------------- projection / sparse maps


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit normal of every face, (F, 3); zero for a face of zero area.

    Args:
        vertices: (V, 3) mesh vertices.
        faces: (F, 3) mesh faces.
    """
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def tangent_frame(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the plane orthogonal to each of the (M, 3) unit ``normals``: (M, 3) each."""
    helper = np.where(np.abs(normals[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t1 = np.cross(normals, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return t1, np.cross(normals, t1)


def project_points(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest surface point of every query point (point-cloud-utils).

    Faces of zero area are left out of the search (their barycentrics are undefined; the nearest
    point of a degenerate face lies on a neighbouring face's edge anyway).

    Args:
        vertices: (V, 3) mesh vertices.
        faces: (F, 3) mesh faces.
        points: (N, 3) query points.

    Returns:
        face_index: (N,) int64 face holding the closest point.
        bary: (N, 3) float64 barycentrics of the closest point w.r.t. the
            corners of that face, in order: ``closest = sum_k bary[:, k] *
            vertices[faces[face_index, k]]``.
        closest: (N, 3) float64 closest surface points.
    """
    vertices, faces = check_mesh(vertices, faces)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {points.shape}")
    solid = np.flatnonzero(trimesh.triangles.area(vertices[faces]) > 0)
    if len(solid) == 0:
        raise ValueError("every face of the mesh has zero area: no surface to project onto")
    search = faces if len(solid) == len(faces) else np.ascontiguousarray(faces[solid])
    _, fid, bc = pcu.closest_points_on_mesh(np.ascontiguousarray(points), vertices, search)
    fid = np.asarray(fid, dtype=np.int64)
    if len(solid) < len(faces):
        fid = solid[fid]
    bc = np.asarray(bc, dtype=np.float64)
    closest = np.einsum("nk,nkd->nd", bc, vertices[faces[fid]])
    return fid, bc, closest


def points_uv(atlas: Atlas, face_index: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Sub-pixel uv (N, 2) of surface points given by face index and barycentrics."""
    face_index = np.asarray(face_index, dtype=np.int64)
    return np.einsum("nk,nkd->nd", np.asarray(bary, dtype=np.float64), atlas.uv[atlas.faces[face_index]])


def rasterize_sparse(sparse: SparseMap, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean of the values falling in each pixel (for display).

    Args:
        sparse: uv (N, 2) and values (N, C).
        resolution: image side.

    Returns:
        image: (H, W, C) mean value per pixel (0 where no point falls).
        count: (H, W) int64 number of points per pixel.
    """
    uv = np.asarray(sparse.uv, dtype=np.float64)
    values = np.asarray(sparse.values, dtype=np.float64).reshape(len(uv), -1)
    j = np.clip(np.floor(uv[:, 0] * resolution), 0, resolution - 1).astype(np.int64)
    i = np.clip(np.floor((1.0 - uv[:, 1]) * resolution), 0, resolution - 1).astype(np.int64)
    flat = i * resolution + j
    count = np.bincount(flat, minlength=resolution * resolution)
    sums = np.stack(
        [
            np.bincount(flat, weights=values[:, c], minlength=resolution * resolution)
            for c in range(values.shape[1])
        ],
        axis=1,
    )
    image = sums / np.maximum(count, 1)[:, None]
    return image.reshape(resolution, resolution, -1), count.reshape(resolution, resolution)


# --------------------------------------------------------------------------- dense maps


def sample_map(image: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear read of a dense map at uv positions (differentiable).

    ``grid_sample`` with ``align_corners=False``, grid x = 2u - 1,
    y = 1 - 2v, border padding.

    Args:
        image: (C, H, W) or (1, C, H, W) map.
        uv: (N, 2) uv positions.

    Returns:
        (N, C) values.
    """
    if image.dim() == 3:
        image = image.unsqueeze(0)
    if image.dim() != 4 or image.shape[0] != 1:
        raise ValueError(f"image must have shape (C, H, W) or (1, C, H, W), got {tuple(image.shape)}")
    if uv.dim() != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv must have shape (N, 2), got {tuple(uv.shape)}")
    uv = uv.to(image.dtype)
    grid = torch.stack([2.0 * uv[:, 0] - 1.0, 1.0 - 2.0 * uv[:, 1]], dim=1).view(1, 1, -1, 2)
    out = F.grid_sample(image, grid, mode="bilinear", padding_mode="border", align_corners=False)
    return out[0, :, 0, :].transpose(0, 1)


def seam_mean(
    values: torch.Tensor, vmapping: np.ndarray, n_vertices: int, keep: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Average per-atlas-vertex values over the copies of each mesh vertex.

    Args:
        values: (Va, C) one value per atlas vertex.
        vmapping: (Va,) mesh-vertex index of every atlas vertex (``Atlas.vmapping``).
        n_vertices: number of mesh vertices V.
        keep: optional (Va,) bool, the copies to average (default: all).

    Returns:
        (V, C) means (zeros for vertices without a kept copy) and (V,) the number of copies averaged.
    """
    idx = torch.as_tensor(vmapping, dtype=torch.long, device=values.device)
    if keep is not None:
        idx, values = idx[keep], values[keep]
    out = torch.zeros(n_vertices, values.shape[1], dtype=values.dtype, device=values.device)
    out.index_add_(0, idx, values)
    cnt = torch.zeros(n_vertices, dtype=values.dtype, device=values.device)
    cnt.index_add_(0, idx, torch.ones_like(idx, dtype=values.dtype))
    return out / cnt.clamp_min(1.0).unsqueeze(1), cnt


def map_to_vertices(image: torch.Tensor, atlas: Atlas, n_vertices: int) -> torch.Tensor:
    """Read a dense map at every atlas vertex and average the seam copies.

    Args:
        image: (C, H, W) map.
        atlas: the atlas.
        n_vertices: number of mesh vertices V.

    Returns:
        (V, C) per-vertex values (zeros for vertices without an atlas copy).
    """
    uv = torch.as_tensor(atlas.uv, dtype=image.dtype, device=image.device)
    return seam_mean(sample_map(image, uv), atlas.vmapping, n_vertices)[0]


def mesh_to_map(vertices: np.ndarray, atlas: Atlas, fill: str = "extrapolate") -> np.ndarray:
    """Write a per-vertex attribute (e.g. positions) into a dense map.

    Pixels whose centre lies in a uv triangle get the barycentric
    interpolation of the attribute. Every other pixel (the gutter) takes the
    face of its nearest chart pixel (``scipy.ndimage.distance_transform_edt``
    with ``return_indices``) and either

    * ``"extrapolate"`` (default): the linear extension of that face's
      attribute to the pixel centre, so bilinear reads at chart borders see a
      continuous plane rather than a step; or
    * ``"nearest"``: the value of that nearest chart pixel (plain dilation).

    Args:
        vertices: (V, C) per-mesh-vertex attribute: the positions (C = 3) or
            any other attribute such as colors.
        atlas: the atlas of the mesh.
        fill: ``"extrapolate"`` or ``"nearest"``.

    Returns:
        (H, W, C) float64 map.

    Raises:
        ValueError: for an unknown ``fill``.
    """
    if fill not in ("extrapolate", "nearest"):
        raise ValueError(f"fill must be 'extrapolate' or 'nearest', got {fill!r}")
    values = np.asarray(vertices, dtype=np.float64)
    if values.ndim == 1:
        values = values[:, None]
    face_id, bary = rasterize_atlas(atlas)
    res = atlas.resolution
    corner_vals = values[atlas.vmapping[atlas.faces]]  # (F, 3, C)
    inside = face_id >= 0
    if not inside.any():
        raise ValueError("no pixel centre falls inside a chart: resolution too small for the atlas")
    _, (ii, jj) = ndimage.distance_transform_edt(~inside, return_indices=True)
    near_face = face_id[ii, jj]
    if fill == "extrapolate":
        tri = uv_to_pixel(atlas.uv, res)[atlas.faces]
        ys, xs = np.mgrid[0:res, 0:res]
        pix = np.stack([xs.reshape(-1), ys.reshape(-1)], axis=1).astype(np.float64)
        flat_face = near_face.reshape(-1)
        b = triangle_barycentrics(tri[flat_face], pix)
        b = np.where(inside.reshape(-1, 1), bary.reshape(-1, 3), b)
        bad = np.any(b == -1.0, axis=1) & ~inside.reshape(-1)
        b[bad] = bary[ii, jj].reshape(-1, 3)[bad]  # degenerate nearest face: copy the nearest pixel
        out = np.einsum("nk,nkc->nc", b, corner_vals[flat_face])
    else:
        b = bary[ii, jj].reshape(-1, 3)
        out = np.einsum("nk,nkc->nc", b, corner_vals[near_face.reshape(-1)])
    return out.reshape(res, res, -1)


def map_to_subdivided_mesh(
    image: torch.Tensor, atlas: Atlas, vertices: np.ndarray, faces: np.ndarray, levels: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Subdivide the mesh and its atlas, then read every new vertex from the map.

    The authors' code subdivides twice before reading the dense XYZ map, so
    each triangle is covered by several samples; decimate the result back if
    needed.

    Args:
        image: (3, H, W) dense XYZ map.
        atlas: atlas of (vertices, faces).
        vertices: (V, 3) mesh vertices.
        faces: (F, 3) mesh faces.
        levels: midpoint subdivisions.

    Returns:
        vertices: (V', 3) positions read from the map (seam copies averaged).
        faces: (4**levels F, 3) faces.
    """
    v_lin, f_sub, atlas_sub = subdivide_with_atlas(vertices, faces, atlas, levels)
    v_sub = map_to_vertices(image, atlas_sub, len(v_lin))
    return v_sub.detach().cpu().numpy().astype(np.float64), f_sub
