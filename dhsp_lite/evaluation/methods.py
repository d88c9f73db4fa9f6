"""Every method of the comparison on one (shape, condition) case, scored: :func:`run_case`.

A *case* is one (shape, condition) pair. :func:`run_case` samples the input once, runs every
method on it and scores each result against the ground truth (``docs/EVALUATION.md``): geometry for
all, texture for the textured ones when the GT has a texture. The 3D prior (stage 0 of the
pipeline) is run once and both the 3D-only ablation and the hybrid branch from a copy of its
state, with the same stage seeds as :func:`dhsp_lite.pipeline.run_stages`, so they differ only in
the 2D step.

Methods (keys of the results):

- ``hull``: convex hull remeshed to the preset's ``init_faces`` (the paper's start of the 3D prior);
- ``start``: the preset's own start mesh (``Prior3DConfig.init``: the hull, or an alpha wrap);
- ``poisson``: screened Poisson, **tuned**: the best of :data:`~dhsp_lite.evaluation.peers.POISSON_SETTINGS`
  by F@1 % on this case (the winning setting is in ``setting``; every setting is also stored as
  ``poisson_k{k}_t{trim}``); its vertex colours are the Poisson texture peer;
- ``apss``, ``rimls``: marching cubes of APSS / RIMLS (normals with the winning Poisson k);
- ``3d_only``: the 3D prior + K cleanup passes without the 2D prior (the Point2Mesh stand-in);
- ``p2m_s``: ``3d_only`` + one HC-Laplacian pass; ``3d_taubin``: + Taubin (10 passes);
  ``3d_knn``: vertices moved to the mean of their 30 nearest input points;
- ``hybrid``: the 3D prior + K hybrid iterations, textured by the DIP texture stage;
- ``hybrid_vc``: the hybrid mesh coloured by the vertex-colour network (texture baseline).

A change of one setting of a method (an ablation, e.g. ``prior2d.max_move=off``) is not a method of
its own: it is the same methods run at a changed preset (``--set`` of the harness, records kept
under the preset name ``default[prior2d.max_move=off]``).

Each scored method becomes one record (a flat dict: the case, the method, its metrics, wall
times and the machine): the benchmark harness (``python -m benchmarks quality``) keeps them in a
JSON-lines file, the notebooks put them in tables. A method that fails is recorded with an
``error`` field (and one that does not apply, e.g. a texture of an untextured GT, with
``skipped``), so that one failure does not lose the other methods of the case.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime
import os
import platform
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
import trimesh

from dhsp_lite.config import Preset, set_seed, split_preset_name
from dhsp_lite.evaluation.conditions import get_condition, load_gt, make_input
from dhsp_lite.evaluation.metrics import geometry_metrics
from dhsp_lite.io import PointCloud
from dhsp_lite.pipeline import library_versions

#: Every method, in table order.
METHODS: tuple[str, ...] = (
    "hull", "start", "poisson", "apss", "rimls", "3d_only", "p2m_s", "3d_taubin", "3d_knn", "hybrid", "hybrid_knn",
    "hybrid_vc",
)
#: Methods whose texture is scored (hybrid: DIP texture; hybrid_vc: vertex-colour network; poisson: vertex colours).
TEXTURE_METHODS: tuple[str, ...] = ("hybrid", "hybrid_vc", "poisson")
#: Methods scored on geometry (hybrid_vc has the hybrid's geometry).
GEOMETRY_METHODS: tuple[str, ...] = tuple(m for m in METHODS if m != "hybrid_vc")
#: Human-readable names for the tables.
METHOD_LABELS: dict[str, str] = {
    "hull": "convex hull (the paper's start)",
    "start": "start mesh of the preset",
    "poisson": "screened Poisson, tuned",
    "apss": "MC-APSS",
    "rimls": "MC-RIMLS",
    "3d_only": "3D prior only",
    "p2m_s": "3D only + HC-Laplacian (P2M-S)",
    "3d_taubin": "3D only + Taubin",
    "3d_knn": "3D only + kNN mean",
    "hybrid": "hybrid (dhsp-lite)",
    "hybrid_knn": "hybrid + kNN mean",
    "hybrid_vc": "hybrid mesh + vertex-colour net",
}


@dataclass(frozen=True)
class ScoreConfig:
    """How results are scored.

    Attributes:
        n_samples: surface samples per mesh for CD / F-score / NC (docs/EVALUATION.md: 100,000).
        emd_samples: samples for the exact EMD (docs/EVALUATION.md: 2,000).
        render_size: render side for PSNR / SSIM / IoU (docs/EVALUATION.md: 256).
        n_views: render views (docs/EVALUATION.md: 16).
        niqe_size: render side for NIQE (None: the ``render_size`` renders; NaN below 192).
    """

    n_samples: int = 100_000
    emd_samples: int = 2000
    render_size: int = 256
    n_views: int = 16
    niqe_size: int | None = 384


def score_config_for(preset: Preset) -> ScoreConfig:
    """docs/EVALUATION.md's scoring for ``default`` / ``paper``; a light version for ``ci`` (no NIQE).

    Decided by the preset's base name, so that an ablation (``ci[prior2d.final_knn=none]``) is scored
    as the preset it is compared with (fewer samples read a lower F-score: at 20,000 samples their
    spacing on the unit sphere, 1.25 %, is above the 1 % threshold).
    """
    if split_preset_name(preset.name)[0] == "ci":
        return ScoreConfig(n_samples=20_000, emd_samples=500, render_size=96, n_views=4, niqe_size=None)
    return ScoreConfig()


def cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (``platform.processor()`` elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cpu_capability() -> str:
    """The vector instruction set torch's CPU kernels use here (``AVX2``, ``AVX512``, ...).

    Two machines that report the same :func:`cpu_model` can differ here (and then in the last
    bits of every sum, and in the bf16 speed by tens of times): records keep both.
    """
    try:
        return str(torch.backends.cpu.get_cpu_capability())
    except AttributeError:  # older torch
        return "unknown"


#: The keys of :func:`machine_info`.
MACHINE_FIELDS: tuple[str, ...] = (
    "platform", "processor", "cpu_model", "cpu_capability", "mkl_cbwr", "cpu_count", "torch_threads", "torch", "python",
    "libraries",
)


def stamp(command: str | None = None) -> dict:
    """When, how and where a record is made now: ``date`` (ISO, seconds), ``command`` when given,
    and :func:`machine_info` (:data:`MACHINE_FIELDS`)."""
    out: dict = {"date": datetime.datetime.now().isoformat(timespec="seconds")}
    if command is not None:
        out["command"] = command
    return {**out, **machine_info()}


def machine_info() -> dict:
    """Platform, CPU model and count, torch threads and library versions, stored with every result
    (:data:`MACHINE_FIELDS`)."""
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_model": cpu_model(),
        "cpu_capability": cpu_capability(),
        "mkl_cbwr": os.environ.get("MKL_CBWR"),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "libraries": library_versions(),
    }


def _scores(
    mesh: trimesh.Trimesh, gt: trimesh.Trimesh, score: ScoreConfig, geometry: bool, texture: bool, seed: int
) -> dict:
    out: dict = {}
    if geometry:
        out.update(geometry_metrics(mesh, gt, n_samples=score.n_samples, emd_samples=score.emd_samples, seed=seed))
    if texture:
        from dhsp_lite.evaluation.render import texture_metrics

        out.update(texture_metrics(mesh, gt, size=score.render_size, n_views=score.n_views, niqe_size=score.niqe_size))
    return out


def _pipeline_states(
    pc: PointCloud, preset: Preset, seed: int, branches: Iterable[str], progress: bool, texture: bool = True
):
    """Stage 0 once, then each wanted branch (``3d_only``, ``hybrid``) from a copy of its state."""
    from dhsp_lite.pipeline import RunSettings, State, prepare_input, run_stages

    textured = texture and pc.colors is not None
    hyb = RunSettings(preset=preset, device="cpu", seed=seed, prior2d=True, texture=textured)
    only = RunSettings(preset=preset, device="cpu", seed=seed, prior2d=False, texture=False)
    set_seed(seed)
    points, colors, norm = prepare_input(pc, preset.n_points, seed)
    state = run_stages(State(points=points, colors=colors), hyb, until=1, progress=progress)
    out = {"norm": norm, "prior3d_seconds": state.log[0]["seconds"]}
    for name, settings in (("3d_only", only), ("hybrid", hyb)):
        if name in branches:
            out[name] = run_stages(copy.deepcopy(state), settings, first=1, progress=progress)
    return out


def _stage_seconds(state, prefix: str) -> float:
    return float(sum(s["seconds"] for s in state.log if s["stage"].startswith(prefix)))


def run_case(
    shape: str,
    condition: str,
    preset: Preset,
    methods: Iterable[str] = METHODS,
    seed: int = 0,
    score: ScoreConfig | None = None,
    skip: set[tuple[str, str, str]] | frozenset = frozenset(),
    progress: bool = False,
    extra: dict | None = None,
    meshes: dict | None = None,
    poisson_settings: Sequence[tuple[int, float]] | None = None,
    texture: bool = True,
    on_record: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Run and score the methods of one case.

    Args:
        shape: a name from :func:`dhsp_lite.evaluation.conditions.available_shapes`.
        condition: a key of :data:`dhsp_lite.evaluation.conditions.CONDITIONS`.
        preset: stage sizes of the pipeline methods.
        methods: which of :data:`METHODS` to run.
        seed: seed of the input sampling and of every method.
        score: scoring sizes (None: :func:`score_config_for` the preset).
        skip: (shape, condition, method) triples not to run again.
        progress: progress bars of the pipeline stages.
        extra: fields added to every record (e.g. the command line).
        poisson_settings: (k, trim) pairs Poisson is tuned over (None: all of ``POISSON_SETTINGS``).
        meshes: if a dict, it receives ``method -> mesh`` (GT coordinates) and ``"input" -> cloud``.
        texture: run the hybrid's texture stage (and score its texture); False: geometry only.
        on_record: called with each record as soon as it is scored (e.g. to append it to a file).

    Returns:
        The new records: shape, condition, method, metrics, ``seconds`` (the method's wall time,
        the shared 3D-prior stage included for the pipeline methods) and run information.

    Raises:
        ValueError: unknown shape, condition or method.
    """
    methods = [m for m in methods if (shape, condition, m) not in skip]
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise ValueError(f"unknown method(s) {bad}: choose from {', '.join(METHODS)}")
    score = score or score_config_for(preset)
    cond = get_condition(condition)
    gt = load_gt(shape)
    pc = make_input(gt, cond, max_points=preset.n_points, seed=seed)
    base = {
        "shape": shape,
        "condition": condition,
        "preset": preset.name,
        "seed": seed,
        "n_points": len(pc),
        "noise": cond.noise,
        "color_noise": cond.color_noise,
        "scoring": dataclasses.asdict(score),
        **stamp(),
        **(extra or {}),
    }
    case = _Case(pc, gt, preset, seed, score, progress, texture, base, meshes if meshes is not None else {}, on_record)
    case.keep["input"], case.keep["gt"] = pc, gt
    if any(m in methods for m in ("poisson", "apss", "rimls")):
        _peers(case, methods, poisson_settings)
    if "start" in methods:
        case.safely("start", _start_mesh)
    if "hull" in methods:
        case.safely("hull", _hull_mesh)
    _pipeline_methods(case, methods)
    return case.records


