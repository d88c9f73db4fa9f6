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
Inputs are sampled as in the benchmark (:mod:`dhsp_lite.evaluation.conditions`) and scored with the
benchmark's :class:`~dhsp_lite.evaluation.methods.ScoreConfig`.

By default the runs go one after the other in this process. ``scheduler="local"`` runs them on a
Dask ``LocalCluster`` of ``workers`` processes started for the call, ``scheduler="tcp://HOST:8786"``
on an existing Dask cluster (the ``dask`` extra; :mod:`dhsp_lite.executors`): each
(configuration, shape) run is one task with one torch thread, and the table is the same.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence

import torch
import trimesh
from tqdm.auto import tqdm

from dhsp_lite.cache import cached
from dhsp_lite.config import Preset, load_preset
from dhsp_lite.evaluation.conditions import get_condition, load_gt, make_input
from dhsp_lite.evaluation.methods import ScoreConfig, score_config_for
from dhsp_lite.evaluation.metrics import geometry_metrics
from dhsp_lite.evaluation.tables import Table
from dhsp_lite.executors import Executor, open_executor
from dhsp_lite.io import PointCloud
from dhsp_lite.pipeline import RunSettings, reconstruct_points, result_mesh, run_stages, start_state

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
        prior2d=r(preset.prior2d, dip=r(preset.prior2d.dip, steps=10), iterations=1, cleanup_steps=10),
        texture=r(preset.texture, dip=r(preset.texture.dip, steps=15)),
    )


def tiny_preset() -> Preset:
    """The ``ci`` preset cut to about a second per case, named ``tiny``: for tests and smoke runs of
    the benchmark harness, whose numbers mean nothing (1,000 points, one 200-face stage of 4 steps,
    a 32² map of 3 DIP steps, a 3-step 32² texture).
    """
    ci = load_preset("ci")
    r = dataclasses.replace
    return r(
        ci,
        name="tiny",
        n_points=1000,
        prior3d=r(ci.prior3d, init_faces=200, stage_faces=(200,), stage_steps=(4,), channels=8, res_blocks=1,
                  n_samples=1000),
        prior2d=r(ci.prior2d, resolution=32, dip=r(ci.prior2d.dip, channels=8, depth=2, steps=3), iterations=1,
                  cleanup_steps=2),
        texture=r(ci.texture, resolution=32, dip=r(ci.texture.dip, channels=8, depth=2, steps=3)),
    )


def reconstruct_shared(pc: PointCloud, settings: RunSettings) -> trimesh.Trimesh:
    """:func:`~dhsp_lite.pipeline.reconstruct_points`, each stage's result kept in the cache and shared.

    The state after the 3D prior is kept under what that stage depends on (the points, the seed,
    ``prior3d``, the device and torch's thread count), the state after the 3D <-> 2D iterations under
    that plus ``prior2d`` and the 2D switch, the textured state under that plus ``texture``. So the
    configurations of a sweep that change only the 2D prior fit the 3D prior once, a texture
    ablation fits the geometry once, and a second run of the same sweep reads every result back
    (:func:`dhsp_lite.cache.cached`; ``DHSP_CACHE=off`` turns it off). Each stage is seeded by its
    index (:func:`~dhsp_lite.pipeline.stage_seed`), so a stage started from a kept state gives what
    the uninterrupted run gives, bit for bit.

    Args:
        pc: the input cloud.
        settings: preset, device, seed and switches.

    Returns:
        The mesh in input coordinates, textured when the texture stage ran.
    """
    settings, state, norm = start_state(pc, settings)
    p = settings.preset
    key = {"points": state.points, "seed": settings.seed, "device": settings.device,
           "threads": torch.get_num_threads(), "prior3d": p.prior3d}
    k = p.prior2d.iterations
    state = cached("sweep-prior3d", key, lambda: run_stages(state, settings, until=1, progress=False))
    key |= {"prior2d": p.prior2d, "prior2d_on": settings.prior2d}
    state = cached("sweep-hybrid", key, lambda: run_stages(state, settings, first=1, until=1 + k, progress=False))
    if settings.texture:
        key |= {"colors": state.colors, "texture": p.texture}
        state = cached("sweep-texture", key, lambda: run_stages(state, settings, first=1 + k, progress=False))
    return result_mesh(state, norm)


def _reconstruct(config: Config, pc: PointCloud, seed: int, need_texture: bool, cache: bool) -> trimesh.Trimesh:
    if isinstance(config, Preset):
        config = RunSettings(preset=config, device="cpu", seed=seed, texture=need_texture)
    if isinstance(config, RunSettings):
        if config.texture and not need_texture:  # no texture metric asked for: skip the stage
            config = dataclasses.replace(config, texture=False)
        if cache:
            return reconstruct_shared(pc, config)
        mesh, _ = reconstruct_points(pc, config, progress=False)
        return mesh
    if callable(config):
        return config(pc, seed)
    raise ValueError(f"a sweep configuration must be a Preset, RunSettings or a callable, got {type(config).__name__}")


