"""Ablation sweeps: each configuration is the preset changed by one line, scored on a few shapes.

Example::

    from dataclasses import replace
    base = load_preset("ci")
    table = run_sweep({"paper": base,
                       "no edge loss": replace(base, prior3d=replace(base.prior3d, edge_weight=0.0))},
                      shapes=["blob"], condition="noise1")
    print(table.to_markdown()); table.plot("f1")

A configuration is a :class:`~dhsp_lite.config.Preset` (the full pipeline with it), a
:class:`~dhsp_lite.pipeline.RunSettings` (e.g. ``prior2d=False``), or a callable
``(cloud, seed) -> mesh`` for anything else (a texture by vertex colours, a peer).
Inputs are sampled as in the benchmark (:mod:`dhsp_lite.bench.cases`) and scored with the
benchmark's :class:`~dhsp_lite.bench.quality.ScoreConfig`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence

import trimesh
from tqdm.auto import tqdm

from dhsp_lite.bench.cases import get_condition, load_gt, make_input
from dhsp_lite.bench.quality import ScoreConfig, score_config_for
from dhsp_lite.bench.tables import Table
from dhsp_lite.config import Preset
from dhsp_lite.io import PointCloud
from dhsp_lite.metrics import geometry_metrics
from dhsp_lite.pipeline import RunSettings, reconstruct_points

GEOMETRY_KEYS = ("f1", "f05", "cd", "nc", "emd", "precision1", "recall1")
TEXTURE_KEYS = ("psnr", "ssim", "iou", "niqe")

Config = Preset | RunSettings | Callable[[PointCloud, int], trimesh.Trimesh]


def quick_preset(preset: Preset) -> Preset:
    """The ``ci`` preset cut to a few seconds per run (notebooks and tests); others unchanged.

    Cuts the 3D prior to one 500-face stage of 25 steps, one hybrid iteration of 10 DIP steps
    at 64², 10 cleanup steps, a 15-step texture, 2,000 points. The numbers it gives show that the
    code runs and how to read the tables, not how well the method works: use ``default`` for that.
    """
    if preset.name != "ci":
        return preset
    r = dataclasses.replace
    return r(
        preset,
        n_points=2000,
        prior3d=r(preset.prior3d, stage_faces=(preset.prior3d.init_faces,), stage_steps=(25,), n_samples=2000),
        prior2d=r(preset.prior2d, steps=10, iterations=1, cleanup_steps=10),
        texture=r(preset.texture, steps=15),
    )


def _reconstruct(config: Config, pc: PointCloud, seed: int, need_texture: bool) -> trimesh.Trimesh:
    if isinstance(config, Preset):
        config = RunSettings(preset=config, device="cpu", seed=seed, texture=need_texture)
    if isinstance(config, RunSettings):
        mesh, _ = reconstruct_points(pc, config, progress=False)
        return mesh
    if callable(config):
        return config(pc, seed)
    raise ValueError(f"a sweep configuration must be a Preset, RunSettings or a callable, got {type(config).__name__}")


def run_sweep(
    configs: dict[str, Config],
    shapes: Sequence[str],
    condition: str = "noise1",
    seed: int = 0,
    metrics: Sequence[str] = ("f1", "cd", "nc"),
    n_points: int | None = None,
    score: ScoreConfig | None = None,
    progress: bool = True,
) -> Table:
    """Run every configuration on every shape under one input condition and score it.

    Args:
        configs: label -> configuration (see the module docstring).
        shapes: data_gen shapes or shared meshes (:func:`dhsp_lite.bench.cases.load_gt`).
        condition: a key of :data:`dhsp_lite.bench.cases.CONDITIONS`.
        seed: seed of the input sampling and of the runs.
        metrics: which of ``f1 f05 cd nc emd precision1 recall1`` and ``psnr ssim iou niqe`` to
            report (texture metrics need a textured GT; they cost a render per view).
        n_points: cap on the input size (None: the smallest ``n_points`` of the Preset configs,
            else the condition's own).
        score: scoring sizes (None: :func:`dhsp_lite.bench.quality.score_config_for` the first
            Preset config, else the full docs/EVALUATION.md sizes).
        progress: a progress bar over the runs.

    Returns:
        A :class:`~dhsp_lite.bench.tables.Table`, one row per (config, shape) with the metrics
        and ``seconds``; ``to_markdown()`` gives the per-config means, ``plot(metric)`` a bar chart.

    Raises:
        ValueError: no configurations or shapes, or an unknown metric, shape or condition.
    """
    if not configs or not shapes:
        raise ValueError("run_sweep needs at least one configuration and one shape")
    bad = [m for m in metrics if m not in GEOMETRY_KEYS + TEXTURE_KEYS]
    if bad:
        raise ValueError(f"unknown metric(s) {bad}: choose from {', '.join(GEOMETRY_KEYS + TEXTURE_KEYS)}")
    cond = get_condition(condition)
    presets = [c.preset if isinstance(c, RunSettings) else c for c in configs.values()]
    presets = [p for p in presets if isinstance(p, Preset)]
    if n_points is None and presets:
        n_points = min(p.n_points for p in presets)
    if score is None:
        score = score_config_for(presets[0]) if presets else ScoreConfig()
    want_geo = any(m in GEOMETRY_KEYS for m in metrics)
    want_tex = any(m in TEXTURE_KEYS for m in metrics)
    rows = []
    bar = tqdm(total=len(configs) * len(shapes), desc=f"sweep ({condition})", disable=not progress)
    for shape in shapes:
        gt = load_gt(shape)
        pc = make_input(gt, cond, max_points=n_points, seed=seed)
        for label, config in configs.items():
            t0 = time.perf_counter()
            mesh = _reconstruct(config, pc, seed, need_texture=want_tex)
            seconds = time.perf_counter() - t0
            scores: dict[str, float] = {}
            if want_geo:
                scores.update(geometry_metrics(mesh, gt, n_samples=score.n_samples, emd_samples=score.emd_samples,
                                               seed=seed))
            if want_tex:
                from dhsp_lite.render import texture_metrics

                scores.update(texture_metrics(mesh, gt, size=score.render_size, n_views=score.n_views,
                                              niqe_size=score.niqe_size))
            rows.append({"config": label, "shape": shape, "condition": condition,
                         **{m: float(scores.get(m, float("nan"))) for m in metrics}, "seconds": seconds,
                         "mesh": mesh})
            bar.update(1)
    bar.close()
    return Table(rows, index="config", columns=[*metrics, "seconds"])