# ----------------------------------------------------------------------------- the methods of a case


@dataclass
class _Case:
    """One case being run: its input, ground truth and settings, and the records scored so far."""

    pc: PointCloud
    gt: trimesh.Trimesh
    preset: Preset
    seed: int
    score: ScoreConfig
    progress: bool
    texture: bool
    base: dict
    keep: dict
    on_record: Callable[[dict], None] | None
    records: list[dict] = field(default_factory=list)
    best_k: int = 10  # normals' neighbours of the winning Poisson setting (APSS / RIMLS use it too)

    @property
    def gt_textured(self) -> bool:
        return self.gt.visual.kind == "texture"

    def scores(self, mesh: trimesh.Trimesh, geometry: bool = True, texture: bool = False) -> dict:
        return _scores(mesh, self.gt, self.score, geometry, texture, self.seed)

    def emit(self, method: str, seconds: float, metrics: dict, mesh: trimesh.Trimesh | None = None, **fields) -> None:
        """Record one scored method (and keep its mesh)."""
        if mesh is not None:
            self.keep[method] = mesh
        rec = {**self.base, "method": method, "seconds": float(seconds), **fields, **metrics}
        self.records.append(rec)
        if self.on_record is not None:
            self.on_record(rec)

    def safely(self, method: str, fn: Callable[..., None], *args) -> None:
        """``fn(self, *args)``; a failure is recorded as the method's ``error`` (the others still run)."""
        try:
            fn(self, *args)
        except Exception as exc:  # one failing method must not lose the others
            self.emit(method, float("nan"), {}, error=f"{type(exc).__name__}: {exc}",
                      trace=traceback.format_exc(limit=3).replace(f"{Path(__file__).resolve().parents[2]}/", ""))


