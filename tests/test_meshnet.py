"""Tests of the edge topology, MeshConv and PriorNet (dhsp_lite.prior3d.meshnet)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from dhsp_lite.prior3d import meshnet
from dhsp_lite.prior3d.meshnet import (
    MeshConv,
    MeshResBlock,
    PriorNet,
    build_edge_topology,
    edge_to_vertex,
    neighbour_inverse,
    random_edge_input,
    symmetric_features,
)

TETRA_FACES = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def _sphere(subdivisions: int = 1) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=subdivisions)


def test_topology_matches_trimesh_edges_and_gemm_shares_faces() -> None:
    mesh = _sphere(2)
    topo = build_edge_topology(mesh.faces)
    expected = np.unique(np.sort(mesh.edges_unique, axis=1), axis=0)
    np.testing.assert_array_equal(topo.edges, expected)
    assert topo.gemm.shape == (topo.n_edges, 4)
    assert topo.n_boundary == 0
    faces_sets = [set(f) for f in mesh.faces.tolist()]
    for e in range(topo.n_edges):
        f1, f2 = topo.edge_faces[e]
        assert f1 != f2
        a, b, c, d = topo.gemm[e]
        assert len({e, a, b}) == 3 and len({e, c, d}) == 3
        # (a, b) are the other two edges of face 1, (c, d) those of face 2.
        for nb, face in ((a, f1), (b, f1), (c, f2), (d, f2)):
            assert set(topo.edges[nb]) <= faces_sets[face]
        assert set(topo.edges[e]) <= faces_sets[f1] and set(topo.edges[e]) <= faces_sets[f2]


def test_gemm_positions_correspond() -> None:
    """a and c both follow e in their face's vertex order (MeshCNN convention)."""
    mesh = _sphere(1)
    topo = build_edge_topology(mesh.faces)
    for e in range(topo.n_edges):
        for face_id, nb in (
            (topo.edge_faces[e, 0], topo.gemm[e, 0]),
            (topo.edge_faces[e, 1], topo.gemm[e, 2]),
        ):
            face = mesh.faces[face_id].tolist()
            k = next(i for i in range(3) if {face[i], face[(i + 1) % 3]} == set(topo.edges[e]))
            assert set(topo.edges[nb]) == {face[(k + 1) % 3], face[(k + 2) % 3]}


def test_open_and_nonmanifold_meshes_are_rejected() -> None:
    faces = _sphere(1).faces
    with pytest.raises(ValueError, match="3 bad edges"):
        build_edge_topology(faces[1:])
    topo = build_edge_topology(faces[1:], allow_boundary=True)
    assert topo.n_boundary == 3
    boundary = np.flatnonzero(topo.edge_faces[:, 1] < 0)
    assert len(boundary) == 3
    np.testing.assert_array_equal(topo.gemm[boundary, 2], boundary)
    np.testing.assert_array_equal(topo.gemm[boundary, 3], boundary)
    # Three faces on edge (0, 1): non-manifold even with allow_boundary.
    fan = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    with pytest.raises(ValueError, match="1 with more than two faces"):
        build_edge_topology(fan, allow_boundary=True)
    with pytest.raises(ValueError, match="degenerate"):
        build_edge_topology(np.array([[0, 0, 1], [0, 1, 2]]))
    with pytest.raises(ValueError, match=r"\(F, 3\)"):
        build_edge_topology(np.zeros((4, 4), dtype=int))


def _reference_meshconv(conv: MeshConv, x: np.ndarray, gemm: np.ndarray) -> np.ndarray:
    w = conv.linear.weight.detach().double().numpy()
    bias = conv.linear.bias.detach().double().numpy()
    out = np.zeros((x.shape[0], w.shape[0]))
    for e in range(x.shape[0]):
        a, b, c, d = gemm[e]
        feat = np.concatenate([x[e], x[a] + x[c], x[b] + x[d], np.abs(x[a] - x[c]), np.abs(x[b] - x[d])])
        out[e] = w @ feat + bias
    return out


def test_meshconv_equals_slow_loop_and_is_face_order_invariant() -> None:
    topo = build_edge_topology(_sphere(1).faces)
    torch.manual_seed(0)
    conv = MeshConv(7, 5).double()
    x = torch.randn(topo.n_edges, 7, dtype=torch.float64)
    gemm = torch.as_tensor(topo.gemm)
    out = conv(x, gemm).detach().numpy()
    ref = _reference_meshconv(conv, x.numpy(), topo.gemm)
    np.testing.assert_allclose(out, ref, atol=1e-6)
    swapped = conv(x, gemm[:, [2, 3, 0, 1]]).detach().numpy()
    np.testing.assert_allclose(swapped, out, atol=1e-12)
    # Changing the pairing (a with d instead of c) does change the result.
    wrong = conv(x, gemm[:, [0, 1, 3, 2]]).detach().numpy()
    assert np.abs(wrong - out).max() > 1e-3


