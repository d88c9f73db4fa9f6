"""The whole job, scan -> textured mesh, as a list of checkpointed stages.

``reconstruct`` reads and checks the input, normalises it into a unit box,
runs the stages (3D prior, the 3D <-> 2D iterations, texture) and writes the
result in the input's coordinates. After every stage its state is saved to
``OUTDIR/checkpoints/`` (atomically), so an interrupted run continues with
``resume=True`` and, on the CPU with the same seed, produces the same files
as an uninterrupted one: each stage is seeded from (seed, stage index) and
reads only the saved state of the stage before it.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import torch
import trimesh
from tqdm.auto import tqdm

from dhsp_lite.config import Preset, pick_device, set_seed
from dhsp_lite.io import InputError, PointCloud, atomic_path, read_mesh, read_point_cloud, write_bytes_atomic
from dhsp_lite.normalize import Normalization

CHECKPOINT_DIR = "checkpoints"


@dataclass
class RunSettings:
    """What one run does.

    Attributes:
        preset: stage sizes.
        device: ``"auto"``, ``"cpu"`` or ``"cuda"``.
        seed: random seed of the whole run.
        prior2d: run the 2D prior between 3D passes (False = the 3D-only ablation).
        texture: fit a texture (skipped anyway when the input has no colors).
        drop_invalid: drop NaN/Inf input rows instead of failing.
    """

    preset: Preset
    device: str = "auto"
    seed: int = 0
    prior2d: bool = True
    texture: bool = True
    drop_invalid: bool = False


@dataclass
class State:
    """What the stages pass on (everything in the normalised frame).

    Attributes:
        points: float array (N, 3), the input points used.
        colors: float array (N, 3) in [0, 1], or None.
        vertices: float array (V, 3) of the current mesh, or None before the 3D prior.
        faces: int array (F, 3), or None.
        atlas_vmapping: int array (Va,), atlas vertex -> mesh vertex (texture stage).
        atlas_faces: int array (F, 3) (texture stage).
        atlas_uv: float array (Va, 2) (texture stage).
        texture: float array (H, W, 3) in [0, 1] (texture stage).
        net: with ``prior2d.warm_cleanup``, the 3D network the next cleanup continues, as the arrays of
            :meth:`dhsp_lite.prior3d.fit.MeshPriorModel.export` (None otherwise).
        log: per-stage records (losses, seconds, metrics).
    """

    points: np.ndarray
    colors: np.ndarray | None
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    atlas_vmapping: np.ndarray | None = None
    atlas_faces: np.ndarray | None = None
    atlas_uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    net: dict[str, np.ndarray] | None = None
    log: list[dict] = field(default_factory=list)

    _ARRAYS = ("points", "colors", "vertices", "faces", "atlas_vmapping", "atlas_faces", "atlas_uv", "texture")
    _NET = "net."

    def save(self, path: Path) -> None:
        """Write the state to ``path`` (.npz) atomically."""
        arrays = {k: getattr(self, k) for k in self._ARRAYS if getattr(self, k) is not None}
        arrays.update({self._NET + k: v for k, v in (self.net or {}).items()})
        arrays["log"] = np.array(json.dumps(self.log))
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)

    @classmethod
    def load(cls, path: Path) -> State:
        """Read a state written by :meth:`save`."""
        with np.load(path) as data:
            kwargs = {k: (data[k] if k in data else None) for k in cls._ARRAYS}
            net = {k[len(cls._NET):]: data[k] for k in data.files if k.startswith(cls._NET)}
            log = json.loads(str(data["log"]))
        return cls(**kwargs, net=net or None, log=log)


Stage = tuple[str, Callable[[State, int], dict]]


def stage_seed(seed: int, index: int) -> int:
    """The seed of stage ``index`` of a run seeded ``seed`` (stage 0 is the 3D prior, 1..K the iterations).

    The one seed rule of the project: :func:`run_stages`, :func:`run_hybrid`, the benchmarks and
    the notebooks all seed a stage with it, so their numbers agree.
    """
    return seed * 1000 + index


def run_hybrid(
    vertices: np.ndarray,
    faces: np.ndarray,
    points: np.ndarray,
    preset: Preset,
    seed: int = 0,
    prior2d: bool = True,
    device: str = "auto",
    progress: bool = True,
    callback: Callable[[int, object], None] | None = None,
    net: dict[str, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """The 3D <-> 2D iterations of the pipeline on a start mesh (stages 1..K), seeded as the CLI seeds them.

    ``preset.prior2d.iterations`` calls of :func:`dhsp_lite.prior2d.hybrid.hybrid_iteration`, iteration ``k``
    seeded with :func:`stage_seed` ``(seed, k)`` (and :func:`dhsp_lite.config.set_seed` of it), exactly
    as :func:`run_stages` does after the 3D prior: from the same stage-0 mesh and seed this returns
    the mesh ``dhsp-lite reconstruct`` would.

    Args:
        vertices: (V, 3) start mesh, normalised frame (e.g. the 3D prior's result).
        faces: (F, 3) faces of a closed manifold mesh.
        points: (N, 3) input points, normalised frame.
        preset: the run's preset.
        seed: the run's seed.
        prior2d: run the 2D step (False: the 3D-only ablation, same cleanup budget).
        device: torch device.
        progress: progress bars.
        callback: called as ``callback(k, output)`` after iteration ``k`` (1-based) with its
            :class:`~dhsp_lite.prior2d.hybrid.HybridOutput` (``output.after_2d`` is the mesh after the 2D step).
        net: with ``preset.prior2d.warm_cleanup``, the start mesh's 3D network as
            ``result.model.export()`` of :func:`~dhsp_lite.prior3d.fit.fit_prior3d` (what the pipeline
            passes on; None: the first cleanup starts a new network).

    Returns:
        The final (vertices (V', 3), faces (F', 3)) and one record per iteration (the last one with
        ``denoise``: the heavy-noise pass of ``preset.prior2d.denoise_gauge``, run after it as the pipeline does).
    """
    from dhsp_lite.prior2d.hybrid import hybrid_iteration

    dev = pick_device(device)
    v, f = np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)
    records = []
    last = preset.prior2d.iterations
    for k in range(1, last + 1):
        s = stage_seed(seed, k)
        set_seed(s)
        out = hybrid_iteration(v, f, points, preset, prior2d=prior2d, device=dev, seed=s, progress=progress,
                               warm=_warm_model(net, preset, dev))
        v, f = out.vertices, out.faces
        net = _exported(out.model, preset)
        record = {"iteration": k, **out.record}
        if k == last:
            v, record["denoise"] = _final_denoise(v, f, points, preset)
        records.append(record)
        if callback is not None:
            callback(k, out)
    return v, f, records


def _warm_model(net: dict[str, np.ndarray] | None, preset: Preset, device: torch.device):
    """The network a warm cleanup continues, rebuilt from its exported arrays (None: a new one)."""
    if net is None or not preset.prior2d.warm_cleanup:
        return None
    from dhsp_lite.prior3d.fit import MeshPriorModel

    return MeshPriorModel.restore(net, preset.prior3d, device=device)


def _exported(model, preset: Preset) -> dict[str, np.ndarray] | None:
    """``model.export()`` where a later cleanup continues it (``prior2d.warm_cleanup``), else None."""
    return model.export() if preset.prior2d.warm_cleanup and model is not None else None


def prepare_input(pc: PointCloud, n_points: int, seed: int) -> tuple[np.ndarray, np.ndarray | None, Normalization]:
    """Subsample to at most ``n_points`` and normalise into the unit box.

    Args:
        pc: the checked input cloud.
        n_points: the most points the preset uses.
        seed: seed of the subsampling.

    Returns:
        points (M, 3) in the unit frame, colors (M, 3) or None, and the normalisation.
    """
    norm = Normalization.fit(pc.points)
    if len(pc) > n_points:
        warnings.warn(
            f"{len(pc)} input points, the preset uses {n_points}: subsampling uniformly", stacklevel=2
        )
        idx = np.sort(np.random.default_rng(seed).choice(len(pc), n_points, replace=False))
        pc = pc.subset(idx)
    return norm.apply(pc.points), pc.colors, norm


def stage_prior3d(state: State, seed: int, settings: RunSettings, progress: bool = True) -> dict:
    """Stage 0: the 3D self-prior fitted to ``state.points`` (sets ``state.vertices`` / ``faces``)."""
    from dhsp_lite.prior3d.fit import fit_prior3d

    result = fit_prior3d(state.points, settings.preset.prior3d, device=pick_device(settings.device), seed=seed,
                         progress=progress)
    state.vertices, state.faces = result.vertices, result.faces
    state.net = _exported(result.model, settings.preset)
    return {"losses": [h["loss"] for h in result.history], "faces": int(len(result.faces))}


def stage_hybrid(state: State, seed: int, settings: RunSettings, k: int, progress: bool = True) -> dict:
    """Stage k (1..K): one 3D <-> 2D iteration (2D step unless ``settings.prior2d`` is off, then the cleanup).

    After the last one, the heavy-noise pass of ``prior2d.denoise_gauge`` (off in the paper).
    """
    from dhsp_lite.prior2d.hybrid import hybrid_iteration

    dev = pick_device(settings.device)
    out = hybrid_iteration(state.vertices, state.faces, state.points, settings.preset, prior2d=settings.prior2d,
                           device=dev, seed=seed, progress=progress, warm=_warm_model(state.net, settings.preset, dev))
    state.vertices, state.faces = out.vertices, out.faces
    last = k == settings.preset.prior2d.iterations
    state.net = None if last else _exported(out.model, settings.preset)  # nothing continues the last one
    record = {"iteration": k, **out.record}
    if last:
        state.vertices, record["denoise"] = _final_denoise(state.vertices, state.faces, state.points, settings.preset)
    return record


def _final_denoise(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, preset: Preset) -> tuple[np.ndarray, dict]:
    """The final pass after the last iteration (:func:`dhsp_lite.denoise.final_denoise`: the heavy-noise
    ball mean, else the optional kNN means of ``prior2d.final_knn`` and ``prior2d.wide_knn`` and the
    quadric projection of ``prior2d.final_quadric``), both branches."""
    from dhsp_lite.denoise import final_denoise

    cfg = preset.prior2d
    return final_denoise(vertices, points, cfg.denoise_gauge, cfg.denoise_radius, knn=cfg.final_knn, wide_knn=cfg.wide_knn,
                         faces=faces, quadric=cfg.final_quadric, heavy_knn=cfg.heavy_knn)


def stage_texture(state: State, seed: int, settings: RunSettings, progress: bool = True) -> dict:
    """The last stage: the final mesh refined for the texture (``texture.subdivide``: it becomes the run's
    mesh), its atlas, and the texture fitted to the points' colours."""
    from dhsp_lite.texture.fit import fit_texture
    from dhsp_lite.texture.refine import painted_mesh_and_atlas

    cfg = settings.preset.texture
    state.vertices, state.faces, atlas, refined = painted_mesh_and_atlas(state.vertices, state.faces, state.points, cfg)
    image, info = fit_texture(state.vertices, state.faces, atlas, state.points, state.colors, cfg, seed=seed,
                              device=pick_device(settings.device), progress=progress)
    state.atlas_vmapping, state.atlas_faces, state.atlas_uv = atlas.vmapping, atlas.faces, atlas.uv
    state.texture = image
    record = {"losses": info["history"], "resolution": cfg.resolution, "side": int(image.shape[0]), "start": info["start"],
              "best_step": info["best_step"], "bake_bandwidth": info["bandwidth"], "faces": int(len(state.faces)),
              "refined": refined, "color_gauge": info["color_gauge"], "plain_skipped": info["plain_skipped"]}
    if info["validation"]:  # the auto start: each fit's held-out colour error
        record["held_out_error"] = info["validation"]
    return record


def build_stages(settings: RunSettings, progress: bool = True) -> list[Stage]:
    """The stage list of a run: ``prior3d``, ``hybrid1..K``, ``texture``.

    Each stage is a function ``(state, seed) -> record`` (:func:`stage_prior3d`,
    :func:`stage_hybrid`, :func:`stage_texture` bound to the settings) that updates ``state`` in
    place and returns what goes into the report.
    """
    stages: list[Stage] = [("prior3d", partial(stage_prior3d, settings=settings, progress=progress))]
    stages += [(f"hybrid{k}", partial(stage_hybrid, settings=settings, k=k, progress=progress))
               for k in range(1, settings.preset.prior2d.iterations + 1)]
    if settings.texture:
        stages.append(("texture", partial(stage_texture, settings=settings, progress=progress)))
    return stages


#: The libraries a result depends on numerically (results differ across their versions).
NUMERIC_LIBRARIES: tuple[str, ...] = ("numpy", "scipy", "trimesh", "pymeshlab", "point-cloud-utils", "xatlas", "embreex")


def library_versions() -> dict[str, str]:
    """Installed versions of :data:`NUMERIC_LIBRARIES` (``"missing"`` for one not installed)."""
    from importlib import metadata

    out = {}
    for name in NUMERIC_LIBRARIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "missing"
    return out


def _versions() -> dict:
    from dhsp_lite import __version__

    return {
        "dhsp_lite": __version__,
        "python": platform.python_version(),
        "torch": torch.__version__,
        **library_versions(),
        "machine": f"{platform.machine()}, {torch.get_num_threads()} torch threads",
    }


def result_mesh(state: State, norm: Normalization) -> trimesh.Trimesh:
    """The state's mesh in input coordinates, textured when the texture stage ran."""
    from dhsp_lite.export import textured_mesh

    vertices = norm.invert(state.vertices)
    if state.texture is not None:
        return textured_mesh(
            vertices, state.faces, state.atlas_vmapping, state.atlas_faces, state.atlas_uv, state.texture
        )
    return trimesh.Trimesh(vertices, state.faces, process=False)


def run_stages(
    state: State,
    settings: RunSettings,
    ckpt_dir: Path | None = None,
    first: int = 0,
    progress: bool = True,
    until: int | None = None,
) -> State:
    """Run the stages of ``settings`` on ``state`` from stage ``first`` on.

    Args:
        state: input points (and, when ``first > 0``, the state after stage ``first - 1``).
        settings: preset, device, seed and switches.
        ckpt_dir: where to save each finished stage (None: keep nothing).
        first: index of the first stage to run.
        progress: show progress bars.
        until: index of the first stage not to run (None: run to the end).

    Returns:
        The final state (the same object, updated).
    """
    stages = build_stages(settings, progress=progress)
    stop = len(stages) if until is None else min(until, len(stages))
    overall = tqdm(total=stop, initial=first, desc="dhsp-lite", disable=not progress, unit="stage")
    for index in range(first, stop):
        name, run = stages[index]
        overall.set_postfix_str(name)
        seed = stage_seed(settings.seed, index)
        set_seed(seed)
        t0 = time.perf_counter()
        record = run(state, seed)
        state.log.append({"stage": name, "seconds": time.perf_counter() - t0, **record})
        if ckpt_dir is not None:
            state.save(ckpt_dir / f"{index:02d}_{name}.npz")
        overall.update(1)
    overall.close()
    return state


def start_state(pc: PointCloud, settings: RunSettings) -> tuple[RunSettings, State, Normalization]:
    """What a run starts from: its settings for this input, the first state and the normalisation.

    Args:
        pc: the checked input cloud.
        settings: preset, device, seed and switches.

    Returns:
        The settings (texture switched off for a cloud without colours), the state before stage 0
        (points (M, 3) and colours (M, 3) or None, normalised and subsampled as the preset says) and
        the normalisation back to input coordinates.
    """
    if settings.texture and not pc.has_colors:
        settings = dataclasses.replace(settings, texture=False)
    set_seed(settings.seed)
    points, colors, norm = prepare_input(pc, settings.preset.n_points, settings.seed)
    return settings, State(points=points, colors=colors), norm


def reconstruct_points(pc: PointCloud, settings: RunSettings, progress: bool = True) -> tuple[trimesh.Trimesh, State]:
    """Run the whole pipeline in memory (no files): checked cloud -> mesh in input coordinates.

    Args:
        pc: the input cloud (checked with :func:`dhsp_lite.io.validate_point_cloud`).
        settings: preset, device, seed and switches.
        progress: show progress bars.

    Returns:
        The mesh (textured when the texture stage ran) and the final state.
    """
    settings, state, norm = start_state(pc, settings)
    state = run_stages(state, settings, progress=progress)
    return result_mesh(state, norm), state


def reconstruct(
    input_path: str | Path,
    out_dir: str | Path,
    settings: RunSettings,
    gt_path: str | Path | None = None,
    resume: bool = False,
    progress: bool = True,
) -> dict:
    """Run the whole pipeline on one point cloud file.

    Args:
        input_path: colored point cloud (.ply, .xyz, .txt, .npz).
        out_dir: where ``mesh.obj`` (+ .mtl, .png), ``mesh.glb``, ``report.json``
            and ``checkpoints/`` go.
        settings: preset, device, seed and switches.
        gt_path: optional ground-truth mesh; the report then has its metrics.
        resume: continue from the last finished stage in ``out_dir/checkpoints``.
        progress: show progress bars.

    Returns:
        The report (also written to ``out_dir/report.json``).

    Raises:
        InputError: bad input (nothing is written then), or a resume whose
            checkpoints were made with other input or settings.
    """
    from dhsp_lite.io import check_output_dir  # the output folder is checked before any work
    check_output_dir(out_dir, resume)
    t_start = time.perf_counter()
    pc = read_point_cloud(input_path, drop_invalid=settings.drop_invalid)
    gt = read_mesh(gt_path) if gt_path is not None else None
    settings, state, norm = start_state(pc, settings)
    out_dir = Path(out_dir)
    ckpt_dir = out_dir / CHECKPOINT_DIR
    fingerprint = {
        "input": str(Path(input_path).resolve()),
        "n_input_points": len(pc),
        "settings": {**dataclasses.asdict(settings), "preset": dataclasses.asdict(settings.preset)},
    }
    first = 0
    if resume:
        names = [name for name, _ in build_stages(settings, progress=False)]
        first, state = _resume(ckpt_dir, names, fingerprint, state)
    else:
        ckpt_dir.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(ckpt_dir / "run.json", json.dumps(fingerprint, indent=1, default=str).encode())
    state = run_stages(state, settings, ckpt_dir=ckpt_dir, first=first, progress=progress)

    mesh = result_mesh(state, norm)
    from dhsp_lite.export import export_mesh

    files = export_mesh(mesh, out_dir, "mesh")
    report = {
        **fingerprint,
        "versions": _versions(),
        "stages": state.log,
        "outputs": {k: str(v) for k, v in files.items()},
        "seconds_total": time.perf_counter() - t_start,
        "resumed_from_stage": first if resume else None,
    }
    if gt is not None:
        from dhsp_lite.evaluation.metrics import geometry_metrics

        report["metrics"] = geometry_metrics(mesh, gt)
        if mesh.visual.kind == "texture" and gt.visual.kind == "texture":
            from dhsp_lite.evaluation.render import color_error, texture_metrics
            from dhsp_lite.texture.vertex_color import nearest_point_colors, vertex_colored_mesh

            report["texture_metrics"] = {**texture_metrics(mesh, gt), "color_error": color_error(mesh, gt)["mae"]}
            # The baseline a texture must beat on the same mesh: each vertex the colour of its nearest point.
            baseline = vertex_colored_mesh(
                norm.invert(state.vertices),
                state.faces,
                nearest_point_colors(state.vertices, state.points, state.colors),
            )
            report["texture_baseline"] = {
                "method": "nearest-point vertex colours, same mesh",
                **texture_metrics(baseline, gt),
                "color_error": color_error(baseline, gt)["mae"],
            }
    write_bytes_atomic(out_dir / "report.json", json.dumps(report, indent=1, default=json_default).encode())
    return report


def json_default(value):
    """``json.dumps`` fallback for NumPy scalars and arrays (anything else becomes a string)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def _resume(ckpt_dir: Path, names: list[str], fingerprint: dict, fresh: State) -> tuple[int, State]:
    """Find the last finished stage; return (index of the next stage, its input state)."""
    run_file = ckpt_dir / "run.json"
    if not run_file.exists():
        warnings.warn(f"{ckpt_dir}: nothing to resume, starting from the beginning", stacklevel=3)
        ckpt_dir.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(run_file, json.dumps(fingerprint, indent=1, default=str).encode())
        return 0, fresh
    saved = json.loads(run_file.read_text())
    current = json.loads(json.dumps(fingerprint, default=str))
    if saved != current:
        raise InputError(
            f"{ckpt_dir}: checkpoints were made with other input or settings; "
            "run without --resume (or into another folder)"
        )
    last = -1
    for index, name in enumerate(names):
        if (ckpt_dir / f"{index:02d}_{name}.npz").exists():
            last = index
        else:
            break
    if last < 0:
        return 0, fresh
    return last + 1, State.load(ckpt_dir / f"{last:02d}_{names[last]}.npz")