def _peers(case: _Case, methods: Sequence[str], poisson_settings: Sequence[tuple[int, float]] | None) -> None:
    """Screened Poisson tuned on the case (every setting recorded), then APSS / RIMLS with its normals.

    Called when any of the three is wanted: the tuning also picks the normals' neighbours the others use.
    """
    from dhsp_lite.evaluation.peers import POISSON_SETTINGS, mc_apss, mc_rimls, screened_poisson

    trials = []
    for k, trim in poisson_settings or POISSON_SETTINGS:
        t0 = time.perf_counter()
        try:
            mesh = screened_poisson(case.pc, k_normals=k, trim_fraction=trim)
        except Exception:  # noqa: BLE001 - a failing setting just does not win
            continue
        secs = time.perf_counter() - t0
        geo = case.scores(mesh)
        trials.append((geo["f1"], k, trim, mesh, secs, geo))
    if trials:
        _, case.best_k, best_trim, mesh, secs, geo = max(trials, key=lambda t: t[0])
        if "poisson" in methods:
            all_f1 = {f"k{k}_t{t}": g["f1"] for _, k, t, _, _, g in trials}
            for _, k, t, _, s, g in trials:
                case.emit(f"poisson_k{k}_t{t}", s, g, setting=f"k={k}, trim={t}", faces=None)
            tex = case.scores(mesh, geometry=False, texture=case.gt_textured and case.pc.colors is not None)
            case.emit("poisson", secs, {**geo, **tex}, mesh, setting=f"k={case.best_k}, trim={best_trim}",
                      tuning_seconds=float(sum(t[4] for t in trials)), settings_f1=all_f1, faces=len(mesh.faces))
    for name, fit in (("apss", mc_apss), ("rimls", mc_rimls)):
        if name in methods:
            case.safely(name, _implicit_peer, name, fit)


