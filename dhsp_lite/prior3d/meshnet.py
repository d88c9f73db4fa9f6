"""MeshCNN-style edge topology, MeshConv and the 3D self-prior network.

The network follows Point2Mesh's ``PriorNet`` (Hanocka et al. 2020), which the
Deep Hybrid Self-Prior paper uses as its 3D prior, without the pooling layers:
a fixed random feature per edge goes in, one offset per edge endpoint comes
out, and the offsets are averaged onto the vertices.

Edge convention (MeshCNN "gemm" edges): every undirected edge ``e`` lies on two
faces. For each face the half-edge of ``e`` sits at some position ``k`` of the
face's vertex triple; the face's other two edges are listed in the order of the
positions ``k + 1`` and ``k + 2`` (mod 3). Face 1 gives neighbours ``(a, b)``,
face 2 gives ``(c, d)``, so ``a``/``c`` and ``b``/``d`` sit in corresponding
positions. Which face counts as "face 1" is arbitrary; :class:`MeshConv` only
uses symmetric functions of the pairs, so it does not depend on it.

Features are laid out as ``(E, C)`` (edges x channels): the neighbour gather is
one ``index_select`` and the convolution one ``nn.Linear`` on the stacked
features, which measured 2-3x faster than MeshCNN's ``Conv2d`` with a (1, 5)
kernel on this machine.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.autograd.function import once_differentiable

__all__ = [
    "MeshTopology",
    "build_edge_topology",
    "MeshConv",
    "symmetric_features",
    "neighbour_inverse",
    "MeshResBlock",
    "PriorNet",
    "edge_to_vertex",
    "vertex_degrees",
    "random_edge_input",
]


@dataclass(frozen=True)
class MeshTopology:
    """Edges of a triangle mesh and their four MeshCNN neighbours.

    Attributes:
        edges: (E, 2) int64 vertex indices of the unique edges, ``edges[:, 0] < edges[:, 1]``.
        gemm: (E, 4) int64 neighbour edges ``(a, b, c, d)``; ``(a, b)`` from face 1,
            ``(c, d)`` from face 2. On a boundary edge (only with ``allow_boundary``)
            the missing face's two entries are the edge itself.
        edge_faces: (E, 2) int64 the two faces of each edge; ``-1`` for a missing face.
        n_vertices: number of mesh vertices V.
        n_boundary: number of boundary edges (0 for a closed mesh).
    """

    edges: np.ndarray
    gemm: np.ndarray
    edge_faces: np.ndarray
    n_vertices: int
    n_boundary: int

    @property
    def n_edges(self) -> int:
        """Number of unique edges E."""
        return int(self.edges.shape[0])


def build_edge_topology(
    faces: np.ndarray, n_vertices: int | None = None, allow_boundary: bool = False
) -> MeshTopology:
    """Build unique edges and their MeshCNN neighbours, vectorised.

    Args:
        faces: (F, 3) integer vertex indices of the triangles.
        n_vertices: number of vertices V (default ``faces.max() + 1``).
        allow_boundary: accept edges with a single face (open meshes, e.g. the
            parts of a split mesh). The two missing neighbours of such an edge are
            the edge itself, so :class:`MeshConv` sees ``x_a + x_e`` and ``|x_a - x_e|``
            there. Edges with more than two faces are always rejected.

    Returns:
        The :class:`MeshTopology`.

    Raises:
        ValueError: if ``faces`` is not (F, 3), has indices out of range, has
            degenerate triangles, or the mesh is not a closed 2-manifold (an edge
            without exactly two faces; with ``allow_boundary`` only edges with more
            than two faces are errors).
    """
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] == 0:
        raise ValueError(f"faces must be a non-empty (F, 3) integer array, got shape {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces must hold integer vertex indices, got dtype {faces.dtype}")
    faces = faces.astype(np.int64)
    if n_vertices is None:
        n_vertices = int(faces.max()) + 1
    if faces.min() < 0 or faces.max() >= n_vertices:
        raise ValueError(f"faces index vertices outside [0, {n_vertices})")
    degenerate = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    if degenerate.any():
        raise ValueError(f"the mesh has {int(degenerate.sum())} degenerate faces (a repeated vertex)")

    # Half-edge h = 3 f + k joins faces[f, k] and faces[f, (k + 1) % 3].
    start = faces.reshape(-1)
    end = np.roll(faces, -1, axis=1).reshape(-1)
    lo = np.minimum(start, end)
    hi = np.maximum(start, end)
    keys = lo * n_vertices + hi
    unique_keys, half_to_edge, counts = np.unique(keys, return_inverse=True, return_counts=True)
    half_to_edge = half_to_edge.reshape(-1)
    n_edges = unique_keys.shape[0]

    too_many = int((counts > 2).sum())
    single = int((counts == 1).sum())
    if too_many or (single and not allow_boundary):
        raise ValueError(
            f"the mesh is not a closed 2-manifold: {too_many + (0 if allow_boundary else single)} "
            f"bad edges ({single} with one face, {too_many} with more than two faces); "
            "every edge must lie on exactly two faces"
        )

    edges = np.stack([unique_keys // n_vertices, unique_keys % n_vertices], axis=1)
    # Group the half-edges by edge (stable: face 1 = the lower face index).
    order = np.argsort(half_to_edge, kind="stable")
    first = np.zeros(n_edges, dtype=np.int64)
    first[1:] = np.cumsum(counts)[:-1]
    h1 = order[first]
    h2 = np.where(counts == 2, order[np.minimum(first + 1, order.shape[0] - 1)], -1)

    def neighbours(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f, k = h // 3, h % 3
        return half_to_edge[3 * f + (k + 1) % 3], half_to_edge[3 * f + (k + 2) % 3]

    a, b = neighbours(h1)
    own = np.arange(n_edges, dtype=np.int64)
    has2 = h2 >= 0
    c, d = neighbours(np.where(has2, h2, h1))
    c = np.where(has2, c, own)
    d = np.where(has2, d, own)
    gemm = np.stack([a, b, c, d], axis=1).astype(np.int64)
    edge_faces = np.stack([h1 // 3, np.where(has2, h2 // 3, -1)], axis=1).astype(np.int64)
    return MeshTopology(
        edges=edges.astype(np.int64),
        gemm=gemm,
        edge_faces=edge_faces,
        n_vertices=int(n_vertices),
        n_boundary=single,
    )


class _SymmetricFeatures(torch.autograd.Function):
    """``[x_e, x_a + x_c, x_b + x_d, |x_a - x_c|, |x_b - x_d|]`` with a hand-written backward.

    The same numbers as composing ``index_select``, the sums, ``abs`` and ``cat`` under
    autograd, forward and backward, bit for bit (each gradient element is formed by the same
    floating-point operations in the same order; ``tests/test_meshnet.py`` checks it), without
    the two copies that composition makes: the forward's ``cat`` of the five parts and the
    backward's ``stack`` of the four neighbour gradients. Each part is written into its slot
    of one output instead.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, gemm: torch.Tensor, inverse: torch.Tensor) -> torch.Tensor:  # noqa: D102
        n_edges, channels = x.shape
        index = gemm.reshape(-1)
        nb = x.index_select(0, index).view(n_edges, 4, channels)
        a, b, c, d = nb.unbind(1)
        out = x.new_empty(n_edges, 5 * channels)
        parts = out.view(n_edges, 5, channels).unbind(1)
        parts[0].copy_(x)
        torch.add(a, c, out=parts[1])
        torch.add(b, d, out=parts[2])
        torch.sub(a, c, out=parts[3])
        torch.sub(b, d, out=parts[4])
        sign_ac = parts[3].sgn()
        sign_bd = parts[4].sgn()
        parts[3].abs_()
        parts[4].abs_()
        ctx.save_for_backward(inverse, sign_ac, sign_bd)
        ctx.n_edges = n_edges
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, None, None]:  # noqa: D102
        inverse, sign_ac, sign_bd = ctx.saved_tensors
        n_edges = ctx.n_edges
        if not ctx.needs_input_grad[0]:
            return None, None, None
        channels = grad.shape[1] // 5
        g = grad.contiguous().view(n_edges, 5, channels).unbind(1)
        # As autograd would: abs' gradient is grad * sgn, a - c passes it to a and its negation
        # to c, and each neighbour sums the gradients of its sum and of its difference.
        diff_ac = g[3] * sign_ac
        diff_bd = g[4] * sign_bd
        nb_grad = grad.new_empty(4 * n_edges + 1, channels)
        ga, gb, gc, gd = nb_grad[:-1].view(n_edges, 4, channels).unbind(1)
        torch.add(g[1], diff_ac, out=ga)
        torch.add(g[2], diff_bd, out=gb)
        torch.sub(g[1], diff_ac, out=gc)
        torch.sub(g[2], diff_bd, out=gd)
        nb_grad[-1].zero_()
        # The scatter back to the edges, as a gather: edge e sums the gradients of the slots
        # that read it in slot order (what index_add_ into zeros does, one row at a time; only a
        # zero's sign can differ), then adds its own part's; padding reads the zero row.
        columns = inverse.unbind(1)
        grad_x = nb_grad.index_select(0, columns[0])
        for column in columns[1:]:
            grad_x += nb_grad.index_select(0, column)
        return grad_x.add_(g[0]), None, None


