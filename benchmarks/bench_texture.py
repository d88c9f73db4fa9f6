"""Texture quality: dhsp-lite's texture vs the points' own colours on the same mesh, and vs Poisson.

Colourings, per (preset, geometry, condition, shape):

* ``texture``: the preset's texture stage (``TextureConfig``: the baked start with a DIP
  correction at ``ci``, the ``auto`` start at ``default``: that, or the plain DIP when it predicts
  held-out points better), on the mesh's own xatlas atlas (``make_atlas``);
* ``plain DIP``: the same settings with ``start="plain"`` (the paper's DIP from noise): the ablation;
* ``bake only``: the same settings with ``start="baked"`` and ``steps=0``: the bake without the DIP;
* ``nearest-point vertex colours``: every vertex of the same mesh takes the colour of its nearest
  input point, interpolated over the faces (``nearest_point_colors``): the baseline;
* ``Poisson vertex colours``: screened Poisson (``peers.screened_poisson``, depth 8, k = 10 normals)
  on its own geometry, with its colours at its vertices (scored on its own mesh);
* ``GT colours (ceiling)``: no input colour at all: every texel of the same mesh's atlas (the
  preset's resolution, padding and gutter) takes the ground truth's colour at the nearest of
  :data:`CEILING_SAMPLES` samples of the ground-truth surface: about the best any colouring of
  that mesh can score at that resolution, so on ``own`` geometry it tells how much of a gap to
  Poisson is the mesh's and how much the colouring's.

Geometry ``gt``: the texture and the baseline paint the ground-truth mesh (seam vertices merged,
decimated to the preset's final face count when it has over 1.5x that), so the colour alone is
compared. Geometry ``own``: they paint the pipeline's own mesh (``prior3d`` and the 3D <-> 2D
iterations of the preset, then the texture as the pipeline's texture stage does it: on ``default``
the mesh refined first, ``texture.subdivide``, which every colouring but Poisson's then paints, and
whose F-scores the rows record as ``mesh_f1`` / ``mesh_f05``).

Scores: ``dhsp_lite.evaluation.render.texture_metrics`` (16 unlit albedo renders at 256² from the same cameras
for the result and the ground truth: PSNR and SSIM on the pixels both cover, silhouette IoU) and
``dhsp_lite.evaluation.render.color_error`` (50k samples on the result, each compared with the ground truth's
colour at its closest surface point: mean absolute channel error, colours in [0, 1]).

Conditions (``dhsp_lite.evaluation.conditions``): ``pts5k`` (5k clean points), ``clean`` (25k) and
``color10`` (25k, Gaussian colour noise sigma 0.1). Shapes: the data_gen shapes and the shared
meshes (``$DHSP_DATA``, default ``../shared/data`` next to the repository); a missing mesh or one
without colours is skipped.

Usage::

    python -m benchmarks.bench_texture --threads 1                     # default preset, GT geometry
    python -m benchmarks.bench_texture --threads 1 --preset ci --geometry gt own
    python -m benchmarks.bench_texture --quick --out -                 # ci-sized smoke run, prints only
    python -m benchmarks.bench_texture --geometry own --conditions clean --mesh-dir ~/.cache/dhsp-lite/meshes
        # own geometry from the quality grid's kept hybrid meshes (--keep-meshes): no refit; a case
        # without one is fitted and its mesh written there, so that the next run paints the same mesh

Every result is one JSON line in ``docs/results/texture_colourings.jsonl`` (date, command, load
average, CPU model, library versions), written as soon as it is measured; a rerun skips what is
already there for the same settings, so the grid can be built over several sessions.
``docs/TEXTURE_RESULTS.md`` is rebuilt from all rows each time (hand notes below the marker kept).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np
import pymeshlab
import torch
import trimesh
from tqdm.auto import tqdm

from benchmarks.records import append_record, current_command, read_records, shown_command, stamp
from data_gen import SHAPES
from dhsp_lite.config import Preset, load_preset, preset_from_name, split_preset_name, with_changes
from dhsp_lite.evaluation.conditions import DATA_MESHES, get_condition, make_input, same_points
from dhsp_lite.evaluation.conditions import load_gt as cases_load_gt
from dhsp_lite.evaluation.metrics import geometry_metrics
from dhsp_lite.evaluation.peers import screened_poisson
from dhsp_lite.evaluation.render import color_error, sample_surface_points, surface_colors, texture_metrics
from dhsp_lite.evaluation.tables import write_keeping_notes
from dhsp_lite.export import textured_mesh
from dhsp_lite.io import PointCloud
from dhsp_lite.pipeline import prepare_input
from dhsp_lite.prior2d.atlas import make_atlas
from dhsp_lite.prior3d.remesh import decimate, decimate_any
from dhsp_lite.shared_data import data_dir
from dhsp_lite.texture.bake import bake_side, bake_texture, texel_density
from dhsp_lite.texture.fit import fill_gutter, fit_texture
from dhsp_lite.texture.refine import painted_mesh_and_atlas
from dhsp_lite.texture.vertex_color import nearest_point_colors, vertex_colored_mesh

ROWS = Path("docs/results/texture_colourings.jsonl")
#: Shared meshes scored beside the data_gen shapes (ut_fandisk has no colours: skipped).
SHARED_MESHES = ("kc_spot", "kc_bob", "o3d_sword", "ut_fandisk")
CONDITIONS = ("pts5k", "pts10k", "pts20k", "clean", "color3", "color5", "color10")
#: What a run scores when ``--conditions`` is not given (``color3`` / ``color5``: on request).
DEFAULT_CONDITIONS = ("pts5k", "clean", "color10")
TEXTURE, PLAIN, BAKE = "texture", "plain DIP", "bake only"
NEAREST, POISSON = "nearest-point vertex colours", "Poisson vertex colours"
CEILING = "GT colours (ceiling)"
METHODS = (TEXTURE, PLAIN, BAKE, NEAREST, POISSON, CEILING)
#: Ground-truth surface samples the ceiling colouring takes its texel colours from.
CEILING_SAMPLES = 1_000_000
TEXTURES = (TEXTURE, PLAIN, BAKE)
POISSON_SETTINGS = {"depth": 8, "k_normals": 10}


def load_gt(name: str) -> trimesh.Trimesh | None:
    """A data_gen shape or a shared mesh (None when its file is missing)."""
    if name in DATA_MESHES and not (data_dir() / DATA_MESHES[name]).exists():
        return None
    return cases_load_gt(name)


def paint_mesh(gt: trimesh.Trimesh, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """The GT geometry with seam vertices merged, decimated to ``max_faces`` if it has over 1.5x that.

    Returns:
        vertices (V, 3) and faces (F, 3), C-contiguous.
    """
    mesh = trimesh.Trimesh(np.asarray(gt.vertices), np.asarray(gt.faces), process=False)
    mesh.merge_vertices()
    mesh.remove_unreferenced_vertices()
    v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    if len(f) > 1.5 * max_faces:
        try:
            v, f = decimate(v, f, max_faces)
        except (RuntimeError, ValueError, pymeshlab.PyMeshLabException):  # open or non-manifold GT: plain quadric
            v, f = decimate_any(v, f, max_faces)
    return np.ascontiguousarray(v, dtype=np.float64), np.ascontiguousarray(f, dtype=np.int64)


def own_mesh(cloud: PointCloud, preset: Preset, seed: int) -> tuple[np.ndarray, ...]:
    """The pipeline's mesh of ``cloud`` (3D prior and 3D <-> 2D iterations, no texture).

    Returns:
        vertices (V, 3) and faces (F, 3) in the normalised frame, the points used (N, 3) in that
        frame, their colours (N, 3), and the normalisation (``invert`` maps back to the input's
        coordinates).
    """
    from dhsp_lite.pipeline import RunSettings, State, run_stages

    settings = RunSettings(preset=preset, device="cpu", seed=seed, texture=False)
    points, colors, norm = prepare_input(cloud, preset.n_points, seed)
    state = run_stages(State(points=points, colors=colors), settings, progress=False)
    return np.ascontiguousarray(state.vertices), np.ascontiguousarray(state.faces), points, colors, norm


def ceiling_mesh(gt: trimesh.Trimesh, v: np.ndarray, f: np.ndarray, invert, cfg, atlas=None,
                 n_points: int | None = None) -> trimesh.Trimesh:
    """The mesh (``v`` (V, 3), ``f`` (F, 3) in the fitted frame; ``invert`` maps to the GT's) textured
    with the ground truth's own colours: each chart texel the colour of the nearest of
    :data:`CEILING_SAMPLES` GT surface samples (``bake_texture`` with one neighbour), every pixel
    outside the charts filled from its nearest chart texel as the texture stage fills a bake
    (``cfg``: resolution, padding; ``atlas``: the mesh's atlas, made here when None; with ``cfg.bake_texels``
    and ``n_points`` the image has the side the texture stage's bake of that many points would have)."""
    samples, face_index, bary = sample_surface_points(gt, CEILING_SAMPLES, seed=1)
    true = surface_colors(gt, face_index, bary)
    gt_frame = invert(v)
    atlas = make_atlas(v, f, cfg.resolution, cfg.padding, min_coverage=cfg.min_coverage) if atlas is None else atlas
    if n_points is not None and cfg.bake_texels is not None:
        atlas = dataclasses.replace(atlas, resolution=bake_side(atlas, n_points, cfg.bake_texels))
    bake = bake_texture(gt_frame, f, atlas, samples, true, neighbors=1, bandwidth=0.0)
    image = np.clip(fill_gutter(bake.image, bake.mask, None), 0.0, 1.0)
    return textured_mesh(gt_frame, f, atlas.vmapping, atlas.faces, atlas.uv, image)


def mesh_preset_name(preset: Preset) -> str:
    """The preset name a case's mesh is kept under: a texture-only change paints the unchanged preset's mesh."""
    base, changes = split_preset_name(preset.name)
    return base if all(key.startswith("texture.") for key in changes) else preset.name


def mesh_checksum(mesh: trimesh.Trimesh) -> str:
    """A short SHA-1 of a mesh's vertices (float64) and faces (int64): which mesh an `own` row painted."""
    digest = hashlib.sha1(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return digest.hexdigest()[:12]


def painted_before(shas: set | None, sha_now: str | None) -> bool:
    """Whether stored rows of one resume key, which painted the meshes of checksums ``shas`` (None: no row;
    a None among them: a row made before checksums were recorded), stand for the case whose mesh is now
    ``sha_now`` (None: not known before the run, e.g. a mesh yet to be fitted)."""
    return shas is not None and (sha_now is None or None in shas or sha_now in shas)


def kept_mesh(mesh_dir: Path, preset: Preset, seed: int, shape: str, condition: str) -> trimesh.Trimesh | None:
    """The quality grid's kept ``hybrid`` mesh of this case (``--keep-meshes``), seams welded; None if absent.

    The grid fits the same input (same ``make_input`` seed) with the same preset and stage seeds, so
    its hybrid mesh is the pipeline's own mesh without fitting it again. A condition that differs from
    another in colour only (``color10`` and ``clean``: :func:`~dhsp_lite.evaluation.conditions.same_points`)
    has the same points and so the same mesh: when its own file is absent, the other's is taken. A
    textured mesh repeats a vertex on every chart it borders: welding by position gives back the mesh's
    vertices (in another order, so its atlas is made anew, as the pipeline's texture stage makes it)
    and its faces in order.
    """
    from benchmarks.quality import mesh_path

    base = mesh_preset_name(preset)
    paths = [mesh_path(mesh_dir, base, seed, shape, c, "hybrid")
             for c in [condition, *same_points(condition, preset.n_points)]]
    path = next((p for p in paths if p.exists()), None)
    if path is None:
        return None
    with np.load(path) as npz:
        mesh = trimesh.Trimesh(npz["vertices"], npz["faces"], process=False)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    return mesh


def method_config(method: str, preset: Preset):
    """The ``TextureConfig`` a texture method runs with (the preset's, or its plain / 0-step variant)."""
    if method == PLAIN:
        return dataclasses.replace(preset.texture, start="plain")
    if method == BAKE:  # the auto start with no steps is the bake too: named as such, one resume key for both
        start = "baked" if preset.texture.start == "auto" else preset.texture.start
        return dataclasses.replace(preset.texture, start=start, dip=dataclasses.replace(preset.texture.dip, steps=0))
    return preset.texture


#: TextureConfig fields a colouring does not read (left out of its resume key, so that changing them
#: does not rerun it): the plain DIP reads no bake, hold-out or correction setting; the bake only
#: (0 steps) no fitting setting.
UNREAD: dict[str, tuple[str, ...]] = {
    PLAIN: ("bake_neighbors", "bake_bandwidth", "bake_order", "held_error", "residual_scale", "residual_support", "holdout", "patience",
            "correction_steps", "bake_texels", "plain_gate", "plain_gate_points", "plain_refit", "mix_weights", "mix_refit"),
    BAKE: ("patience", "holdout", "held_error", "lr", "residual_scale", "residual_support", "correction_steps", "plain_gate",
           "plain_gate_points", "plain_refit", "mix_weights", "mix_refit"),
}


def _colored_gt(name: str) -> tuple[trimesh.Trimesh | None, str]:
    """The ground truth of ``name`` if it has colours, else (None, why not)."""
    gt = load_gt(name)
    if gt is None:
        return None, f"no file in {DATA_MESHES.get(name, name)!r} under $DHSP_DATA"
    if gt.visual.kind not in ("texture", "vertex", "face"):
        return None, "the mesh has no colours"
    return gt, ""


#: Conditions whose own-geometry meshes the wider kNN mean (``prior2d.wide_knn``) never reaches: its gate
#: stays shut on every shape's noise-free input (``docs/NOISE_GAUGE.md``: the gauge is below 0.5 except on
#: the table, whose wall ratio, 1.4-2.9, shuts it), so rows made before the setting existed still hold.
WIDE_KNN_SHUT = ("clean", "pts5k", "color3", "color5", "color10")


#: TextureConfig fields only the ``auto`` contest reads: a row whose case held none (``plain_skipped``: the
#: colour gate kept the bake without fitting the plain DIP) did not read them.
CONTEST_ONLY = ("mix_weights",)
#: TextureConfig fields read only where a mix won the contest (the row's ``start`` is ``"mix"``): a row whose
#: contest kept the bake or the plain DIP is the same under any setting of them.
MIX_ONLY = ("mix_refit",)


def contest_read(row: dict) -> tuple[bool, bool]:
    """What a stored row's case read of the contest: (``contest``: it held one, not ``plain_skipped``; ``mixed``:
    a mix won it, ``start`` is ``"mix"``), as :func:`comparable` takes them."""
    return not row.get("plain_skipped", False), row.get("start") == "mix"


def comparable(settings: str, method: str, condition: str | None = None, contest: bool = True,
               mixed: bool = True) -> str:
    """A stored resume key without what ``method`` does not read (rows of older keys stay comparable),
    nor, on a ``condition`` of :data:`WIDE_KNN_SHUT`, the wider kNN mean the mesh never ran, nor the
    texture gate's point floor beyond what it decides (no gate: nothing; else whether the condition's
    cloud reaches it), nor, without a ``contest`` (the row's ``plain_skipped``, or a start other than
    ``"auto"``), :data:`CONTEST_ONLY`, nor, where no mix won (not ``mixed``: the row's ``start`` is not
    ``"mix"``), :data:`MIX_ONLY`."""
    key = json.loads(settings)
    held_contest = contest and key.get("texture", {}).get("start") == "auto"  # only "auto" holds one
    unread = [*UNREAD.get(method, ()), *(() if held_contest else CONTEST_ONLY),
              *(() if held_contest and mixed else MIX_ONLY)]
    for name in unread:
        key.get("texture", {}).pop(name, None)
    tex = key.get("texture", {})
    _drop_held(tex, {**TEXTURE_DIP_BEFORE, **TEXTURE_BEFORE})  # rows stored while a new field was keyed at its no-op value
    if tex.get("plain_gate") is None:
        tex.pop("plain_gate_points", None)  # no gate: its floor is not read
    elif condition is not None:  # the floor only decides whether the gate reads this cloud (absent: no floor)
        points = min(get_condition(condition).n_points, key.get("n_points", 10**9))
        tex["plain_gate_reads"] = points >= tex.pop("plain_gate_points", 0)
    if isinstance(key.get("preset"), dict):  # `own` geometry: the mesh does not depend on the texture stage
        key["preset"].pop("texture", None)
        key["preset"].pop("name", None)  # the fields say what the mesh is; a relabelled row keeps the name it ran under
        # settings added after rows were stored, at the value that does what the code did before: the same as absent
        for stage, before in (("prior3d", PRIOR3D_BEFORE), ("prior2d", PRIOR2D_BEFORE)):
            if isinstance(key["preset"].get(stage), dict):
                _drop_held(key["preset"][stage], before)
        if condition in WIDE_KNN_SHUT and isinstance(key["preset"].get("prior2d"), dict):
            key["preset"]["prior2d"].pop("wide_knn", None)
    return json.dumps(key, sort_keys=True, default=str)


#: DIP settings the texture stage gained when they moved to ``TextureConfig.dip``, at the values it
#: always ran with before: left out of the resume key at these values, so older records still match.
TEXTURE_DIP_BEFORE = {"input_channels": 32, "input_noise": "normal", "input_scale": 0.1, "perturb_std": 0.02,
                      "bf16": False, "average": None}
#: The same for ``TextureConfig`` fields added later (``correction_steps``: None, as many steps as the DIP;
#: ``subdivide``: 0, the mesh painted as it is; ``bake_order``: 0, the bake's weighted mean;
#: ``held_error``: "abs", the hold-out checks' absolute error; ``mix_weights``: None, no mix in the contest).
TEXTURE_BEFORE = {"correction_steps": None, "subdivide": 0, "refine_neighbors": 10, "refine_fit": "plane",
                  "refine_min_texels": 0.5,
                  "refine_min_points": 2.0, "min_coverage": 0.0, "bake_texels": None,
                  "plain_gate": None, "plain_refit": False, "bake_order": 0,
                  "held_error": "abs", "mix_weights": None, "mix_refit": False}
#: ``TextureConfig`` fields that say how the texture stage refines the mesh (:func:`dhsp_lite.texture.refine.painted_mesh_and_atlas`): read on
#: ``own`` geometry only (every colouring but Poisson's paints the refined mesh), not on ``gt``.
REFINE_FIELDS = ("subdivide", "refine_neighbors", "refine_fit", "refine_min_texels", "refine_min_points")


#: 3D-prior settings added after `own`-geometry rows were recorded, at the value that does what the
#: code did before (no start smoothing, no start projection, the Manifold remesh): left out of the resume key at that value.
PRIOR3D_BEFORE = {"start_smooth": 0, "start_project": 0, "remesh": "manifold"}
#: The same for the 2D prior: the final passes (``denoise_gauge`` with its ``denoise_radius``,
#: ``final_knn``, ``final_quadric``, ``heavy_knn``) at the values that run no pass, ``warm_cleanup`` off, and the XYZ
#: map's moving averages (``average``, ``heavy_average``) off, as before they existed.
PRIOR2D_BEFORE = {"denoise_gauge": None, "denoise_radius": 1.75, "final_knn": None, "warm_cleanup": False,
                  "min_coverage": 0.0, "final_quadric": False, "heavy_knn": None, "average": None, "heavy_average": None}


def _drop_held(fields: dict, dropped: dict) -> dict:
    """``fields`` less (in place) each of the ``dropped`` fields that holds its given value."""
    for name, value in dropped.items():
        if name in fields and fields[name] == value:
            fields.pop(name)
    return fields


def _flat(cfg, dropped: dict | None = None) -> dict:
    """``dataclasses.asdict`` of a stage config with its ``dip`` fields lifted to the top (the stored
    keys' layout), less the ``dropped`` fields that hold their given value."""
    out = dataclasses.asdict(cfg)
    out.update(out.pop("dip", {}))
    return _drop_held(out, dropped or {})


def settings_key(method: str, preset: Preset, geometry: str) -> str:
    """What a result depends on besides (shape, condition, seed), as a JSON string (the resume key)."""
    tex = _flat(method_config(method, preset), {**TEXTURE_DIP_BEFORE, **TEXTURE_BEFORE})
    if method == POISSON:
        return json.dumps(POISSON_SETTINGS, sort_keys=True)
    for name in REFINE_FIELDS:  # the mesh's, not the colouring's: under "refine" below, on own geometry only
        tex.pop(name, None)
    key: dict = {"faces": preset.prior3d.stage_faces[-1], "n_points": preset.n_points}
    if geometry == "own" and preset.texture.subdivide > 0:
        # rows of 2026-12-19 (late) without refine_min_texels refined every mesh; those with "atlas": "cut"
        # cut the coarse mesh's atlas with it instead of making the refined mesh its own; those without
        # refine_min_points refined at 5k points too
        key["refine"] = {name: getattr(preset.texture, name) for name in REFINE_FIELDS}
        _drop_held(key["refine"], {"refine_fit": "plane"})  # rows before the quadric fit: the plane
        # the refinement's test reads the atlas's texels, so the atlas's chart fallback too (absent: off)
        key["refine"] |= _drop_held({"min_coverage": preset.texture.min_coverage}, {"min_coverage": 0.0})
    if method in TEXTURES:
        key["texture"] = tex
    elif method == CEILING:
        key["texture"] = {k: tex[k] for k in ("resolution", "padding", "gutter", "min_coverage", "bake_texels") if k in tex}
        key["texture"] |= {"samples": CEILING_SAMPLES}
    if geometry == "own":
        key["preset"] = {**dataclasses.asdict(preset), "prior3d": _flat(preset.prior3d, PRIOR3D_BEFORE),
                         "prior2d": _flat(preset.prior2d, PRIOR2D_BEFORE if preset.prior2d.denoise_gauge is None else
                                          {"final_knn": None}), "texture": tex}
    return json.dumps(key, sort_keys=True, default=str)


def score(mesh: trimesh.Trimesh, gt: trimesh.Trimesh, args: argparse.Namespace) -> dict:
    """Render scores and the surface colour error of one coloured mesh."""
    out = texture_metrics(mesh, gt, size=args.size, n_views=args.views)
    err = color_error(mesh, gt, n_samples=args.samples, seed=0)
    return {**out, "color_mae": err["mae"], "color_rmse": err["rmse"], "faces": int(len(mesh.faces))}


def run_case(
    name: str, gt: trimesh.Trimesh, condition: str, geometry: str, methods: list[str], preset: Preset,
    args: argparse.Namespace,
) -> list[dict]:  # fmt: skip
    """Every asked-for colouring of one (shape, condition, geometry) case, scored."""
    cloud = make_input(gt, get_condition(condition), max_points=preset.n_points, seed=args.seed)
    if cloud.colors is None:
        return []
    rows: list[dict] = []
    t0 = time.perf_counter()
    kept = None if geometry == "gt" or args.mesh_dir is None else kept_mesh(
        args.mesh_dir.expanduser(), preset, args.seed, name, condition)
    fitted = geometry == "own" and kept is None
    if geometry == "gt":
        v, f = paint_mesh(gt, preset.prior3d.stage_faces[-1])
        points, colors, invert = cloud.points, cloud.colors, (lambda x: x)  # noqa: E731
    elif kept is not None:
        points, colors, norm = prepare_input(cloud, preset.n_points, args.seed)
        v, f, invert = norm.apply(np.asarray(kept.vertices)), np.asarray(kept.faces), norm.invert
    else:
        v, f, points, colors, norm = own_mesh(cloud, preset, args.seed)
        invert = norm.invert
        if args.mesh_dir is not None:  # keep it for the next run, and paint it as that run will (welded, re-read)
            from benchmarks.quality import save_meshes

            save_meshes({"hybrid": trimesh.Trimesh(invert(v), f, process=False)}, args.mesh_dir.expanduser(),
                        mesh_preset_name(preset), args.seed, name, condition)
            kept = kept_mesh(args.mesh_dir.expanduser(), preset, args.seed, name, condition)
            v, f = norm.apply(np.asarray(kept.vertices)), np.asarray(kept.faces)
    mesh_seconds = None if geometry == "gt" or not fitted else time.perf_counter() - t0
    source = {} if geometry == "gt" else {"mesh": "fitted" if fitted else "kept", "mesh_sha": mesh_checksum(
        kept if kept is not None else trimesh.Trimesh(invert(v), f, process=False))}
    painted = None
    if geometry == "own":  # every colouring paints the mesh the pipeline's texture stage paints, on its atlas
        v, f, painted, refined = painted_mesh_and_atlas(v, f, points, preset.texture)
        source["refined"] = refined
        geo = geometry_metrics(trimesh.Trimesh(invert(v), f, process=False), gt, emd_samples=0)
        source |= {"mesh_faces": int(len(f)), "mesh_f1": geo["f1"], "mesh_f05": geo["f05"], "mesh_cd": geo["cd"]}
    for method in methods:
        t0 = time.perf_counter()
        extra: dict = {}
        if method in TEXTURES:
            cfg = method_config(method, preset)
            atlas = make_atlas(v, f, cfg.resolution, cfg.padding, min_coverage=cfg.min_coverage) if painted is None else painted
            image, info = fit_texture(v, f, atlas, points, colors, cfg, seed=args.seed, progress=False)
            mesh = textured_mesh(invert(v), f, atlas.vmapping, atlas.faces, atlas.uv, image)
            extra = {k: round(x, 3) for k, x in texel_density(atlas, len(points)).items()}
            extra["final_loss"] = info["history"][-1] if info["history"] else None
            extra["texture_side"] = int(image.shape[0])  # > cfg.resolution where a larger bake was kept
            extra["best_step"], extra["bandwidth"] = info.get("best_step"), info.get("bandwidth")
            if info.get("validation") or info.get("plain_skipped"):  # the auto start: which fit was kept,
                extra["start"], extra["validation"] = info["start"], info["validation"]  # and their held-out errors
                if info.get("mix_weight") is not None:
                    extra["mix_weight"] = info["mix_weight"]
            if info.get("color_gauge") is not None:  # texture.plain_gate read the gauge
                extra["color_gauge"], extra["plain_skipped"] = info["color_gauge"], info["plain_skipped"]
        elif method == NEAREST:
            mesh = vertex_colored_mesh(invert(v), f, nearest_point_colors(v, points, colors))
        elif method == CEILING:
            mesh = ceiling_mesh(gt, v, f, invert, preset.texture, painted, n_points=len(points))
        else:
            mesh = screened_poisson(cloud, k_normals=POISSON_SETTINGS["k_normals"], depth=POISSON_SETTINGS["depth"])
        seconds = time.perf_counter() - t0
        m = score(mesh, gt, args)
        rows.append({"shape": name, "condition": condition, "geometry": geometry, "method": method,
                     "seconds": seconds, "mesh_seconds": mesh_seconds, **source, **m, **extra})  # fmt: skip
        tqdm.write(f"  {name:10s} {condition:8s} {geometry:3s} {method:30s} colour err {m['color_mae']:.4f}  "
                   f"PSNR {m['psnr']:6.2f}  SSIM {m['ssim']:.3f}  {seconds:6.1f} s")  # fmt: skip
    return rows


# ----------------------------------------------------------------------------- tables


def _fmt(x: float | None, digits: int) -> str:
    return "–" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def _latest(rows: list[dict]) -> dict[tuple, dict]:
    """The newest row of each (preset, geometry, condition, shape, method)."""
    out: dict[tuple, dict] = {}
    for r in rows:
        out[(r["preset"], r["geometry"], r["condition"], r["shape"], r["method"])] = r
    return out


def _poisson_row(rows: dict[tuple, dict], preset: str, condition: str, shape: str) -> dict | None:
    """Poisson's row of a case: it always builds its own mesh and reads no texture setting, so the row
    of either geometry, and of the unchanged preset (``default`` for ``default[texture...]``), serves."""
    for name in dict.fromkeys((preset, split_preset_name(preset)[0])):
        for geometry in ("own", "gt"):
            row = rows.get((name, geometry, condition, shape, POISSON))
            if row is not None:
                return row
    return None


def case_table(rows: dict[tuple, dict], preset: str, geometry: str, condition: str) -> list[str]:
    """Markdown lines of one (preset, geometry, condition) block: per shape, every colouring."""
    shapes = list(dict.fromkeys(k[3] for k in rows if k[:3] == (preset, geometry, condition)))
    if not shapes:
        return []
    rows = {**rows, **{(preset, geometry, condition, s, POISSON): r for s in shapes
                       if (r := _poisson_row(rows, preset, condition, s)) is not None}}
    methods = [m for m in METHODS if any((preset, geometry, condition, s, m) in rows for s in shapes)]
    head = "| shape | " + " | ".join(f"{m}: err ↓ / PSNR ↑ / SSIM ↑" for m in methods)
    lines = [head + " | texture err ÷ nearest | texture PSNR best? |",
             "|---|" + "---:|" * len(methods) + "---:|:---:|"]  # fmt: skip
    sums: dict[str, list] = {m: [] for m in methods}
    ratios, wins, complete = [], 0, 0
    for s in shapes:
        cells = []
        for m in methods:
            r = rows.get((preset, geometry, condition, s, m))
            if r is None:
                cells.append("–")
                continue
            cells.append(f"{_fmt(r['color_mae'], 4)} / {_fmt(r['psnr'], 2)} / {_fmt(r['ssim'], 3)}")
        tex, near = rows.get((preset, geometry, condition, s, TEXTURE)), rows.get((preset, geometry, condition, s, NEAREST))
        ratio = tex["color_mae"] / near["color_mae"] if tex and near else float("nan")
        peers = [rows.get((preset, geometry, condition, s, m)) for m in (NEAREST, POISSON)]
        best = "–"
        if tex and all(peers):
            complete += 1
            ahead = all(tex["psnr"] > p["psnr"] for p in peers)
            wins += ahead
            best = "yes" if ahead else "no"
            for m in methods:
                r = rows.get((preset, geometry, condition, s, m))
                if r is not None:
                    sums[m].append(r)
        if np.isfinite(ratio):
            ratios.append(ratio)
        lines.append(f"| {s} | " + " | ".join(cells) + f" | {_fmt(ratio, 2)} | {best} |")
    mean_cells = []
    for m in methods:
        sel = sums[m]
        if len(sel) != complete or not sel:
            mean_cells.append("–")
            continue
        mean_cells.append(" / ".join(_fmt(float(np.mean([r[k] for r in sel])), d)
                                     for k, d in (("color_mae", 4), ("psnr", 2), ("ssim", 3))))  # fmt: skip
    lines.append(f"| **mean** ({complete} shapes with all of texture, nearest, Poisson) | " + " | ".join(mean_cells)
                 + f" | max {_fmt(max(ratios) if ratios else None, 2)} | {wins} of {complete} |")  # fmt: skip
    return lines


def timing_lines(rows: dict[tuple, dict]) -> list[str]:
    """Texture-stage seconds (atlas + bake + DIP) per preset and method: median and max."""
    lines = ["| preset | geometry | method | cases | median s | max s | texels per point (median) | per face |",
             "|---|---|---|---:|---:|---:|---:|---:|"]  # fmt: skip
    keys = sorted({(k[0], k[1], k[4]) for k in rows if k[4] in TEXTURES})
    for preset, geometry, method in keys:
        sel = [r for k, r in rows.items() if (k[0], k[1], k[4]) == (preset, geometry, method)]
        secs = [r["seconds"] for r in sel]
        tpp = [r.get("texels_per_point", np.nan) for r in sel]
        tpf = [r.get("texels_per_face", np.nan) for r in sel]
        lines.append(f"| {preset} | {geometry} | {method} | {len(sel)} | {np.median(secs):.1f} | {max(secs):.1f} "
                     f"| {np.nanmedian(tpp):.2f} | {np.nanmedian(tpf):.1f} |")  # fmt: skip
    return lines


def target_lines(rows: dict[tuple, dict]) -> list[str]:
    """The issue's targets, per (preset, geometry, condition): how many shapes meet each."""
    lines = ["| preset | geometry | condition | shapes | err ≤ 0.8 × nearest | err vs Poisson (≤ 0.8 × at 5k, ≤ 1.0 × at 25k) "
             "| PSNR above both peers | SSIM above both peers |", "|---|---|---|---:|---:|---:|---:|---:|"]  # fmt: skip
    blocks = sorted({k[:3] for k in rows}, key=lambda b: (b[0], b[1], CONDITIONS.index(b[2])))
    for preset, geometry, condition in blocks:
        shapes = sorted({k[3] for k in rows if k[:3] == (preset, geometry, condition)})
        cells = {"near": [], "poisson": [], "psnr": [], "ssim": []}
        limit = 0.8 if condition == "pts5k" else 1.0
        for s in shapes:
            tex = rows.get((preset, geometry, condition, s, TEXTURE))
            near = rows.get((preset, geometry, condition, s, NEAREST))
            poi = _poisson_row(rows, preset, condition, s)
            if tex is None or near is None:
                continue
            cells["near"].append(tex["color_mae"] <= 0.8 * near["color_mae"])
            if poi is None:  # no Poisson row of this condition: "above both peers" cannot be told
                continue
            cells["poisson"].append(tex["color_mae"] <= limit * poi["color_mae"])
            cells["psnr"].append(all(tex["psnr"] > p["psnr"] for p in (near, poi)))
            cells["ssim"].append(all(tex["ssim"] > p["ssim"] for p in (near, poi)))
        n = len(cells["near"])
        if not n:
            continue
        frac = {k: f"{sum(v)} of {len(v)}" if v else "–" for k, v in cells.items()}
        lines.append(f"| {preset} | {geometry} | {condition} | {n} | {frac['near']} | {frac['poisson']} | {frac['psnr']} "
                     f"| {frac['ssim']} |")  # fmt: skip
    return lines


def markdown(all_rows: list[dict], skipped: dict[str, str]) -> str:
    """The whole results page from every row measured so far: its tables are seed 0's (the rows of other
    seeds stay in the file; a hand-written note compares them)."""
    rows = _latest([r for r in all_rows if "color_mae" in r and r.get("seed", 0) == 0])
    # a changed preset's block is about its texture: one left with none of its texture rows current (only the
    # colourings its change does not reach: the plain DIP, the peers) says nothing, and is not shown
    shown = {k[0] for k in rows if "[" not in k[0] or k[4] in (TEXTURE, BAKE)}
    rows = {k: r for k, r in rows.items() if k[0] in shown}
    runs: dict[tuple, list[float]] = {}
    for r in all_rows:
        runs.setdefault((r.get("date", "?")[:10], current_command(r.get("command", "?")), r.get("cpu_model", "?"), r.get("torch_threads", 0)),
                        []).append(float(r.get("load", np.nan)))  # fmt: skip
    lines = [
        "# Texture quality: the texture vs the points' own colours vs Poisson",
        "",
        "Made by `benchmarks/bench_texture.py` (its docstring says what each colouring is). **err** is the "
        "surface colour error: 50k points sampled on the result, each compared with the ground truth's colour "
        "at its closest surface point, mean absolute difference per channel (colours in [0, 1]; lower is "
        "better). **PSNR** (dB) and **SSIM** compare 16 unlit albedo renders at 256² of the result and of the "
        "ground truth from the same cameras, on the pixels both cover. *texture err ÷ nearest* is the "
        "texture's error over the nearest-point vertex colours' on the same mesh; *texture PSNR best?* says "
        "whether the texture's PSNR is above both the nearest-point colours' and Poisson's. The tables are "
        "seed 0's; rows of other seeds stay in the rows file and are compared in the notes.",
        "",
        "- `gt` geometry: texture, plain DIP and nearest-point colours paint the ground-truth mesh (decimated "
        "to the preset's final face count); `own`: the pipeline's own mesh of the same preset (fitted by "
        "this benchmark, or the quality grid's kept hybrid mesh of the same input with `--mesh-dir`: the same "
        "mesh; `color10` has the points of `clean`, so it paints `clean`'s mesh), refined as the preset's texture stage refines it (`texture.subdivide`) before any colouring "
        "paints it. Poisson (depth 8, k = 10) always builds its own mesh.",
        "- conditions: `pts5k` 5k clean points, `clean` 25k, `color10` 25k with colour noise σ 0.1 (`color3`, `color5`: σ 0.03, 0.05, and `pts10k` / `pts20k`, 10k / 20k clean points, where run); at most "
        "the preset's point count (`ci`: 5k, so its `color10` has 5k points).",
        "- runs (date, command, CPU, torch threads, highest load average seen):",
    ]
    lines += [f"  - {d}: `{c.strip()}` ({cpu}, {t} thread(s), load ≤ {np.nanmax(ld):.1f})"
              for (d, c, cpu, t), ld in sorted(runs.items())]  # fmt: skip
    if skipped:
        lines.append("- not scored: " + "; ".join(f"{s} ({why})" for s, why in sorted(skipped.items())))
    lines += ["", "## Targets", "", "Shapes meeting each target (peers: nearest-point vertex colours on the same mesh and "
              "Poisson's vertex colours on its own; `own` geometry has no Poisson row of its own mesh, its Poisson "
              "column compares with the `gt` block's Poisson row of the same condition).", "", *target_lines(rows)]
    for preset in dict.fromkeys(k[0] for k in rows):
        tex = next((r["texture_config"] for k, r in rows.items() if k[0] == preset and k[4] == TEXTURE), None)
        lines += ["", f"## Preset `{preset}`", ""]
        if tex:
            lines.append(f"TextureConfig: `{tex}`")
        for geometry in ("gt", "own"):
            for condition in CONDITIONS:
                block = case_table(rows, preset, geometry, condition)
                if block:
                    lines += ["", f"### {preset}, {geometry} geometry, {condition}", "", *block]
    lines += ["", "## Texture-stage time", "", "Atlas, bake and DIP of one case, one torch thread, on the machine "
              "named above (shared with other jobs: upper bounds).", "", *timing_lines(rows)]  # fmt: skip
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- main


def current_rows(rows: list[dict], preset: Preset) -> list[dict]:
    """The rows the tables show: those made with today's settings of their preset (older ones stay in
    the file), of several for one case the newest.

    Args:
        rows: records of the rows file, oldest first.
        preset: the preset of this run (its name may carry ``--set`` changes), shown beside ``ci`` and
            ``default``.
    """
    presets = {name: preset_from_name(name) for name in {"ci", "default", preset.name, *(r.get("preset") for r in rows)}
               if name and split_preset_name(name)[0] in ("ci", "default")}
    current_by_key = {}
    for r in rows:
        contest, mixed = contest_read(r)
        if r.get("preset") in presets and "settings" in r and comparable(
                r["settings"], r["method"], r["condition"], contest, mixed) == comparable(
                settings_key(r["method"], presets[r["preset"]], r["geometry"]), r["method"], r["condition"], contest,
                mixed):
            current_by_key[(r["preset"], r["geometry"], r["condition"], r["shape"], r["method"], r["seed"])] = r
    return list(current_by_key.values())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="default", choices=("ci", "default"))
    parser.add_argument("--shapes", nargs="*", default=[*SHAPES, *SHARED_MESHES])
    parser.add_argument("--conditions", nargs="*", default=None, choices=CONDITIONS,
                        help="default: pts5k, clean and color10; at ci pts5k and color10 (ci uses 5k points, so clean = pts5k)")
    parser.add_argument("--geometry", nargs="*", default=["gt"], choices=("gt", "own"))
    parser.add_argument("--methods", nargs="*", default=list(METHODS), choices=METHODS)
    parser.add_argument("--size", type=int, default=256, help="render side")
    parser.add_argument("--views", type=int, default=16)
    parser.add_argument("--samples", type=int, default=50_000, help="surface samples of the colour error")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    parser.add_argument("--quick", action="store_true", help="ci preset, 2 shapes, pts5k, 4 views at 128²")
    parser.add_argument("--out", default="docs/TEXTURE_RESULTS.md", help="'-' prints only (and keeps no rows)")
    parser.add_argument("--rows", default=str(ROWS), help="JSON-lines file of all rows (resumed from)")
    parser.add_argument("--report", action="store_true", help="only rebuild the markdown from the rows")
    parser.add_argument("--set", action="append", default=[], metavar="texture.FIELD=VALUE",
                        help="one changed texture setting (repeatable), e.g. texture.resolution=384; rows are "
                             "kept under the preset name 'default[texture.resolution=384]'")
    parser.add_argument("--rerun", action="store_true",
                        help="run every asked-for case again, even where rows of the same settings exist (the "
                             "new rows, the newest, are the ones shown): e.g. own-geometry rows whose mesh the "
                             "machine fits differently today")
    parser.add_argument("--mesh-dir", type=Path, default=None,
                        help="own geometry: take the quality grid's kept hybrid mesh of a case from this "
                             "--keep-meshes folder when it is there (e.g. ~/.cache/dhsp-lite/meshes) instead "
                             "of fitting it again; a mesh fitted here is written there")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.quick:
        args.preset, args.shapes, args.conditions, args.size, args.views = "ci", ["star", "kc_spot"], ["pts5k"], 128, 4
    preset = load_preset(args.preset)
    changes = dict(item.split("=", 1) for item in args.set if "=" in item)
    if len(changes) != len(args.set) or any(not k.startswith("texture.") for k in changes):
        parser.error(f"--set takes texture.FIELD=VALUE (the mesh must stay the preset's), got {args.set}")
    preset = with_changes(preset, changes)
    if args.conditions is None:
        args.conditions = ["pts5k", "color10"] if preset.n_points <= 5000 else list(DEFAULT_CONDITIONS)
    keep = args.out != "-"
    rows_path = Path(args.rows)
    rows = read_records(rows_path) if keep else []
    # a row without a contest (plain_skipped) stands for any setting of the contest's own fields, and one whose
    # contest kept no mix for any setting of the mix's; each done key keeps the checksums of the meshes its rows
    # painted (None: a row made before they were recorded)
    done: dict[tuple, set] = {}
    for r in rows:
        if "settings" in r and not args.rerun:
            contest, mixed = contest_read(r)
            done.setdefault((r["preset"], r["geometry"], r["condition"], r["shape"], r["method"], r["seed"],
                             comparable(r["settings"], r["method"], r["condition"], contest, mixed), contest, mixed),
                            set()).add(r.get("mesh_sha"))
    current = current_rows(rows, preset)
    cmd = shown_command("python -m benchmarks.bench_texture", argv)
    skipped: dict[str, str] = {}
    cases = [] if args.report else [(s, c, g) for g in args.geometry for c in args.conditions for s in args.shapes]
    if args.report:  # say which asked-for shapes cannot have rows, as a run would
        skipped = {n: why for n in args.shapes if not any(r["shape"] == n for r in current)
                   for gt, why in [_colored_gt(n)] if gt is None}
    for name, condition, geometry in tqdm(cases, desc="cases", disable=None):
        todo = [m for m in args.methods if not (geometry == "own" and m == POISSON)]
        # a kept mesh other than the one a row painted (the grid fitted the case again) makes the row stale
        kept_now = None if geometry == "gt" or args.mesh_dir is None else kept_mesh(
            args.mesh_dir.expanduser(), preset, args.seed, name, condition)
        sha_now = None if kept_now is None else mesh_checksum(kept_now)
        todo = [m for m in todo if not any(
            painted_before(done.get((preset.name, geometry, condition, name, m, args.seed,
                                     comparable(settings_key(m, preset, geometry), m, condition, contest, mixed),
                                     contest, mixed)),
                           sha_now)
            for contest, mixed in ((True, True), (True, False), (False, False)))]  # fmt: skip
        if not todo:
            continue
        gt, why = _colored_gt(name)
        if gt is None:
            skipped[name] = why
            continue
        new = run_case(name, gt, condition, geometry, todo, preset, args)
        made = {"preset": preset.name, "seed": args.seed, **stamp(cmd), "load": os.getloadavg()[0],
                "views": args.views, "size": args.size}
        for r in new:
            r = {**r, **made, "settings": settings_key(r["method"], preset, geometry)}
            if r["method"] in TEXTURES:
                r["texture_config"] = json.loads(r["settings"])["texture"]
            current.append(r)
            if keep:
                append_record(rows_path, r)
        if keep:  # from the file as it is now: another process may have added rows since this one started
            current = current_rows(read_records(rows_path), preset)
            write_keeping_notes(args.out, markdown(current, skipped))
    text = markdown(current_rows(read_records(rows_path), preset) if keep else current, skipped)
    if keep:
        write_keeping_notes(args.out, text)
        print(f"written {args.out}")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