def _implicit_peer(case: _Case, name: str, fit: Callable) -> None:
    t0 = time.perf_counter()
    mesh = fit(case.pc, k_normals=case.best_k)
    secs = time.perf_counter() - t0
    case.emit(name, secs, case.scores(mesh), mesh, faces=len(mesh.faces), setting=f"k={case.best_k}")


def _start_mesh(case: _Case) -> None:
    from dhsp_lite.normalize import Normalization
    from dhsp_lite.prior3d.remesh import initial_mesh

    t0 = time.perf_counter()
    norm = Normalization.fit(case.pc.points)
    cfg = case.preset.prior3d
    v, f = initial_mesh(norm.apply(case.pc.points), cfg.init_faces, cfg.init, wrap_spacing=cfg.wrap_spacing,
                        smooth=cfg.start_smooth, project=cfg.start_project)
    mesh = trimesh.Trimesh(norm.invert(v), f, process=False)
    case.emit("start", time.perf_counter() - t0, case.scores(mesh), mesh, faces=len(f), init=cfg.init)


def _hull_mesh(case: _Case) -> None:
    from dhsp_lite.normalize import Normalization
    from dhsp_lite.prior3d.remesh import convex_hull_mesh

    t0 = time.perf_counter()
    norm = Normalization.fit(case.pc.points)
    v, f = convex_hull_mesh(norm.apply(case.pc.points), case.preset.prior3d.init_faces)
    mesh = trimesh.Trimesh(norm.invert(v), f, process=False)
    case.emit("hull", time.perf_counter() - t0, case.scores(mesh), mesh, faces=len(f))