def neighbour_inverse(gemm: torch.Tensor) -> torch.Tensor:
    """Which neighbour slots read each edge: the transpose of ``gemm``, for MeshConv's backward.

    Args:
        gemm: (E, 4) int64 neighbour edges.

    Returns:
        (E, K) int64 positions in ``gemm.reshape(-1)`` that hold edge ``e``, ascending, padded
        with ``4 E`` (K = the most times an edge is read: 4 on a closed mesh).
    """
    index = gemm.reshape(-1)
    n_edges = gemm.shape[0]
    order = torch.argsort(index, stable=True)
    counts = torch.bincount(index, minlength=n_edges)
    width = int(counts.max()) if index.numel() else 0
    starts = torch.cumsum(counts, 0) - counts
    rank = torch.arange(index.numel(), device=gemm.device) - starts[index[order]]
    inverse = torch.full((n_edges, max(width, 1)), index.numel(), dtype=torch.int64, device=gemm.device)
    inverse[index[order], rank] = order
    return inverse


#: Below this many feature values (E x C) the features are composed from torch ops under autograd:
#: the hand-written backward's Python calls cost more than its saved copies there (a 32-channel net
#: on 480 edges stepped 0.93x as fast with it, on 1,920 edges 1.03x). Both give the same numbers.
FUSED_MIN_VALUES = 1 << 15