@pytest.mark.parametrize("open_mesh", [False, True])
def test_symmetric_features_equal_autograd_bit_for_bit(open_mesh: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """The hand-written backward (threshold 0) against autograd's composition (a threshold no mesh reaches)."""
    faces = _sphere(2).faces
    topo = build_edge_topology(faces[3:] if open_mesh else faces, allow_boundary=open_mesh)
    assert (topo.n_boundary > 0) == open_mesh
    gemm = torch.as_tensor(topo.gemm)
    generator = torch.Generator().manual_seed(0)
    x = torch.randn(topo.n_edges, 9, generator=generator)
    x[::7, 2] = 0.0  # ties: |a - c| at 0, where abs' gradient is 0
    weight = torch.randn(topo.n_edges, 45, generator=generator)
    grads = []
    for threshold in (1 << 60, 0):
        monkeypatch.setattr(meshnet, "FUSED_MIN_VALUES", threshold)
        leaf = x.clone().requires_grad_(True)
        out = symmetric_features(leaf, gemm)
        (out * weight).sum().backward()
        grads.append((out.detach(), leaf.grad))
    assert torch.equal(grads[0][0], grads[1][0])
    assert torch.equal(grads[0][1], grads[1][1])
    assert grads[1][1].abs().sum() > 0


def test_priornet_fit_is_the_same_with_either_backward(monkeypatch: pytest.MonkeyPatch) -> None:
    """Ten Adam steps of a PriorNet give the same weights, to the bit, with or without the fused features."""
    topo = build_edge_topology(_sphere(2).faces)
    x = torch.as_tensor(random_edge_input(topo.edges, topo.n_vertices, seed=1))
    gemm = torch.as_tensor(topo.gemm)
    target = torch.randn(topo.n_edges, 6, generator=torch.Generator().manual_seed(2))
    weights = []
    for threshold in (0, 1 << 60):
        monkeypatch.setattr(meshnet, "FUSED_MIN_VALUES", threshold)
        torch.manual_seed(0)
        net = PriorNet(channels=16, res_blocks=2)
        start = net.first.linear.weight.detach().clone()
        optimizer = torch.optim.Adam(net.parameters(), lr=1e-2)
        for _ in range(10):
            optimizer.zero_grad()
            (net(x, gemm) - 0.1 * target).square().mean().backward()
            optimizer.step()
        weights.append([p.detach().clone() for p in net.parameters()])
    assert all(torch.equal(a, b) for a, b in zip(*weights, strict=True))
    assert (weights[0][0] - start).abs().max() > 1e-3  # the fit moved the weights


def test_neighbour_inverse_lists_each_slot_once() -> None:
    topo = build_edge_topology(_sphere(1).faces[1:], allow_boundary=True)
    gemm = torch.as_tensor(topo.gemm)
    inverse = neighbour_inverse(gemm)
    flat = gemm.reshape(-1)
    slots = inverse[inverse < flat.numel()]
    assert torch.equal(torch.sort(slots).values, torch.arange(flat.numel()))
    for e in range(topo.n_edges):
        row = inverse[e][inverse[e] < flat.numel()]
        assert torch.all(flat[row] == e) and torch.all(row[1:] > row[:-1])
    # Padding only where an edge is read fewer times than the most-read one.
    padded = (inverse == flat.numel()).sum(1)
    assert torch.equal(padded, inverse.shape[1] - torch.bincount(flat, minlength=topo.n_edges))
    assert neighbour_inverse(torch.as_tensor(build_edge_topology(_sphere(1).faces).gemm)).shape[1] == 4


def test_priornet_face_order_invariant_and_starts_near_zero() -> None:
    mesh = _sphere(1)
    topo = build_edge_topology(mesh.faces)
    torch.manual_seed(0)
    net = PriorNet(channels=16, res_blocks=2)
    x = torch.as_tensor(random_edge_input(topo.edges, len(mesh.vertices), seed=3))
    gemm = torch.as_tensor(topo.gemm)
    out = net(x, gemm)
    assert out.shape == (topo.n_edges, 6)
    assert out.abs().max() < 1e-2
    torch.testing.assert_close(net(x, gemm[:, [2, 3, 0, 1]]), out, atol=1e-6, rtol=0)
    block = MeshResBlock(6, 8)
    assert block(x, gemm).shape == (topo.n_edges, 8)
    out.pow(2).sum().backward()
    assert net.first.linear.weight.grad is not None and net.first.linear.weight.grad.abs().sum() > 0


def test_edge_to_vertex_on_tetrahedron() -> None:
    topo = build_edge_topology(TETRA_FACES)
    np.testing.assert_array_equal(topo.edges, [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
    edges = torch.as_tensor(topo.edges)
    # Every edge predicts its own index for both endpoints: vertex v gets the
    # mean index of its three edges: v0 {0,1,2}, v1 {0,3,4}, v2 {1,3,5}, v3 {2,4,5}.
    out = torch.arange(6, dtype=torch.float64).unsqueeze(1).repeat(1, 6)
    got = edge_to_vertex(out, edges, 4)
    expected = np.array([1.0, 7.0 / 3.0, 3.0, 11.0 / 3.0])[:, None].repeat(3, 1)
    np.testing.assert_allclose(got.numpy(), expected, atol=1e-12)
    # Endpoint-specific values: column block 0:3 goes to edges[:, 0], 3:6 to edges[:, 1].
    out = torch.cat([edges[:, :1].double().repeat(1, 3), -edges[:, 1:].double().repeat(1, 3)], dim=1)
    got = edge_to_vertex(out, edges, 4)[:, 0].numpy()
    # v0: three edges as endpoint 0 -> 0; v1: (0,1) as end 1 -> -1, (1,2), (1,3) as end 0 -> 1: mean 1/3.
    np.testing.assert_allclose(got, [0.0, 1.0 / 3.0, (-2 - 2 + 2) / 3.0, -3.0], atol=1e-12)


def test_random_edge_input_is_seeded_and_per_vertex() -> None:
    topo = build_edge_topology(TETRA_FACES)
    x1 = random_edge_input(topo.edges, 4, seed=5)
    x2 = random_edge_input(topo.edges, 4, seed=5)
    np.testing.assert_array_equal(x1, x2)
    assert x1.shape == (6, 6) and x1.dtype == np.float32
    # Edge (0, 1) and (0, 2) share vertex 0's vector in their first three channels.
    np.testing.assert_array_equal(x1[0, :3], x1[1, :3])
    np.testing.assert_array_equal(x1[0, 3:], x1[3, :3])
