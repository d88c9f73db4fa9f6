"""The hybrid loop: the 2D prior refines the mesh through its UV XYZ map, the 3D prior cleans up.

One iteration (the paper's Fig. 2, repeated ``Prior2DConfig.iterations`` times):

1. a UV atlas of the current mesh (xatlas, rescaled to the preset's resolution);
2. every input point -> its nearest surface point -> face, barycentric
   coordinates -> sub-pixel uv: the *sparse XYZ map* (uv, xyz) pairs;
3. a Deep-Image-Prior network is fitted so that its output, read by bilinear
   sampling at each point's uv, equals the point's xyz;
4. the dense map moves the vertices (read at every vertex's uv, seam copies
   averaged; or on a subdivided mesh, then decimated back);
5. the 3D prior runs again on the refined mesh to remove what the 2D step
   left at chart borders.

With ``prior2d=False`` step 5 alone runs, with the same step budget: the
3D-only ablation (about Point2Mesh), everything else equal.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from dhsp_lite.config import Preset, Prior2DConfig, pick_device
from dhsp_lite.prior2d.atlas import Atlas, make_atlas
from dhsp_lite.prior2d.dip import fit_dip_config
from dhsp_lite.prior2d.uvmap import (
    map_to_subdivided_mesh,
    map_to_vertices,
    mesh_to_map,
    points_uv,
    project_points,
    sample_map,
    seam_mean,
)
from dhsp_lite.prior3d.fit import MeshPriorModel, fit_stage
from dhsp_lite.prior3d.remesh import decimate


@dataclass
class Refine2DResult:
    """Outcome of one 2D-prior refinement.

    Attributes:
        vertices: (V', 3) refined vertices.
        faces: (F', 3) faces (the input's unless subdivided and decimated).
        atlas: the atlas used.
        uv: (N, 2) sub-pixel uv of every input point.
        dense: (3, H, W) the fitted dense XYZ map.
        base: (3, H, W) the start mesh's own positions written into the map.
        history: DIP loss per step.
        snapshots: DIP step -> (3, H, W) map.
        seconds: wall time.
        n_kept: vertices left in place by ``Prior2DConfig.max_move`` (every copy dropped).
        n_dropped: atlas copies left out of their vertex's seam mean by ``max_move``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    atlas: Atlas
    uv: np.ndarray
    dense: torch.Tensor
    base: torch.Tensor
    history: list[float] = field(default_factory=list)
    snapshots: dict[int, torch.Tensor] = field(default_factory=dict)
    seconds: float = 0.0
    n_kept: int = 0
    n_dropped: int = 0


def sparse_xyz_map(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, resolution: int, padding: int,
    min_coverage: float = 0.0,
) -> tuple[Atlas, np.ndarray]:
    """Atlas of the mesh and the sub-pixel uv of every input point.

    Args:
        vertices: (V, 3) mesh vertices.
        faces: (F, 3) mesh faces.
        points: (N, 3) input points.
        resolution: atlas side in pixels.
        padding: gutter between charts in pixels.
        min_coverage: below this share of the image covered by charts, the atlas is made again with
            smaller charts (:func:`~dhsp_lite.prior2d.atlas.make_atlas`; 0: xatlas's charts).

    Returns:
        The atlas and the points' uv (N, 2); the sparse XYZ map is ``(uv, points)``.
    """
    atlas = make_atlas(vertices, faces, resolution, padding, min_coverage=min_coverage)
    face_index, bary, _ = project_points(vertices, faces, points)
    return atlas, points_uv(atlas, face_index, bary)


def refine_2d(
    vertices: np.ndarray,
    faces: np.ndarray,
    points: np.ndarray,
    cfg: Prior2DConfig,
    device: str | torch.device = "cpu",
    seed: int = 0,
    progress: bool = True,
    snapshot_steps: tuple[int, ...] = (),
) -> Refine2DResult:
    """Refine a mesh with the 2D prior: atlas -> sparse XYZ map -> DIP -> vertex update.

    With ``cfg.residual`` the network learns an offset map added to the start
    mesh's own position map (``mesh_to_map``, gutters extrapolated), scaled by
    ``cfg.output_scale``; otherwise it predicts positions directly, as the paper.

    Args:
        vertices: (V, 3) mesh vertices (normalised frame).
        faces: (F, 3) faces of a closed manifold mesh.
        points: (N, 3) input points (normalised frame).
        cfg: 2D-prior settings.
        device: torch device.
        seed: seed of the DIP.
        progress: progress bar.
        snapshot_steps: DIP steps at which to keep a copy of the dense map.

    Returns:
        :class:`Refine2DResult`.
    """
    t0 = time.perf_counter()
    dev = pick_device(device)
    atlas, uv = sparse_xyz_map(vertices, faces, points, cfg.resolution, cfg.padding, cfg.min_coverage)
    base = torch.as_tensor(mesh_to_map(vertices, atlas), dtype=torch.float32).permute(2, 0, 1).contiguous()
    extra = {"base": base.to(dev), "output_scale": cfg.output_scale} if cfg.residual else {}
    dip = fit_dip_config(
        torch.as_tensor(uv, dtype=torch.float32),
        torch.as_tensor(points, dtype=torch.float32),
        cfg,
        output="linear",
        seed=seed,
        device=dev,
        progress=progress,
        snapshot_steps=snapshot_steps,
        zero_head=cfg.zero_head,
        **extra,
    )
    dense = dip.image.detach().cpu()
    if cfg.subdivide > 0:
        v, f = map_to_subdivided_mesh(dense, atlas, vertices, faces, cfg.subdivide)
        v, f = decimate(v, f, len(faces))
        n_kept = n_dropped = 0
    else:
        v, n_kept, n_dropped = map_to_vertices_limited(dense, atlas, vertices, faces, cfg.max_move)
        f = np.asarray(faces)
    return Refine2DResult(
        vertices=v,
        faces=f,
        atlas=atlas,
        uv=uv,
        dense=dense,
        base=base,
        history=dip.history,
        snapshots={k: t.detach().cpu() for k, t in dip.snapshots.items()},
        seconds=time.perf_counter() - t0,
        n_kept=n_kept,
        n_dropped=n_dropped,
    )


def map_to_vertices_limited(
    image: torch.Tensor, atlas: Atlas, vertices: np.ndarray, faces: np.ndarray, max_move: float | None
) -> tuple[np.ndarray, int, int]:
    """Read the dense map at every atlas vertex, ignoring the copies that jump too far.

    Like :func:`dhsp_lite.prior2d.uvmap.map_to_vertices` (seam copies averaged), but an
    atlas copy whose reading lies farther than ``max_move`` mean edge lengths
    from the vertex's current position is left out of the mean, and a vertex
    with no copy left keeps its position (the 3D cleanup handles it). On a
    sparse map a few seam copies, mostly on charts of one or two triangles, read
    values far off the surface; one such copy in the mean is enough to spike
    the vertex.

    Args:
        image: (3, H, W) dense XYZ map.
        atlas: the atlas of the mesh.
        vertices: (V, 3) current positions.
        faces: (F, 3) faces (for the mean edge length).
        max_move: the limit in mean edge lengths (None: plain ``map_to_vertices``).

    Returns:
        (V, 3) new positions, the number of vertices left in place and the number of atlas
        copies left out.

    Raises:
        ValueError: for a non-positive ``max_move``.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if max_move is None:
        return map_to_vertices(image, atlas, len(vertices)).numpy().astype(np.float64), 0, 0
    if max_move <= 0:
        raise ValueError(f"max_move must be > 0 (mean edge lengths) or None, got {max_move}")
    faces = np.asarray(faces)
    edges = vertices[faces] - vertices[np.roll(faces, -1, axis=1)]  # (F, 3, 3)
    limit = max_move * float(np.linalg.norm(edges, axis=2).mean())
    uv = torch.as_tensor(atlas.uv, dtype=image.dtype, device=image.device)
    reads = sample_map(image, uv).detach().cpu().double()  # (Va, 3)
    current = torch.from_numpy(vertices)
    ok = torch.linalg.vector_norm(reads - current[atlas.vmapping], dim=1) <= limit
    mean, count = seam_mean(reads, atlas.vmapping, len(vertices), keep=ok)
    has = count > 0
    return torch.where(has[:, None], mean, current).numpy(), int((~has).sum()), int((~ok).sum())


@dataclass
class HybridOutput:
    """One hybrid iteration's result.

    Attributes:
        vertices: (V, 3) mesh after the 2D refinement and the 3D cleanup.
        faces: (F, 3) faces.
        after_2d: (vertices, faces) right after the 2D step (None when it was off).
        record: losses and timings for the report.
        model: the cleanup's fitted 3D network (whose output is ``vertices``): what the next
            iteration's cleanup continues with ``Prior2DConfig.warm_cleanup``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    after_2d: tuple[np.ndarray, np.ndarray] | None
    record: dict
    model: MeshPriorModel | None = None


def xyz_dip_config(cfg: Prior2DConfig, points: np.ndarray) -> Prior2DConfig:
    """The 2D step's settings for this cloud: ``cfg.heavy_average`` becomes the DIP's ``average`` on heavy noise.

    Heavy noise is what opens the final heavy-noise pass: the cloud's
    :func:`dhsp_lite.denoise.noise_gauge` at least ``cfg.denoise_gauge`` (the same reading, of the same
    points). Elsewhere, or with either setting None, ``cfg`` is returned as it is.

    Args:
        cfg: the run's 2D-prior settings.
        points: (N, 3) the input points (normalised frame).

    Returns:
        The settings of the XYZ map's fit.
    """
    if cfg.heavy_average is None or cfg.denoise_gauge is None:
        return cfg
    # Imported only where it is needed, as the pipeline's final pass does: the module-level import went with
    # two CI failures of tests/test_executors.py's cross-process equality (cause not proven).
    from dhsp_lite.denoise import noise_gauge

    if not noise_gauge(points) >= cfg.denoise_gauge:  # NaN (too sparse to tell): not heavy
        return cfg
    return replace(cfg, dip=replace(cfg.dip, average=cfg.heavy_average))


def hybrid_iteration(
    vertices: np.ndarray,
    faces: np.ndarray,
    points: np.ndarray,
    preset: Preset,
    prior2d: bool = True,
    device: str | torch.device = "cpu",
    seed: int = 0,
    progress: bool = True,
    warm: MeshPriorModel | None = None,
) -> HybridOutput:
    """One 3D <-> 2D iteration: 2D refinement (unless ``prior2d`` is False), then the 3D cleanup.

    With ``preset.prior2d.warm_cleanup`` and a ``warm`` model (the 3D network whose output is
    ``vertices``), the cleanup continues that network (changed in place) instead of a new one.

    Args:
        vertices: (V, 3) current mesh (normalised frame).
        faces: (F, 3) faces.
        points: (N, 3) input points (normalised frame).
        preset: the run's preset (``prior2d`` and ``prior3d`` settings).
        prior2d: run the 2D step; False gives the 3D-only ablation with the same 3D budget.
        device: torch device.
        seed: seed of this iteration.
        progress: progress bars.
        warm: the network of the fit before (used only with ``preset.prior2d.warm_cleanup``;
            None: a new network even then).

    Returns:
        :class:`HybridOutput`.
    """
    record: dict = {}
    after_2d = None
    if prior2d:
        cfg = xyz_dip_config(preset.prior2d, points)
        ref = refine_2d(vertices, faces, points, cfg, device=device, seed=seed, progress=progress)
        vertices, faces = ref.vertices, ref.faces
        after_2d = (vertices.copy(), faces.copy())
        record["dip_losses"] = ref.history
        record["seconds_2d"] = ref.seconds
        record["moves_undone"] = ref.n_kept
        record["copies_dropped"] = ref.n_dropped
        if cfg.dip.average is not None:
            record["dip_average"] = cfg.dip.average
    t0 = time.perf_counter()
    clean = fit_stage(
        vertices, faces, points, preset.prior2d.cleanup_steps, preset.prior3d,
        device=device, seed=seed + 1, progress=progress, stage=-1,
        warm=warm if preset.prior2d.warm_cleanup else None,
    )
    record["cleanup_losses"] = [h["loss"] for h in clean.history]
    record["seconds_3d"] = time.perf_counter() - t0
    return HybridOutput(clean.vertices, clean.faces, after_2d, record, model=clean.model)