def _composed_features(x: torch.Tensor, gemm: torch.Tensor) -> torch.Tensor:
    n_edges = x.shape[0]
    nb = x.index_select(0, gemm.reshape(-1)).view(n_edges, 4, x.shape[1])
    a, b, c, d = nb.unbind(1)
    return torch.cat([x, a + c, b + d, (a - c).abs(), (b - d).abs()], dim=1)


def symmetric_features(
    x: torch.Tensor, gemm: torch.Tensor, inverse: torch.Tensor | None = None
) -> torch.Tensor:
    """MeshConv's symmetric neighbourhood features of every edge.

    Args:
        x: (E, C) edge features.
        gemm: (E, 4) int64 neighbour edges ``(a, b, c, d)`` from :func:`build_edge_topology`.
        inverse: (E, K) :func:`neighbour_inverse` of ``gemm`` (made here when needed and not
            given; a network of many layers makes it once per forward pass).

    Returns:
        (E, 5 C): ``[x_e, x_a + x_c, x_b + x_d, |x_a - x_c|, |x_b - x_d|]``, differentiable in ``x``.
    """
    if not _fused(gemm, x.shape[1]):
        return _composed_features(x, gemm)
    if inverse is None:
        inverse = neighbour_inverse(gemm)
    return _SymmetricFeatures.apply(x, gemm, inverse)


