"""Vertex-color baselines: nearest input point, and the MeshCNN-style 3D prior fitted to per-vertex RGB.

The simplest baseline (:func:`nearest_point_colors`) gives every mesh vertex
the color of its nearest input point; colors are interpolated over the faces.
It needs no fitting and is what any texture must beat on the same mesh.

The paper's supplement compares its texture with this baseline: the 3D
self-prior network (:class:`~dhsp_lite.prior3d.meshnet.PriorNet`) is fed the final
mesh and trained to output one RGB color per vertex (a sigmoid of the
edge-to-vertex average of its outputs); colors are interpolated linearly over
each face. The loss compares, for every input point, the color interpolated
at its closest surface point (barycentric in that point's face) with the
point's color (mean squared error).

Its resolution is the vertex count: a stripe thinner than the edge length
cannot be represented however long it is trained, which is why the method
needs a 2D (image) prior for the texture.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
import trimesh
from tqdm.auto import tqdm

from dhsp_lite.config import pick_device
from dhsp_lite.optim import adam
from dhsp_lite.prior2d.uvmap import project_points
from dhsp_lite.prior3d.meshnet import (
    PriorNet,
    build_edge_topology,
    edge_to_vertex,
    random_edge_input,
    vertex_degrees,
)

__all__ = ["fit_vertex_colors", "nearest_point_colors", "vertex_colored_mesh"]


def _check_inputs(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, colors: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)  # point-cloud-utils wants C order
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    points = np.ascontiguousarray(points, dtype=np.float64)
    colors = np.asarray(colors, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise ValueError(f"vertices must have shape (V, 3) with V > 0, got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"faces must have shape (F, 3) with F > 0, got {faces.shape}")
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0 or colors.shape != points.shape:
        raise ValueError(
            f"points and colors must both have shape (N, 3) with N > 0, got {points.shape} and {colors.shape}"
        )
    if not (np.isfinite(points).all() and np.isfinite(colors).all()):
        raise ValueError("points and colors must be finite")
    if colors.min() < 0.0 or colors.max() > 1.0:
        raise ValueError("colors must lie in [0, 1]")
    return vertices, faces, points, colors


def nearest_point_colors(vertices: np.ndarray, points: np.ndarray, colors: np.ndarray) -> np.ndarray:
    """Every vertex takes the color of its nearest input point (Euclidean, ``cKDTree``).

    With :func:`vertex_colored_mesh` the colors are interpolated linearly over
    each face: the baseline a texture is compared with on the same mesh.

    Args:
        vertices: (V, 3) mesh vertices.
        points: (N, 3) input points.
        colors: (N, 3) their colors in [0, 1].

    Returns:
        (V, 3) float64 vertex colors in [0, 1].

    Raises:
        ValueError: for malformed inputs or colors outside [0, 1].
    """
    from scipy.spatial import cKDTree

    vertices = np.asarray(vertices, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    colors = np.asarray(colors, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise ValueError(f"vertices must have shape (V, 3) with V > 0, got {vertices.shape}")
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0 or colors.shape != points.shape:
        raise ValueError(
            f"points and colors must both have shape (N, 3) with N > 0, got {points.shape} and {colors.shape}"
        )
    if not (np.isfinite(points).all() and np.isfinite(colors).all() and np.isfinite(vertices).all()):
        raise ValueError("vertices, points and colors must be finite")
    if colors.min() < 0.0 or colors.max() > 1.0:
        raise ValueError("colors must lie in [0, 1]")
    _, idx = cKDTree(points).query(vertices)
    return colors[idx].copy()


def fit_vertex_colors(
    vertices: np.ndarray,
    faces: np.ndarray,
    points: np.ndarray,
    colors: np.ndarray,
    steps: int = 500,
    channels: int = 32,
    res_blocks: int = 3,
    lr: float = 5e-3,
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: bool = True,
    callback: Callable[[int, float], None] | None = None,
) -> np.ndarray:
    """Fit per-vertex colors with the MeshCNN-style prior network.

    The network maps a fixed random edge input (:func:`random_edge_input`)
    to six values per edge, averaged onto the vertices
    (:func:`edge_to_vertex`); a vertex color is
    ``sigmoid(logit(mean input color) + output)``, so the fit starts at the
    mean color. Each input point is projected once to its closest point on
    the (fixed) mesh; its predicted color is the barycentric interpolation of
    its face's three vertex colors, and the loss is the MSE against the
    point's color, minimised with Adam for ``steps`` steps. The mesh may have
    boundary edges (open meshes, unmerged uv seams), but no edge on more
    than two faces.

    Args:
        vertices: (V, 3) mesh vertices.
        faces: (F, 3) mesh faces.
        points: (N, 3) input points.
        colors: (N, 3) their colors in [0, 1].
        steps: Adam steps.
        channels: width of the network.
        res_blocks: residual blocks of the network.
        lr: Adam learning rate.
        seed: seed of the weights and of the random edge input (deterministic on the CPU).
        device: torch device (``"cpu"``, ``"cuda"``, ``"auto"``).
        progress: show a progress bar.
        callback: called as ``callback(step, loss)`` after every step.

    Returns:
        (V, 3) float64 vertex colors in [0, 1].

    Raises:
        ValueError: for malformed inputs, colors outside [0, 1], negative
            steps, or a mesh with an edge on more than two faces.
    """
    vertices, faces, points, colors = _check_inputs(vertices, faces, points, colors)
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    device = pick_device(device)
    topo = build_edge_topology(faces, len(vertices), allow_boundary=True)
    face_index, bary, _ = project_points(vertices, faces, points)

    x = torch.as_tensor(random_edge_input(topo.edges, len(vertices), seed=seed), device=device)
    gemm = torch.as_tensor(topo.gemm, device=device)
    edges = torch.as_tensor(topo.edges, device=device)
    degrees = vertex_degrees(edges, len(vertices)).to(device)
    corners = torch.as_tensor(faces[face_index], device=device).reshape(-1)  # (3N,)
    weights = torch.as_tensor(bary, dtype=torch.float32, device=device)  # (N, 3)
    target = torch.as_tensor(colors, dtype=torch.float32, device=device)
    mean = np.clip(colors.mean(axis=0), 1e-3, 1.0 - 1e-3)
    offset = torch.as_tensor(np.log(mean / (1.0 - mean)), dtype=torch.float32, device=device)

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = PriorNet(channels=channels, res_blocks=res_blocks).to(device)
    opt = adam(net.parameters(), lr)

    def predict() -> torch.Tensor:
        out = edge_to_vertex(net(x, gemm), edges, len(vertices), degrees)
        return torch.sigmoid(offset + out)

    for step in tqdm(range(1, steps + 1), disable=not progress, desc="vertex colors", leave=False):
        opt.zero_grad(set_to_none=True)
        vc = predict()
        at_points = (vc.index_select(0, corners).view(-1, 3, 3) * weights.unsqueeze(2)).sum(dim=1)
        loss = torch.mean((at_points - target) ** 2)
        loss.backward()
        opt.step()
        if callback is not None:
            callback(step, float(loss.detach()))
    with torch.no_grad():
        return predict().cpu().numpy().astype(np.float64)


def vertex_colored_mesh(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray) -> trimesh.Trimesh:
    """A trimesh mesh with per-vertex colors (``visual.kind == "vertex"``).

    Args:
        vertices: (V, 3) vertices.
        faces: (F, 3) faces.
        colors: (V, 3) RGB in [0, 1] (stored as 8-bit RGBA, alpha 255).

    Returns:
        The mesh (not processed: vertex order kept).

    Raises:
        ValueError: if ``colors`` is not (V, 3) or leaves [0, 1].
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    colors = np.asarray(colors, dtype=np.float64)
    if colors.shape != (len(vertices), 3):
        raise ValueError(f"colors must have shape {(len(vertices), 3)}, got {colors.shape}")
    if not np.isfinite(colors).all() or colors.min() < 0.0 or colors.max() > 1.0:
        raise ValueError("colors must be finite and lie in [0, 1]")
    rgba = np.concatenate(
        [np.round(colors * 255.0).astype(np.uint8), np.full((len(colors), 1), 255, np.uint8)], axis=1
    )
    return trimesh.Trimesh(vertices, np.asarray(faces, dtype=np.int64), vertex_colors=rgba, process=False)