def _knn_pass(case: _Case, mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The final pass of 3d_knn and hybrid_knn: every vertex to the mean of its 30 nearest points."""
    from dhsp_lite.evaluation.smoothing import knn_mean

    return knn_mean(mesh, case.pc.points, min(30, len(case.pc)))


def _pipeline_methods(case: _Case, methods: Sequence[str]) -> None:
    """The 3D prior once, then the 3D-only branch (and its smoothed variants) and the hybrid branches."""
    want_3d = any(m in methods for m in ("3d_only", "p2m_s", "3d_taubin", "3d_knn"))
    want_h = any(m in methods for m in ("hybrid", "hybrid_knn", "hybrid_vc"))
    if not (want_3d or want_h):
        return
    wanted = [name for name, want in (("3d_only", want_3d), ("hybrid", want_h)) if want]
    branches = _pipeline_states(case.pc, case.preset, case.seed, wanted, case.progress, case.texture)
    if want_3d:
        _three_d_methods(case, methods, branches)
    if want_h:
        _hybrid_methods(case, methods, branches)


def _three_d_methods(case: _Case, methods: Sequence[str], branches: dict) -> None:
    from dhsp_lite.evaluation.smoothing import hc_laplacian, taubin
    from dhsp_lite.pipeline import result_mesh

    t_prior = branches["prior3d_seconds"]
    state = branches["3d_only"]
    mesh3d = result_mesh(state, branches["norm"])
    t3d = t_prior + _stage_seconds(state, "hybrid")
    smoothers = {
        "3d_only": lambda m: m,
        "p2m_s": lambda m: hc_laplacian(m, 1),
        "3d_taubin": lambda m: taubin(m, 10),
        "3d_knn": lambda m: _knn_pass(case, m),
    }

    def smoothed(case: _Case, name: str, smooth: Callable) -> None:
        t0 = time.perf_counter()
        mesh = smooth(mesh3d)
        secs = t3d + time.perf_counter() - t0
        case.emit(name, secs, case.scores(mesh), mesh, faces=len(mesh.faces), prior3d_seconds=t_prior)

    for name, smooth in smoothers.items():
        if name in methods:
            case.safely(name, smoothed, name, smooth)


def _hybrid_methods(case: _Case, methods: Sequence[str], branches: dict) -> None:
    from dhsp_lite.pipeline import result_mesh

    t_prior, norm = branches["prior3d_seconds"], branches["norm"]
    state = branches["hybrid"]
    th = t_prior + _stage_seconds(state, "hybrid")
    t_tex = _stage_seconds(state, "texture")

    def hybrid(case: _Case) -> None:
        mesh = result_mesh(state, norm)
        tex = case.gt_textured and state.texture is not None
        case.emit("hybrid", th, case.scores(mesh, texture=tex), mesh, faces=len(state.faces),
                  prior3d_seconds=t_prior, texture_seconds=t_tex,
                  seconds_2d=float(sum(s.get("seconds_2d", 0.0) for s in state.log)))

    def hybrid_knn(case: _Case) -> None:  # the same final pass as 3d_knn, on the hybrid's mesh
        t0 = time.perf_counter()
        mesh = _knn_pass(case, result_mesh(state, norm))
        case.emit("hybrid_knn", th + time.perf_counter() - t0, case.scores(mesh), mesh, faces=len(state.faces),
                  prior3d_seconds=t_prior)

    def vertex_colors(case: _Case) -> None:
        from dhsp_lite.texture.vertex_color import fit_vertex_colors, vertex_colored_mesh

        t0 = time.perf_counter()
        colors = fit_vertex_colors(
            state.vertices, state.faces, state.points, state.colors,
            steps=case.preset.texture.dip.steps, seed=case.seed, device="cpu", progress=case.progress,
        )
        secs = time.perf_counter() - t0
        mesh = vertex_colored_mesh(norm.invert(state.vertices), state.faces, colors)
        case.emit("hybrid_vc", secs, case.scores(mesh, geometry=False, texture=True), mesh, faces=len(state.faces),
                  texture_seconds=secs)

    if "hybrid" in methods:
        case.safely("hybrid", hybrid)
    if "hybrid_knn" in methods:
        case.safely("hybrid_knn", hybrid_knn)
    if "hybrid_vc" in methods and not (state.colors is not None and case.gt_textured):
        case.emit("hybrid_vc", float("nan"), {}, skipped="no colours in the input or no texture in the GT")
    elif "hybrid_vc" in methods:
        case.safely("hybrid_vc", vertex_colors)