def _run_one(
    label: str, config: Config, shape: str, condition: str, n_points: int | None, seed: int,
    metrics: Sequence[str], score: ScoreConfig, cache: bool = False,
) -> dict:
    """One (configuration, shape) run, scored: the table row (with its mesh). One task of the sweep."""
    gt = load_gt(shape)
    pc = make_input(gt, get_condition(condition), max_points=n_points, seed=seed)
    want_geo = any(m in GEOMETRY_KEYS for m in metrics)
    want_tex = any(m in TEXTURE_KEYS for m in metrics)
    t0 = time.perf_counter()
    mesh = _reconstruct(config, pc, seed, need_texture=want_tex, cache=cache)
    seconds = time.perf_counter() - t0
    scores: dict[str, float] = {}
    if want_geo:
        scores.update(geometry_metrics(mesh, gt, n_samples=score.n_samples, emd_samples=score.emd_samples,
                                       seed=seed))
    if want_tex:
        from dhsp_lite.evaluation.render import texture_metrics

        scores.update(texture_metrics(mesh, gt, size=score.render_size, n_views=score.n_views,
                                      niqe_size=score.niqe_size))
    return {"config": label, "shape": shape, "condition": condition,
            **{m: float(scores.get(m, float("nan"))) for m in metrics}, "seconds": seconds, "mesh": mesh}


def run_sweep(
    configs: dict[str, Config],
    shapes: Sequence[str],
    condition: str = "noise1",
    seed: int = 0,
    metrics: Sequence[str] = ("f1", "cd", "nc"),
    n_points: int | None = None,
    score: ScoreConfig | None = None,
    progress: bool = True,
    scheduler: str | Executor | None = None,
    workers: int = 2,
    cache: bool = False,
) -> Table:
    """Run every configuration on every shape under one input condition and score it.

    Args:
        configs: label -> configuration (see the module docstring).
        shapes: data_gen shapes or shared meshes (:func:`dhsp_lite.evaluation.conditions.load_gt`).
        condition: a key of :data:`dhsp_lite.evaluation.conditions.CONDITIONS`.
        seed: seed of the input sampling and of the runs.
        metrics: which of ``f1 f05 cd nc emd precision1 recall1`` and ``psnr ssim iou niqe`` to
            report (texture metrics need a textured GT; they cost a render per view).
        n_points: cap on the input size (None: the smallest ``n_points`` of the Preset configs,
            else the condition's own).
        score: scoring sizes (None: :func:`dhsp_lite.evaluation.methods.score_config_for` the first
            Preset config, else the full docs/EVALUATION.md sizes).
        progress: a progress bar over the runs.
        scheduler: where the runs go: None, one after the other in this process; ``"local"``, a Dask
            ``LocalCluster`` of ``workers`` processes started (and closed) for this call;
            ``"tcp://HOST:8786"``, an existing Dask cluster; or an open
            :class:`~dhsp_lite.executors.Executor` (left open, e.g. one cluster for several
            sweeps). With Dask, each run is a task with one torch thread; a callable configuration
            travels by value (cloudpickle), so one defined in a notebook works.
        workers: worker processes of ``scheduler="local"``.
        cache: keep each run's stages in the cache and share them between configurations that
            differ only in later stages (:func:`reconstruct_shared`): a 2D-prior ablation fits the
            3D prior once, and the same sweep run again reads its results back. Only for the runs
            of this process (``scheduler=None``) and Preset / RunSettings configurations; the
            results are the same as without.

    Returns:
        A :class:`~dhsp_lite.evaluation.tables.Table`, one row per (config, shape) with the metrics
        and ``seconds``; ``to_markdown()`` gives the per-config means, ``plot(metric)`` a bar chart.

    Raises:
        ValueError: no configurations or shapes, or an unknown metric, shape or condition.
        ImportError: a Dask scheduler was asked for and Dask is not installed.
    """
    if not configs or not shapes:
        raise ValueError("run_sweep needs at least one configuration and one shape")
    if cache and scheduler is not None:
        raise ValueError("cache=True keeps the stages of this process's runs: use it with scheduler=None")
    bad = [m for m in metrics if m not in GEOMETRY_KEYS + TEXTURE_KEYS]
    if bad:
        raise ValueError(f"unknown metric(s) {bad}: choose from {', '.join(GEOMETRY_KEYS + TEXTURE_KEYS)}")
    get_condition(condition)
    for shape in shapes:
        load_gt(shape)  # an unknown shape fails here, before any run starts
    presets = [c.preset if isinstance(c, RunSettings) else c for c in configs.values()]
    presets = [p for p in presets if isinstance(p, Preset)]
    if n_points is None and presets:
        n_points = min(p.n_points for p in presets)
    if score is None:
        score = score_config_for(presets[0]) if presets else ScoreConfig()
    runs = [(label, shape) for shape in shapes for label in configs]  # the table's row order
    rows: list[dict] = [{}] * len(runs)
    bar = tqdm(total=len(runs), desc=f"sweep ({condition})", disable=not progress)
    with open_executor(scheduler, jobs=workers if scheduler is not None else 1, threads=None) as ex:
        items = [(label, configs[label], shape, condition, n_points, seed, tuple(metrics), score, cache)
                 for label, shape in runs]
        for i, fut in ex.map_unordered(_run_one, items, [f"sweep-{shape}" for _, shape in runs]):
            rows[i] = fut.result()
            bar.update(1)
    bar.close()
    return Table(rows, index="config", columns=[*metrics, "seconds"])
