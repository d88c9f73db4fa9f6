"""Losses of the 3D self-prior: KD-tree Chamfer and edge length.

Chamfer: nearest neighbours are found with scipy's ``cKDTree`` (no gradient
needed for the assignment) and the distances of the matched pairs are computed
in torch, so the loss is differentiable w.r.t. the samples. At 10k samples vs
25k points this measured about 20x faster than ``torch.cdist`` here.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

__all__ = ["chamfer_kdtree", "edge_loss", "EDGE_LOSSES", "KDTREE_WORKERS"]

#: Forms of the edge-length regulariser (``Prior3DConfig.edge_loss``).
EDGE_LOSSES: tuple[str, ...] = ("squared", "uniform")

KDTREE_WORKERS = 2


def chamfer_kdtree(
    samples: torch.Tensor,
    target: torch.Tensor,
    target_tree: cKDTree | None = None,
    squared: bool = True,
    workers: int = KDTREE_WORKERS,
    surface_weight: float = 1.0,
) -> torch.Tensor:
    """Symmetric Chamfer distance with KD-tree nearest neighbours.

    ``w mean_i d(s_i, T)^p + mean_j d(t_j, S)^p`` with ``p = 2`` when ``squared``
    (else ``p = 1``, Euclidean) and ``w = surface_weight`` (1: the usual symmetric
    distance). Build ``target_tree`` once per fit and pass it every step; the samples'
    tree is rebuilt at each call.

    The two terms pull differently on noisy points. The target term (every point to its
    nearest sample) is a least-squares fit of the surface through the points and averages
    their noise; the surface term (every sample to its nearest point) pulls each piece of
    the surface toward whichever noisy point happens to be nearest, which roughens it. It
    is also the term that removes surface where there are no points.

    Args:
        samples: (n, 3) float points (may require grad).
        target: (N, 3) float points on the same device (constant).
        target_tree: ``cKDTree`` of ``target`` (built here when ``None``).
        squared: sum of squared distances (default) or of distances.
        workers: threads of the KD-tree queries.
        surface_weight: weight of the samples-to-target term.

    Returns:
        Scalar tensor.

    Raises:
        ValueError: on bad shapes or empty inputs.
    """
    if samples.ndim != 2 or samples.shape[1] != 3 or samples.shape[0] == 0:
        raise ValueError(f"samples must be a non-empty (n, 3) tensor, got {tuple(samples.shape)}")
    if target.ndim != 2 or target.shape[1] != 3 or target.shape[0] == 0:
        raise ValueError(f"target must be a non-empty (N, 3) tensor, got {tuple(target.shape)}")
    s_np = samples.detach().cpu().numpy().astype(np.float64, copy=False)
    if target_tree is None:
        target_tree = cKDTree(target.detach().cpu().numpy())
    elif target_tree.n != target.shape[0]:
        raise ValueError(f"target_tree holds {target_tree.n} points but target has {target.shape[0]}")
    _, idx_st = target_tree.query(s_np, k=1, workers=workers)
    _, idx_ts = cKDTree(s_np).query(target_tree.data, k=1, workers=workers)
    idx_st = torch.as_tensor(idx_st, dtype=torch.long, device=samples.device)
    idx_ts = torch.as_tensor(idx_ts, dtype=torch.long, device=samples.device)
    d_st = samples - target.index_select(0, idx_st)
    d_ts = target - samples.index_select(0, idx_ts)
    if squared:
        return surface_weight * d_st.pow(2).sum(1).mean() + d_ts.pow(2).sum(1).mean()
    return surface_weight * d_st.norm(dim=1).mean() + d_ts.norm(dim=1).mean()


def edge_loss(vertices: torch.Tensor, edges: torch.Tensor, kind: str = "squared") -> torch.Tensor:
    """Edge-length regulariser of the 3D prior, in squared units of the vertices.

    ``"squared"`` is the paper's edge-length loss: the mean squared edge length (its sum over
    one-ring neighbours of ``|p - k|^2`` divided by the number of such pairs, each undirected edge
    counted once). Its gradient at a vertex is the umbrella Laplacian, so besides evening the
    triangles it pulls every vertex toward its neighbours' mean: the surface shrinks where it is
    curved and sharp edges round off. For unit-size objects with 500-20k faces its value is
    ~1e-3..1e-2, so with the weight 0.2 it outweighs the squared Chamfer (~1e-4 at convergence)
    several times over.

    ``"uniform"`` is the variance of the edge lengths about their (detached) mean,
    ``mean((|e| - mean|e|)^2)``: zero for a mesh of equal edges at *any* size, so it keeps the
    triangles even without the shrinking pull; it is ~100x smaller than ``"squared"`` on an even
    mesh.

    Args:
        vertices: (V, 3) float positions.
        edges: (E, 2) int64 vertex indices.
        kind: one of :data:`EDGE_LOSSES`.

    Returns:
        Scalar tensor.

    Raises:
        ValueError: on an unknown ``kind``.
    """
    diff = vertices.index_select(0, edges[:, 0]) - vertices.index_select(0, edges[:, 1])
    if kind == "squared":
        return diff.pow(2).sum(1).mean()
    if kind == "uniform":
        length = diff.pow(2).sum(1).clamp_min(1e-20).sqrt()
        return (length - length.detach().mean()).pow(2).mean()
    raise ValueError(f"unknown edge loss {kind!r}: choose from {', '.join(EDGE_LOSSES)}")