def _fused(gemm: torch.Tensor, channels: int) -> bool:
    """Whether features of this width on this mesh take the hand-written backward (FUSED_MIN_VALUES)."""
    return gemm.shape[0] * channels >= FUSED_MIN_VALUES


def _shared_inverse(gemm: torch.Tensor, channels: int) -> torch.Tensor | None:
    """:func:`neighbour_inverse` for layers of this width to share, or None where they do not use it."""
    return neighbour_inverse(gemm) if _fused(gemm, channels) else None


class MeshConv(nn.Module):
    """MeshCNN convolution on edge features laid out as (E, C).

    For edge ``e`` with neighbours ``(a, b, c, d)`` the layer sees
    ``[x_e, x_a + x_c, x_b + x_d, |x_a - x_c|, |x_b - x_d|]`` (5 C values) and
    applies one learned linear map, the same as MeshCNN's (1, 5) ``Conv2d``
    kernel. Swapping the two faces (``(a, b, c, d) -> (c, d, a, b)``) leaves the
    output unchanged.

    Args:
        in_channels: input width C_in.
        out_channels: output width C_out.
        bias: learn a bias.
    """

    def __init__(self, in_channels: int, out_channels: int, bias: bool = True) -> None:
        super().__init__()
        if in_channels <= 0 or out_channels <= 0:
            raise ValueError(f"channels must be positive, got {in_channels} -> {out_channels}")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.linear = nn.Linear(5 * in_channels, out_channels, bias=bias)

    def forward(
        self, x: torch.Tensor, gemm: torch.Tensor, inverse: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Apply the convolution.

        Args:
            x: (E, C_in) edge features.
            gemm: (E, 4) int64 neighbour edges from :func:`build_edge_topology`.
            inverse: (E, K) :func:`neighbour_inverse` of ``gemm`` (optional: made when missing).

        Returns:
            (E, C_out) edge features.
        """
        return self.linear(symmetric_features(x, gemm, inverse))


class MeshResBlock(nn.Module):
    """Three MeshConvs with ReLU between, plus a skip.

    ``y = relu(h0 + conv2(relu(conv1(relu(h0)))))`` with ``h0 = conv0(x)``,
    as MeshCNN's ``MResConv`` with two skips.

    Args:
        in_channels: input width.
        out_channels: output width.
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv0 = MeshConv(in_channels, out_channels)
        self.conv1 = MeshConv(out_channels, out_channels)
        self.conv2 = MeshConv(out_channels, out_channels)

    def forward(
        self, x: torch.Tensor, gemm: torch.Tensor, inverse: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Apply the block to (E, C_in) features; returns (E, C_out) (``inverse`` as in MeshConv)."""
        if inverse is None:
            inverse = _shared_inverse(gemm, self.conv1.in_channels)
        h0 = self.conv0(x, gemm, inverse)
        h = self.conv1(torch.relu(h0), gemm, inverse)
        h = self.conv2(torch.relu(h), gemm, inverse)
        return torch.relu(h + h0)


class PriorNet(nn.Module):
    """The 3D self-prior: fixed random edge input -> per-edge endpoint offsets.

    Layers: MeshConv 6 -> C, ReLU, ``res_blocks`` :class:`MeshResBlock` of width
    C, MeshConv C -> 6. The last layer's weights are scaled by ``last_scale`` and
    its bias is zero, so the first output is (almost) zero and the first mesh is
    the initial mesh.

    Args:
        channels: width C.
        res_blocks: number of residual blocks.
        last_scale: scale of the last layer's initial weights.
    """

    def __init__(
        self, channels: int = 64, res_blocks: int = 6, last_scale: float = 1e-3
    ) -> None:
        super().__init__()
        if res_blocks < 0:
            raise ValueError(f"res_blocks must be >= 0, got {res_blocks}")
        self.first = MeshConv(6, channels)
        self.blocks = nn.ModuleList([MeshResBlock(channels, channels) for _ in range(res_blocks)])
        self.last = MeshConv(channels, 6)
        with torch.no_grad():
            self.last.linear.weight.mul_(last_scale)
            self.last.linear.bias.zero_()

    def forward(self, x: torch.Tensor, gemm: torch.Tensor) -> torch.Tensor:
        """Map (E, 6) fixed input to (E, 6) offsets of the edges' two endpoints.

        Args:
            x: (E, 6) fixed edge input.
            gemm: (E, 4) int64 neighbour edges.

        Returns:
            (E, 6): columns 0:3 offset ``edges[:, 0]``, columns 3:6 offset ``edges[:, 1]``.
        """
        inverse = _shared_inverse(gemm, self.first.out_channels)  # once for every layer
        h = torch.relu(self.first(x, gemm, inverse))
        for block in self.blocks:
            h = block(h, gemm, inverse)
        return self.last(h, gemm, inverse)


def vertex_degrees(edges: torch.Tensor, n_vertices: int) -> torch.Tensor:
    """Number of edges at each vertex.

    Args:
        edges: (E, 2) int64.
        n_vertices: V.

    Returns:
        (V,) float degrees (vertices without edges count 1, to avoid dividing by 0).
    """
    deg = torch.bincount(edges.reshape(-1), minlength=n_vertices).to(torch.get_default_dtype())
    return deg.clamp_min(1.0)


def edge_to_vertex(
    edge_out: torch.Tensor, edges: torch.Tensor, n_vertices: int, degrees: torch.Tensor | None = None
) -> torch.Tensor:
    """Average per-edge endpoint values onto the vertices.

    Vertex ``v`` gets the mean, over its incident edges, of the 3-vector that
    each edge predicts for it (columns 0:3 for ``edges[:, 0]``, 3:6 for
    ``edges[:, 1]``).

    Args:
        edge_out: (E, 6) per-edge predictions.
        edges: (E, 2) int64 vertex indices.
        n_vertices: V.
        degrees: (V,) precomputed :func:`vertex_degrees` (optional).

    Returns:
        (V, 3) vertex means.
    """
    if degrees is None:
        degrees = vertex_degrees(edges, n_vertices)
    out = edge_out.new_zeros(n_vertices, 3)
    out.index_add_(0, edges[:, 0], edge_out[:, :3])
    out.index_add_(0, edges[:, 1], edge_out[:, 3:])
    return out / degrees.to(out.dtype).unsqueeze(1)


def random_edge_input(
    edges: np.ndarray, n_vertices: int, seed: int = 0, vertex_noise: np.ndarray | None = None
) -> np.ndarray:
    """Fixed random network input: the two endpoints' random 3-vectors per edge.

    Args:
        edges: (E, 2) int vertex indices.
        n_vertices: V.
        seed: seed of the numpy generator drawing one N(0, 1) 3-vector per vertex.
        vertex_noise: (V, 3) per-vertex vectors to use instead of drawing them
            (the parts of a split mesh share one draw).

    Returns:
        (E, 6) float32.
    """
    if vertex_noise is None:
        vertex_noise = np.random.default_rng(seed).standard_normal((n_vertices, 3))
    vertex_noise = np.asarray(vertex_noise, dtype=np.float32)
    return np.concatenate([vertex_noise[edges[:, 0]], vertex_noise[edges[:, 1]]], axis=1)
