"""Fit the 3D self-prior (a MeshCNN-style network) to a point cloud.

Coarse-to-fine, as in Point2Mesh and the Deep Hybrid Self-Prior paper: start
from the convex hull of the points remeshed to ``cfg.init_faces`` triangles,
fit ``cfg.stage_steps[0]`` Adam steps of

    loss = Chamfer(surface samples, points) + cfg.edge_weight * edge_loss,

(optionally with a cosine learning-rate decay to ``cfg.lr_final``)
then for every later stage remesh the result watertight to
``cfg.stage_faces[s]`` faces and fit again with a fresh network and a fresh
fixed input. The network predicts offsets from the stage's start mesh, so the
first step of every stage starts exactly at that mesh.

Points must already be in the normalised unit frame (the caller normalises).
Deterministic on the CPU for a given seed: the network is initialised from
``seed``, the fixed input and the part split use numpy generators seeded from
it, surface sampling uses a ``torch.Generator``, and KD-tree queries are exact.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy.cluster.vq import kmeans2
from scipy.spatial import cKDTree
from torch import nn
from tqdm.auto import tqdm

from dhsp_lite.config import Prior3DConfig, pick_device
from dhsp_lite.memory import keep_freed_memory
from dhsp_lite.optim import CosineLR, CpuAdam, adam
from dhsp_lite.prior3d.losses import chamfer_kdtree, edge_loss
from dhsp_lite.prior3d.meshnet import (
    PriorNet,
    build_edge_topology,
    edge_to_vertex,
    random_edge_input,
    vertex_degrees,
)
from dhsp_lite.prior3d.remesh import check_points, initial_mesh, refine_remesh, watertight_remesh
from dhsp_lite.prior3d.sampling import sample_surface_points

__all__ = [
    "Prior3DResult",
    "MeshPriorModel",
    "split_into_parts",
    "surface_term_weight",
    "cosine_lr",
    "fit_stage",
    "fit_prior3d",
]


@dataclass
class Prior3DResult:
    """Outcome of a 3D-prior fit.

    Attributes:
        vertices: (V, 3) float64 fitted positions.
        faces: (F, 3) int64 faces.
        history: one dict per step with ``stage``, ``step``, ``loss``,
            ``chamfer``, ``edge`` and ``faces``.
        snapshots: ``(stage, step, vertices (V, 3) copy, faces (F, 3))`` every
            ``snapshot_every`` steps and at the end of each stage.
        seconds: wall time of the fit (remeshing included).
        model: the fitted :class:`MeshPriorModel` of the (last) stage, whose output is ``vertices``
            (what a warm-started later fit continues, :func:`fit_stage`'s ``warm``).
    """

    vertices: np.ndarray
    faces: np.ndarray
    history: list[dict] = field(default_factory=list)
    snapshots: list[tuple[int, int, np.ndarray, np.ndarray]] = field(default_factory=list)
    seconds: float = 0.0
    model: MeshPriorModel | None = None


def split_into_parts(
    vertices: np.ndarray, faces: np.ndarray, max_part_faces: int, seed: int = 0
) -> list[np.ndarray]:
    """Split the faces into overlapping parts of at most ``max_part_faces`` faces.

    Face centroids are clustered with k-means (k starts at
    ``ceil(F / (0.7 max_part_faces))``); each cluster grows by its one-ring
    (every face sharing a vertex with it), so neighbouring parts overlap by a
    band of faces. k grows until every grown part fits.

    Args:
        vertices: (V, 3) positions.
        faces: (F, 3) vertex indices.
        max_part_faces: the largest allowed part.
        seed: seed of the k-means initialisation.

    Returns:
        Sorted face-index arrays, one per part; together they cover every face.

    Raises:
        ValueError: if ``max_part_faces`` is too small to split into parts.
    """
    faces = np.asarray(faces, dtype=np.int64)
    n_faces = faces.shape[0]
    if n_faces <= max_part_faces:
        return [np.arange(n_faces)]
    if max_part_faces < 50:
        raise ValueError(f"max_part_faces must be >= 50 to split a mesh, got {max_part_faces}")
    centroids = np.asarray(vertices, dtype=np.float64)[faces].mean(axis=1)
    n_vertices = int(faces.max()) + 1
    k = int(np.ceil(n_faces / (0.7 * max_part_faces)))
    for _ in range(50):
        _, labels = kmeans2(centroids, k, minit="++", seed=np.random.default_rng(seed))
        parts = []
        for label in np.unique(labels):
            in_part = np.zeros(n_vertices, dtype=bool)
            in_part[faces[labels == label].reshape(-1)] = True
            parts.append(np.flatnonzero(in_part[faces].any(axis=1)))
        if max(len(p) for p in parts) <= max_part_faces:
            return parts
        k += 1
    raise ValueError(f"could not split {n_faces} faces into parts of at most {max_part_faces} faces")


class MeshPriorModel(nn.Module):
    """Vertices of a mesh as the output of one or more :class:`PriorNet`.

    ``forward()`` returns ``base + offsets`` (V, 3). With one part the offsets
    are the network's per-edge endpoint offsets averaged onto the vertices.
    With several (overlapping, open) parts each has its own network over its
    sub-mesh (boundary edges use themselves as missing neighbours) and a vertex
    shared by parts gets the mean of their offsets. With ``optimize_vertices``
    the offsets are a free (V, 3) parameter instead (the ablation without the
    prior).

    Args:
        vertices: (V, 3) start positions.
        faces: (F, 3) faces of a closed manifold mesh.
        cfg: network width / depth and ``max_part_faces``.
        seed: seed of the network weights, the fixed input and the split.
        device: torch device.
        optimize_vertices: optimise offsets directly (no network).
    """

    def __init__(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        cfg: Prior3DConfig,
        seed: int = 0,
        device: torch.device | str = "cpu",
        optimize_vertices: bool = False,
    ) -> None:
        super().__init__()
        device = torch.device(device)
        faces = np.asarray(faces, dtype=np.int64)
        n_vertices = len(vertices)
        self.n_vertices = n_vertices
        self.faces = faces
        self.seed = seed
        self.start_vertices = np.asarray(vertices, dtype=np.float64).copy()
        self.optimize_vertices = optimize_vertices
        self.register_buffer(
            "base", torch.as_tensor(np.asarray(vertices), dtype=torch.float32, device=device)
        )
        build_edge_topology(faces, n_vertices)  # closed-manifold check of the whole mesh
        if optimize_vertices:
            self.offsets = nn.Parameter(torch.zeros(n_vertices, 3, device=device))
            self.n_parts = 0
            return
        rng = np.random.default_rng(seed)
        vertex_noise = rng.standard_normal((n_vertices, 3))
        parts = split_into_parts(vertices, faces, cfg.max_part_faces, seed=seed)
        self.n_parts = len(parts)
        self.nets = nn.ModuleList()
        self._parts: list[dict[str, torch.Tensor]] = []
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            for part in parts:
                sub = faces[part]
                vids, local = np.unique(sub.reshape(-1), return_inverse=True)
                local = local.reshape(-1, 3)
                topo = build_edge_topology(local, len(vids), allow_boundary=len(parts) > 1)
                x = random_edge_input(topo.edges, len(vids), vertex_noise=vertex_noise[vids])
                edges_t = torch.as_tensor(topo.edges, device=device)
                self._parts.append(
                    {
                        "vids": torch.as_tensor(vids, device=device),
                        "edges": edges_t,
                        "gemm": torch.as_tensor(topo.gemm, device=device),
                        "input": torch.as_tensor(x, device=device),
                        "degrees": vertex_degrees(edges_t, len(vids)),
                    }
                )
                self.nets.append(PriorNet(cfg.channels, cfg.res_blocks).to(device))
        if len(parts) > 1:
            cover = torch.zeros(n_vertices, device=device)
            for p in self._parts:
                cover.index_add_(0, p["vids"], torch.ones(len(p["vids"]), device=device))
            self.register_buffer("cover", cover.clamp_min(1.0))

    def forward(self) -> torch.Tensor:
        """Current vertex positions, (V, 3) float32."""
        if self.optimize_vertices:
            return self.base + self.offsets
        if self.n_parts == 1:
            p = self._parts[0]
            out = self.nets[0](p["input"], p["gemm"])
            return self.base + edge_to_vertex(out, p["edges"], self.n_vertices, p["degrees"])
        total = torch.zeros_like(self.base)
        for net, p in zip(self.nets, self._parts, strict=True):
            out = net(p["input"], p["gemm"])
            total = total.index_add(
                0, p["vids"], edge_to_vertex(out, p["edges"], len(p["vids"]), p["degrees"])
            )
        return self.base + total / self.cover.unsqueeze(1)

    @torch.no_grad()
    def rebase(self, vertices: np.ndarray) -> None:
        """Move the model so that its output is ``vertices`` and keep what the network learnt.

        ``base`` becomes ``vertices - offsets`` for the current offsets, so the next ``forward()``
        returns ``vertices`` (up to float32 rounding) and the fit continues from there with the
        same weights and fixed input: a warm start on a mesh of the same connectivity.

        Args:
            vertices: (V, 3) new positions of the model's mesh.

        Raises:
            ValueError: if ``vertices`` does not have the model's V rows.
        """
        vertices = np.asarray(vertices)
        if vertices.shape != (self.n_vertices, 3):
            raise ValueError(f"rebase needs ({self.n_vertices}, 3) vertices, got {vertices.shape}")
        offsets = self() - self.base
        self.base.copy_(torch.as_tensor(vertices, dtype=torch.float32, device=self.base.device) - offsets)

    def export(self) -> dict[str, np.ndarray]:
        """The model as numpy arrays (a run's checkpoint): what :meth:`restore` rebuilds it from.

        Returns:
            ``seed``, ``start_vertices`` and ``faces`` (the constructor's arguments, which fix the
            parts and the fixed input) and ``state.<name>`` for every entry of ``state_dict()``.
        """
        arrays = {"seed": np.array(self.seed), "start_vertices": self.start_vertices, "faces": self.faces,
                  "optimize_vertices": np.array(self.optimize_vertices)}
        arrays.update({f"state.{k}": v.detach().cpu().numpy() for k, v in self.state_dict().items()})
        return arrays

    @classmethod
    def restore(cls, arrays: dict[str, np.ndarray], cfg: Prior3DConfig,
                device: torch.device | str = "cpu") -> MeshPriorModel:
        """The model :meth:`export` wrote, rebuilt with ``cfg``'s network sizes on ``device``."""
        model = cls(arrays["start_vertices"], arrays["faces"], cfg, seed=int(arrays["seed"]), device=device,
                    optimize_vertices=bool(arrays["optimize_vertices"]))
        state = {k[len("state."):]: torch.as_tensor(v) for k, v in arrays.items() if k.startswith("state.")}
        model.load_state_dict(state)
        return model


def surface_term_weight(cfg: Prior3DConfig, n_points: int) -> float:
    """Weight of the Chamfer term that pulls mesh samples to their nearest points.

    ``cfg.chamfer_surface_weight * min(1, n_points / cfg.n_samples) ** cfg.chamfer_balance``
    (see :class:`~dhsp_lite.config.Prior3DConfig`).

    Args:
        cfg: 3D-prior settings.
        n_points: number of input points N.

    Returns:
        The weight (>= 0).
    """
    ratio = min(1.0, n_points / cfg.n_samples)
    return float(cfg.chamfer_surface_weight * ratio**cfg.chamfer_balance)


def cosine_lr(optimizer: CpuAdam | torch.optim.Optimizer, steps: int, final: float) -> CosineLR | None:
    """A cosine decay of the learning rate from its value to ``final`` times it over ``steps`` steps.

    Args:
        optimizer: the optimizer (its current learning rates are the start).
        steps: number of steps of the fit.
        final: learning-rate factor at the last step, in (0, 1]; 1 means constant.

    Returns:
        The schedule (call ``step()`` after each optimizer step), or None when ``final == 1``.
    """
    if final >= 1.0 or steps <= 1:
        return None
    return CosineLR(optimizer, steps, final)


def fit_stage(
    vertices: np.ndarray,
    faces: np.ndarray,
    points: np.ndarray,
    steps: int,
    cfg: Prior3DConfig,
    device: str | torch.device = "cpu",
    seed: int = 0,
    progress: bool = True,
    stage: int = 0,
    target_tree: cKDTree | None = None,
    optimize_vertices: bool = False,
    edge_weight: float | None = None,
    snapshot_every: int = 0,
    warm: MeshPriorModel | None = None,
) -> Prior3DResult:
    """Fit one mesh (fixed connectivity) to the points for ``steps`` Adam steps.

    Each step samples ``cfg.n_samples`` surface points (area-weighted,
    differentiable), and minimises squared KD-tree Chamfer to ``points`` plus
    ``edge_weight`` times the mean squared edge length.

    With ``warm`` the fit continues that model (a network fitted before on a mesh of the same
    faces) instead of a new one: it is rebased onto ``vertices`` (:meth:`MeshPriorModel.rebase`),
    so the first step starts at ``vertices`` with the learnt weights; ``seed`` then seeds only the
    sampling. The model is changed in place. A new Adam starts either way.

    Args:
        vertices: (V, 3) start positions (normalised frame).
        faces: (F, 3) faces of a closed manifold mesh.
        points: (N, 3) target points (normalised frame).
        steps: number of Adam steps (>= 0).
        cfg: 3D-prior settings (``lr``, ``edge_weight``, ``n_samples``, network size,
            ``max_part_faces``).
        device: ``"cpu"``, ``"cuda"``, ``"auto"`` or a torch device.
        seed: seed of network, input and sampling.
        progress: show a tqdm bar with the loss.
        stage: stage number written to the history and snapshots.
        target_tree: ``cKDTree`` of ``points`` (built here when ``None``).
        optimize_vertices: ablation: Adam on vertex offsets instead of the network.
        edge_weight: overrides ``cfg.edge_weight`` (e.g. 0 for the no-edge-loss run).
        snapshot_every: keep a copy of the vertices every this many steps (0: none).
        warm: a model to continue (same faces as ``faces``), or None for a new one.

    Returns:
        :class:`Prior3DResult` of this stage (same faces as the input).

    Raises:
        ValueError: on bad input (shapes, a non-manifold mesh, negative steps, a ``warm`` model of
            other faces).
    """
    start = time.perf_counter()
    points = check_points(points)
    faces = np.asarray(faces, dtype=np.int64)
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    if snapshot_every < 0:
        raise ValueError(f"snapshot_every must be >= 0, got {snapshot_every}")
    weight = cfg.edge_weight if edge_weight is None else float(edge_weight)
    dev = pick_device(device)
    if target_tree is None:
        target_tree = cKDTree(points)
    elif target_tree.n != len(points):
        raise ValueError(f"target_tree holds {target_tree.n} points but {len(points)} points were given")

    if warm is None:
        model = MeshPriorModel(vertices, faces, cfg, seed=seed, device=dev, optimize_vertices=optimize_vertices)
    else:
        if not np.array_equal(warm.faces, faces):
            raise ValueError(f"the warm model's mesh has other faces ({len(warm.faces)}) than this fit's ({len(faces)})")
        if warm.optimize_vertices != optimize_vertices:
            raise ValueError("the warm model's optimize_vertices differs from this fit's")
        if warm.base.device.type != torch.device(dev).type:
            raise ValueError(f"the warm model is on {warm.base.device}, this fit runs on {dev}")
        model = warm
        model.rebase(vertices)
    target = torch.as_tensor(points, dtype=torch.float32, device=dev)
    faces_t = torch.as_tensor(faces, device=dev)
    edges_t = torch.as_tensor(build_edge_topology(faces, len(vertices)).edges, device=dev)
    surface_weight = surface_term_weight(cfg, len(points))
    generator = torch.Generator(device=dev)
    generator.manual_seed(seed)
    optimizer = adam(model.parameters(), cfg.lr)
    schedule = cosine_lr(optimizer, steps, cfg.lr_final)
    history: list[dict] = []
    snapshots: list[tuple[int, int, np.ndarray, np.ndarray]] = []

    keep_freed_memory()  # each step's tensors reuse the last step's memory (no page faults)
    bar = tqdm(
        range(steps), desc=f"3D prior stage {stage} ({len(faces)} faces)", disable=not progress, leave=False
    )
    for step in bar:
        optimizer.zero_grad(set_to_none=True)
        verts = model()
        if snapshot_every and step % snapshot_every == 0:
            snapshots.append((stage, step, verts.detach().cpu().numpy().astype(np.float64), faces))
        samples = sample_surface_points(verts, faces_t, cfg.n_samples, generator)
        chamfer = chamfer_kdtree(samples, target, target_tree, surface_weight=surface_weight)
        edge = edge_loss(verts, edges_t, cfg.edge_loss)
        loss = chamfer + weight * edge
        loss.backward()
        optimizer.step()
        if schedule is not None:
            schedule.step()
        record = {
            "stage": stage,
            "step": step,
            "loss": float(loss.detach()),
            "chamfer": float(chamfer.detach()),
            "edge": float(edge.detach()),
            "faces": len(faces),
        }
        history.append(record)
        bar.set_postfix(loss=f"{record['loss']:.3e}", refresh=False)
    bar.close()
    with torch.no_grad():
        final = model().cpu().numpy().astype(np.float64)
    if not np.isfinite(final).all():
        raise RuntimeError("the 3D-prior fit diverged (non-finite vertices); lower cfg.lr")
    if snapshot_every:
        snapshots.append((stage, steps, final.copy(), faces))
    return Prior3DResult(
        vertices=final,
        faces=faces,
        history=history,
        snapshots=snapshots,
        seconds=time.perf_counter() - start,
        model=model,
    )


def fit_prior3d(
    points: np.ndarray,
    cfg: Prior3DConfig,
    init: tuple[np.ndarray, np.ndarray] | None = None,
    device: str | torch.device = "cpu",
    seed: int = 0,
    progress: bool = True,
    snapshot_every: int = 0,
    edge_weight: float | None = None,
    optimize_vertices: bool = False,
) -> Prior3DResult:
    """Coarse-to-fine 3D self-prior fit of a mesh to a point cloud.

    Stage 0 starts from ``init`` or :func:`~dhsp_lite.prior3d.remesh.initial_mesh` of kind
    ``cfg.init`` (the convex hull, or an alpha wrap) with ``cfg.init_faces`` faces; stage ``s > 0`` starts from
    :func:`~dhsp_lite.prior3d.remesh.watertight_remesh` of the previous result to
    ``cfg.stage_faces[s]`` faces (resolution ``cfg.watertight_resolution``), or with
    ``cfg.remesh="subdivide"`` from :func:`~dhsp_lite.prior3d.remesh.refine_remesh` of it
    (``"manifold_dense"``: the watertight remesh with ``project_dense``).
    Each stage runs :func:`fit_stage` for ``cfg.stage_steps[s]`` steps with a new
    network (seed ``seed + s``). The points' KD-tree is built once.

    Args:
        points: (N, 3) points in the normalised unit frame.
        cfg: 3D-prior settings.
        init: optional ``(vertices (V, 3), faces (F, 3))`` start mesh (closed manifold).
        device: ``"cpu"``, ``"cuda"``, ``"auto"`` or a torch device.
        seed: random seed.
        progress: show tqdm bars.
        snapshot_every: keep vertex copies every this many steps (0: none).
        edge_weight: overrides ``cfg.edge_weight``.
        optimize_vertices: ablation: optimise vertex offsets directly.

    Returns:
        :class:`Prior3DResult` with the final mesh, the history of all stages,
        snapshots and the wall time.

    Raises:
        ValueError: on bad input or inconsistent ``cfg`` stage lists.
    """
    start = time.perf_counter()
    points = check_points(points)
    if len(cfg.stage_steps) != len(cfg.stage_faces) or not cfg.stage_steps:
        raise ValueError(
            f"cfg.stage_steps ({len(cfg.stage_steps)}) and cfg.stage_faces ({len(cfg.stage_faces)}) "
            "must be non-empty and of the same length"
        )
    if init is None:
        vertices, faces = initial_mesh(points, cfg.init_faces, cfg.init, wrap_spacing=cfg.wrap_spacing,
                                       smooth=cfg.start_smooth, project=cfg.start_project)
    else:
        vertices, faces = np.asarray(init[0], dtype=np.float64), np.asarray(init[1], dtype=np.int64)
    tree = cKDTree(points)
    history: list[dict] = []
    snapshots: list[tuple[int, int, np.ndarray, np.ndarray]] = []
    for stage, steps in enumerate(cfg.stage_steps):
        if stage > 0:
            if cfg.remesh == "subdivide":
                vertices, faces = refine_remesh(vertices, faces, cfg.stage_faces[stage])
            else:
                vertices, faces = watertight_remesh(
                    vertices, faces, cfg.stage_faces[stage], resolution=cfg.watertight_resolution, seed=seed,
                    project_dense=cfg.remesh == "manifold_dense",
                )
        result = fit_stage(
            vertices,
            faces,
            points,
            steps,
            cfg,
            device=device,
            seed=seed + stage,
            progress=progress,
            stage=stage,
            target_tree=tree,
            optimize_vertices=optimize_vertices,
            edge_weight=edge_weight,
            snapshot_every=snapshot_every,
        )
        vertices, faces = result.vertices, result.faces
        history.extend(result.history)
        snapshots.extend(result.snapshots)
    return Prior3DResult(
        vertices=vertices,
        faces=faces,
        history=history,
        snapshots=snapshots,
        seconds=time.perf_counter() - start,
        model=result.model,
    )
