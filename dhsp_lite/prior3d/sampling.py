"""Differentiable uniform sampling of points on a triangle mesh."""

from __future__ import annotations

import torch

__all__ = ["face_areas_normals", "sample_surface_points"]


def face_areas_normals(vertices: torch.Tensor, faces: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Areas and unit normals of the faces.

    Args:
        vertices: (V, 3) float positions.
        faces: (F, 3) int64 vertex indices.

    Returns:
        areas (F,) and unit normals (F, 3) (zero for degenerate faces).
    """
    v0 = vertices.index_select(0, faces[:, 0])
    v1 = vertices.index_select(0, faces[:, 1])
    v2 = vertices.index_select(0, faces[:, 2])
    cross = torch.linalg.cross(v1 - v0, v2 - v0, dim=1)
    norm = cross.norm(dim=1)
    normals = cross / norm.clamp_min(1e-12).unsqueeze(1)
    return 0.5 * norm, normals


def sample_surface_points(
    vertices: torch.Tensor,
    faces: torch.Tensor,
    n: int,
    generator: torch.Generator | None = None,
    return_normals: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """Sample ``n`` points uniformly by area, differentiable w.r.t. the vertices.

    Faces are drawn with probability proportional to their (detached) area; the
    point inside a face uses the square-root trick (``u = 1 - sqrt(r1)``,
    ``v = sqrt(r1) (1 - r2)``, ``w = sqrt(r1) r2``), which is uniform on the
    triangle. Each sample is the barycentric combination of its face's vertex
    positions, so gradients flow back to the vertices.

    Args:
        vertices: (V, 3) float positions (may require grad).
        faces: (F, 3) int64 vertex indices on the same device.
        n: number of samples (> 0).
        generator: torch generator on the vertices' device (for reproducibility).
        return_normals: also return the unit face normal of each sample.

    Returns:
        (n, 3) samples, and (n, 3) normals when ``return_normals``.

    Raises:
        ValueError: on bad shapes, ``n <= 0`` or a mesh of zero area.
    """
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must be (V, 3), got {tuple(vertices.shape)}")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] == 0:
        raise ValueError(f"faces must be a non-empty (F, 3) tensor, got {tuple(faces.shape)}")
    if n <= 0:
        raise ValueError(f"the number of samples must be positive, got {n}")
    faces = faces.long()
    areas, normals = face_areas_normals(vertices, faces)
    weights = areas.detach()
    if not torch.isfinite(weights).all() or float(weights.sum()) <= 0:
        raise ValueError("the mesh has zero (or non-finite) total area; cannot sample it")
    face_idx = torch.multinomial(weights, n, replacement=True, generator=generator)
    r = torch.rand(n, 2, generator=generator, device=vertices.device, dtype=vertices.dtype)
    s1 = r[:, 0].sqrt()
    bary = torch.stack([1.0 - s1, s1 * (1.0 - r[:, 1]), s1 * r[:, 1]], dim=1)
    tri = faces.index_select(0, face_idx)
    corners = vertices.index_select(0, tri.reshape(-1)).view(n, 3, 3)
    points = (bary.unsqueeze(2) * corners).sum(dim=1)
    if return_normals:
        return points, normals.index_select(0, face_idx)
    return points
