"""Presets, seeding and device selection.

One switch, the environment variable ``DHSP_PRESET`` (``ci``, ``default`` or
``paper``), picks the sizes of every stage. Notebooks call :func:`load_preset`
once in their parameters cell; library functions take the small per-stage
config dataclasses below as explicit arguments (there is no global options
object). Change one knob for an ablation with :func:`dataclasses.replace`.
"""

from __future__ import annotations

import os
import random
import sys
import time
from dataclasses import dataclass, field, fields, is_dataclass, replace

import numpy as np
import torch

PRESET_ENV = "DHSP_PRESET"
PRESET_NAMES = ("ci", "default", "paper")
#: Start meshes of the 3D prior (``Prior3DConfig.init``).
INIT_KINDS: tuple[str, ...] = ("hull", "wrap")
#: How a 3D-prior stage's mesh becomes the next, finer stage's start (``Prior3DConfig.remesh``).
REMESH_KINDS: tuple[str, ...] = ("manifold", "manifold_dense", "subdivide")
#: How the texture stage lays its subdivided mesh onto the points (``TextureConfig.refine_fit``).
REFINE_FITS: tuple[str, ...] = ("plane", "quadric")
#: Starts of the texture fit (``TextureConfig.start``).
TEXTURE_STARTS: tuple[str, ...] = ("plain", "baked", "auto")


@dataclass(frozen=True)
class Prior3DConfig:
    """Settings of the 3D self-prior (MeshCNN-style network fitted with Chamfer).

    Attributes:
        init: start mesh: ``"hull"`` (the paper's convex hull) or ``"wrap"`` (an alpha wrap of
            the points, which keeps holes and cavities wider than ~2 % of the size: see
            :func:`dhsp_lite.prior3d.remesh.alpha_wrap_mesh`).
        init_faces: face count of the start mesh.
        stage_faces: face count of the mesh at each coarse-to-fine stage; the
            first stage uses ``init_faces`` and every later one is a watertight
            remesh of the previous result decimated to this count.
        stage_steps: Adam steps per stage (same length as ``stage_faces``).
        channels: feature width of the MeshConv layers.
        res_blocks: number of residual blocks (three MeshConvs each).
        lr: Adam learning rate.
        lr_final: learning rate at the last step of a fit as a fraction of ``lr``, reached by a
            cosine decay (1.0: constant, as the paper).
        edge_weight: weight of the edge-length loss (paper: 0.2).
        chamfer_surface_weight: weight of the Chamfer term that pulls the mesh's samples to
            their nearest points (1: the paper's symmetric Chamfer); see
            :func:`dhsp_lite.prior3d.losses.chamfer_kdtree`.
        chamfer_balance: that weight is further multiplied by ``min(1, N / n_samples) **
            chamfer_balance`` for N input points (0: not at all, as the paper). With fewer points
            than samples, each point attracts several samples and dents the surface toward
            itself; the factor keeps a sparse cloud's total pull on the surface in proportion.
        edge_loss: ``"squared"`` (the paper's mean squared edge length) or ``"uniform"`` (the
            variance of the edge lengths, which evens the triangles without shrinking the
            surface): see :func:`dhsp_lite.prior3d.losses.edge_loss`.
        n_samples: surface points sampled from the mesh at each step.
        max_part_faces: meshes larger than this are fitted in overlapping parts.
        watertight_resolution: octree resolution of the watertight remesh.
        remesh: how each stage after the first gets its start from the stage before:
            ``"manifold"`` (the paper: :func:`dhsp_lite.prior3d.remesh.watertight_remesh`, Manifold's
            outer shell, decimated and projected back; it removes self-intersections, and costs up to 11
            F@1 points of the fitted surface on a thin-winged shape, ``docs/CONVERGENCE.md``),
            ``"manifold_dense"`` (the same shell, projected onto the fitted mesh while it is dense,
            then decimated and projected again: ``watertight_remesh(project_dense=True)``) or
            ``"subdivide"`` (:func:`dhsp_lite.prior3d.remesh.refine_remesh`: the fitted mesh itself,
            subdivided and decimated to the face count; it keeps the surface and any self-intersection).
        wrap_spacing: with ``init="wrap"``, the wrap's ball is at least this many mean
            nearest-neighbour spacings of the points (and at least 2 % of the diagonal).
        start_smooth: Taubin smoothing iterations applied to the start mesh (0: none, as the
            paper). The network predicts offsets from the start, and its prior favours smooth
            offsets, so bumps a wrap copies from noisy points tend to stay: smoothing the start
            removes them before the fit.
        start_project: passes that move the start mesh along its normals into the middle of the
            cloud (each onto the mean of a vertex's 30 nearest points, after ``start_smooth``; 0: none,
            as the paper; skipped below 4 points per vertex): see
            :func:`dhsp_lite.denoise.project_along_normals`. A wrap of a noisy cloud lies outside
            it, and without this the first stage spends its steps travelling inward.
    """

    init: str = "hull"
    init_faces: int = 2000
    stage_faces: tuple[int, ...] = (2000, 4000)
    stage_steps: tuple[int, ...] = (300, 200)
    channels: int = 64
    res_blocks: int = 6
    lr: float = 1e-3
    lr_final: float = 1.0
    edge_weight: float = 0.2
    chamfer_surface_weight: float = 1.0
    chamfer_balance: float = 0.0
    edge_loss: str = "squared"
    n_samples: int = 10000
    max_part_faces: int = 6000
    watertight_resolution: int = 8000
    remesh: str = "manifold"
    wrap_spacing: float = 4.0
    start_smooth: int = 0
    start_project: int = 0

    def __post_init__(self) -> None:
        from dhsp_lite.prior3d.losses import EDGE_LOSSES

        if self.start_smooth < 0:
            raise ValueError(f"start_smooth must be >= 0, got {self.start_smooth}")
        if self.start_project < 0:
            raise ValueError(f"start_project must be >= 0, got {self.start_project}")

        if self.remesh not in REMESH_KINDS:
            raise ValueError(f"unknown remesh {self.remesh!r}: choose from {', '.join(REMESH_KINDS)}")
        if self.init not in INIT_KINDS:
            raise ValueError(f"unknown init {self.init!r}: choose from {', '.join(INIT_KINDS)}")
        if self.edge_loss not in EDGE_LOSSES:
            raise ValueError(f"unknown edge_loss {self.edge_loss!r}: choose from {', '.join(EDGE_LOSSES)}")
        if not 0 < self.lr_final <= 1:
            raise ValueError(f"lr_final must lie in (0, 1], got {self.lr_final}")
        if not self.chamfer_balance >= 0:
            raise ValueError(f"chamfer_balance must be >= 0, got {self.chamfer_balance}")
        if not self.chamfer_surface_weight >= 0:
            raise ValueError(f"chamfer_surface_weight must be >= 0, got {self.chamfer_surface_weight}")
        if not self.wrap_spacing > 0:
            raise ValueError(f"wrap_spacing must be > 0, got {self.wrap_spacing}")


#: Kinds of the DIP's fixed input noise (``DIPConfig.input_noise``).
INPUT_NOISES: tuple[str, ...] = ("normal", "uniform")


@dataclass(frozen=True)
class DIPConfig:
    """The Deep Image Prior of a 2D stage: its network, its input noise and its fit.

    One config for both 2D stages, the XYZ map (``Prior2DConfig.dip``) and the texture
    (``TextureConfig.dip``); change a field with ``with_changes(preset, {"prior2d.dip.steps": 100})``.

    Attributes:
        channels: width of the DIP skip network.
        depth: number of stride-2 down / bilinear up blocks (the map side must be divisible by
            ``2 ** depth``).
        steps: Adam steps of one fit.
        lr: Adam learning rate (paper: 1e-2).
        input_channels: channels of the fixed input noise z (paper: 32).
        input_noise: ``"normal"`` (paper: N(0, 0.1)) or ``"uniform"`` (authors' code: U(0, 1) * 0.1).
        input_scale: scale of the fixed input noise.
        perturb_std: std of the fresh perturbation added to z every step.
        bf16: run the DIP under bfloat16 autocast with the channels-last layout (faster on CPUs
            with AVX-512 bf16; the loss and the map stay float32). False: float32 throughout.
        average: the fit returns an exponential moving average of each step's map with this weight
            (the DIP paper's denoising code: 0.99) instead of the last weights' map (None: the last
            map, as the paper's DHSP). In (0, 1).
    """

    channels: int = 32
    depth: int = 5
    steps: int = 300
    lr: float = 1e-2
    input_channels: int = 32
    input_noise: str = "normal"
    input_scale: float = 0.1
    perturb_std: float = 0.02
    bf16: bool = False
    average: float | None = None

    def __post_init__(self) -> None:
        if self.average is not None and not (isinstance(self.average, (int, float)) and 0 < self.average < 1):
            raise ValueError(f"DIP average must be in (0, 1) or None, got {self.average!r}")
        if self.input_noise not in INPUT_NOISES:
            raise ValueError(f"unknown input_noise {self.input_noise!r}: choose from {', '.join(INPUT_NOISES)}")
        if self.steps < 0 or self.depth < 1 or self.channels < 1 or self.input_channels < 1:
            raise ValueError(
                f"DIP sizes must be positive (steps may be 0): channels={self.channels}, depth={self.depth}, "
                f"steps={self.steps}, input_channels={self.input_channels}"
            )


@dataclass(frozen=True)
class Prior2DConfig:
    """Settings of the 2D self-prior (Deep Image Prior on UV XYZ maps).

    Attributes:
        resolution: side of the square UV atlas in pixels.
        padding: gutter between atlas charts in pixels.
        dip: the DIP network and its fit (``dip.steps``: Adam steps of the XYZ fit per hybrid
            iteration).
        iterations: number of 3D <-> 2D alternations (paper: 3).
        cleanup_steps: 3D-prior steps after each 2D step.
        warm_cleanup: each cleanup continues the 3D network of the fit before it (the 3D prior's
            last stage, then the previous cleanup), moved onto the 2D-refined mesh so that its first
            step starts there (:meth:`dhsp_lite.prior3d.fit.MeshPriorModel.rebase`), instead of a
            freshly initialised network with a new fixed input (False, as the paper). Needs
            ``subdivide`` 0 (the faces must stay the same; ``ValueError`` otherwise).
        subdivide: midpoint subdivisions of the mesh before reading the dense map
            (then decimated back to the face count; 0 reads at the vertices).
        residual: the network predicts an offset map added to the current
            mesh's own position map (False: positions directly, as the paper).
        output_scale: factor on the network output in the residual mode.
        zero_head: start the DIP's last layer at zero, so that in the residual mode the first
            dense map is exactly the current mesh's own map (False: random, as the paper's
            network; it must then first unlearn a random offset of ~``output_scale``).
        max_move: when reading the dense map back, atlas copies of a vertex
            whose reading lies farther than this many mean edge lengths from the
            vertex are ignored, and a vertex with none left keeps its position
            for the 3D cleanup (None: no limit, as the paper). Guards against the
            few seam copies a sparse XYZ map reads far off the surface. Must be
            > 0, and None when ``subdivide`` > 0 (``ValueError`` otherwise).
        denoise_gauge: after the last iteration, pull each vertex toward the mean of the input
            points around it when the cloud's noise gauge (:func:`dhsp_lite.denoise.noise_gauge`)
            is at least this, i.e. on heavy noise only (None: never, as the paper). In (0, 1].
        denoise_radius: that ball's radius in multiples of the noise σ estimated from the cloud
            (:func:`dhsp_lite.denoise.noise_sigma`); > 0.
        final_knn: after the last iteration, where the heavy-noise pass did not run, move each vertex
            to the mean of its ``final_knn`` nearest input points, if the cloud has at least
            :data:`dhsp_lite.denoise.KNN_MIN_POINTS_PER_VERTEX` points per mesh vertex (None: never,
            as the paper; ``ci`` and ``default``: 10, docs/FINAL_PASS.md: 30 neighbours gave more at
            2 % noise but collapsed the table at 10k points, where the gate is too loose for them).
            ≥ 1.
        wide_knn: after that pass, a second k-nearest mean with this many neighbours where the cloud
            reads moderate noise and no thin walls (:func:`dhsp_lite.denoise.final_denoise`: noise gauge
            ≥ 0.5, 2 % noise and up, wall ratio < 0.85; the same density gate) (None: never, as the
            paper; ``default``: 30). ≥ 1.
        heavy_knn: where the heavy-noise pass ran, a k-nearest mean with this many neighbours after it
            (:func:`dhsp_lite.denoise.final_denoise`; the same density gate as ``final_knn``) (None:
            never, as the paper and both presets). ≥ 1.
        heavy_average: where the cloud reads heavy noise (its :func:`dhsp_lite.denoise.noise_gauge`
            reaches ``denoise_gauge``, the gate of the heavy-noise pass), the XYZ map's DIP returns
            the moving average of its step maps with this weight (``DIPConfig.average``), as DIP's
            denoising code does (:func:`dhsp_lite.prior2d.hybrid.xyz_dip_config`; 0.95 is about the
            last 20 of ``default``'s 200 steps). None: never, as the paper and every preset
            (measured, not taken: ``docs/RESULTS.md``, 2026-12-25); also never when ``denoise_gauge``
            is None. In (0, 1).
        final_quadric: after the k-nearest means (where the heavy-noise pass did not run), project each
            vertex along its normal onto a quadric fitted to its nearest input points on the same side
            of the surface, with the neighbour count, and whether to move at all, chosen by a
            cross-validation on the points (:func:`dhsp_lite.quadric.quadric_pass`: it opens on clean
            clouds with at least 2 points per vertex and shuts itself under noise). False: never (the
            paper; ``ci`` and ``default``: True).
        min_coverage: the XYZ map's atlas is made again with smaller charts when its charts cover less
            than this share of the image (:func:`dhsp_lite.prior2d.atlas.make_atlas`: a thin part's
            one long chart packs badly, o3d_sword's charts cover 8 % of the image). 0: xatlas's charts
            as they are (the paper). In [0, 1).
    """

    resolution: int = 256
    padding: int = 4
    dip: DIPConfig = field(default_factory=lambda: DIPConfig(steps=200))
    iterations: int = 3
    cleanup_steps: int = 50
    warm_cleanup: bool = False
    subdivide: int = 0
    residual: bool = True
    output_scale: float = 0.1
    zero_head: bool = False
    max_move: float | None = None
    denoise_gauge: float | None = None
    denoise_radius: float = 1.75
    final_knn: int | None = None
    wide_knn: int | None = None
    heavy_knn: int | None = None
    heavy_average: float | None = None
    final_quadric: bool = False
    min_coverage: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_coverage < 1.0:
            raise ValueError(f"min_coverage must lie in [0, 1) (a share of the image), got {self.min_coverage}")
        for name in ("final_knn", "wide_knn", "heavy_knn"):
            k = getattr(self, name)
            if k is not None and not (isinstance(k, int) and k >= 1):
                raise ValueError(f"{name} must be an int >= 1 or None, got {k!r}")
        weight = self.heavy_average
        if weight is not None and not (isinstance(weight, (int, float)) and 0 < weight < 1):
            raise ValueError(f"heavy_average must lie in (0, 1) or be None, got {weight!r}")
        gauge = self.denoise_gauge
        if gauge is not None and not (isinstance(gauge, (int, float)) and 0 < gauge <= 1):
            raise ValueError(f"denoise_gauge must lie in (0, 1] or be None, got {self.denoise_gauge}")
        if not self.denoise_radius > 0:
            raise ValueError(f"denoise_radius must be > 0 (noise sigmas), got {self.denoise_radius}")
        if self.warm_cleanup and self.subdivide > 0:
            raise ValueError(
                f"warm_cleanup continues the 3D network on the same faces; subdivide={self.subdivide} changes them"
            )
        if self.max_move is None:
            return
        if not self.max_move > 0:
            raise ValueError(f"max_move must be > 0 (mean edge lengths) or None, got {self.max_move}")
        if self.subdivide > 0:
            raise ValueError(
                f"max_move={self.max_move} applies when the map is read at the mesh's own vertices, not on "
                f"a subdivided mesh (subdivide={self.subdivide})"
            )


@dataclass(frozen=True)
class TextureConfig:
    """Settings of the texture stage (DIP on the sparse RGB UV map).

    Attributes:
        resolution: side of the texture image in pixels.
        padding: gutter between atlas charts in pixels.
        dip: the DIP network and its fit (``dip.steps``, paper: 2000; ``dip.bf16`` only with the
            ``"plain"`` start).
        gutter: pixels the charts are dilated into the gutter.
        start: ``"plain"`` (the paper: the DIP paints the texture from noise, sigmoid output)
            or ``"baked"`` (the points' colors are baked into the atlas first,
            :func:`dhsp_lite.texture.bake.bake_texture`, and the DIP learns a bounded correction
            ``residual_scale * tanh(net)`` on top, zero at step 0), or ``"auto"``: both are fitted
            to the same training points and the one with the smaller error at the held-out points
            is kept (needs ``holdout > 0``; the plain fit is kept at its best check, as the
            correction is). The bake wins on clean, dense colours, the plain DIP on noisy ones
            and on some sparse ones (``docs/TEXTURE_RESULTS.md``).
        residual_scale: largest change the correction can make to a baked color (``"baked"``).
        bake_neighbors: input points averaged per texel by the bake.
        bake_bandwidth: Gaussian width of the bake's weights in mean point spacings
            (0: the nearest point only; None: chosen per input by leave-one-out prediction of
            the points' colours, :func:`dhsp_lite.texture.bake.choose_bandwidth`).
        bake_order: the bake's estimator (:func:`dhsp_lite.texture.bake.local_estimate`): 0, the
            Gaussian-weighted mean of the neighbours' colours; 1, a weighted least-squares plane in
            the texel's tangent plane (local-linear), which turns the colour step between two
            points into a ramp.
        held_error: what the hold-out checks read at the held-out points (the correction's best step, the
            plain DIP's best step, and the ``"auto"`` contest): ``"abs"``, the mean absolute colour error, or
            ``"squared"``, the mean squared one (what a render's PSNR reads).
        residual_support: the correction is weighted by ``exp(-d² / 2 (s h)²)``, d the distance
            from a texel's surface point to the nearest projected input point, h the mean
            point spacing and s this value, so that it fades where no point constrains it
            (None: no fading).
        holdout: share of the points left out of the correction's loss (``"baked"``); the
            correction is kept at the check with the smallest error at those points (every 10
            steps, step 0 included), so it stops where it stops generalising (0: the last step).
        patience: with a hold-out, stop the correction's fit once this many steps have passed
            without a better check (None: always run ``steps``). The kept image is the best check
            either way, so stopping only loses a better check that would have come later.
        correction_steps: steps of the baked start's correction (``"baked"``, ``"auto"``; None:
            ``dip.steps``, as many as the plain DIP). 0 keeps the bake as it is: under ``"auto"``
            the choice is then between the bake and the plain DIP.
        subdivide: the mesh the texture paints is the final mesh Loop-subdivided this many times,
            each vertex then laid onto the points as ``refine_fit`` says
            (:func:`dhsp_lite.texture.refine.refine_mesh`); it becomes the run's mesh. 0: the final
            mesh as it is (the paper). A render puts each colour where the mesh is, so a coarse mesh
            shifts colour edges (``docs/TEXTURE_RESULTS.md``).
        refine_neighbors: input points of each vertex's plane (``subdivide`` > 0); ≥ 3.
        refine_fit: how the subdivided vertices are laid onto the points: ``"plane"``, each onto the
            plane of its ``refine_neighbors`` nearest points; ``"quadric"``, the final quadric pass
            (:func:`dhsp_lite.quadric.quadric_pass`: a quadratic height field of its nearest facing points,
            their number chosen by cross-validation), and no refinement where that pass shuts itself
            (position noise). A plane through points on a curved surface lies inside it.
        refine_min_texels: the refinement runs only if the final mesh's atlas holds at least this many
            chart texels per input point (below it the texels limit the colours, not the mesh); ≥ 0.
        min_coverage: the texture's atlas is made again with smaller charts when its charts cover less
            than this share of the image (:func:`dhsp_lite.prior2d.atlas.make_atlas`; a thin part packs
            badly as one long chart). 0: xatlas's charts as they are (the paper).
        bake_texels: the bake is made on an image larger than ``resolution`` (same uvs) when the charts
            hold fewer than this many texels per input point (:func:`dhsp_lite.texture.bake.bake_side`);
            a DIP (the plain one, a correction) stays at ``resolution``, a correction is upsampled onto the
            larger bake. None: the bake at ``resolution``.
        plain_gate: with ``start="auto"``, the plain DIP is not fitted, and the bake is kept, where the
            bake is larger than ``resolution`` (``bake_texels``: the points hold more than the DIP's image)
            and the points' colour-noise gauge (:func:`dhsp_lite.texture.gauge.color_noise_gauge`, an
            estimate of the colours' noise σ) is below this, on a cloud of at least ``plain_gate_points``
            points. None: ``"auto"`` always fits both.
        plain_gate_points: the fewest input points ``plain_gate`` acts on (on sparser points the plain
            DIP can win with clean colours: the torus at 10k points, o3d_sword at 5k).
        plain_refit: with ``start="auto"``, when the plain DIP wins it is fitted again on all the points
            (same seed, as many steps as its best held-out check) instead of keeping its fit to the points
            not held out (False). Costs one more plain fit where the plain DIP wins.
        mix_refit: with ``start="auto"`` and ``mix_weights``, when a mix wins its plain DIP is fitted again on
            all the points (same seed, as many steps as its best held-out check) before it is mixed with the
            weight the contest chose, instead of mixing the fit to the points not held out (False). Costs one
            more plain fit where a mix wins.
        mix_weights: with ``start="auto"``, the contest also tries the mixes ``w · plain + (1 − w) · bake``
            (the bake with its correction) for each weight w in (0, 1) given here, scored on the same
            held-out points; the best of the bake, the plain DIP and the mixes is kept. Two estimates whose
            errors differ average to one with a smaller squared error than either. None: no mix (the
            contest of two).
        refine_min_points: ... and only if there are at least this many input points per vertex of the
            refined mesh (the planes need points denser than the vertices they place: at 25k points
            and 8,000 refined vertices, 3.1, the refinement helped on 9 of 9 shapes; at 5k, 0.6, it
            moved the render PSNR by −0.3…+0.2 dB and raised the colour error on 3 of 6); ≥ 0.
    """

    resolution: int = 256
    padding: int = 4
    dip: DIPConfig = field(default_factory=DIPConfig)
    gutter: int = 4
    start: str = "plain"
    residual_scale: float = 0.5
    bake_neighbors: int = 8
    bake_bandwidth: float | None = 0.5
    bake_order: int = 0
    held_error: str = "abs"
    residual_support: float | None = None
    holdout: float = 0.0
    patience: int | None = None
    correction_steps: int | None = None
    subdivide: int = 0
    refine_neighbors: int = 10
    refine_fit: str = "plane"
    refine_min_texels: float = 0.5
    refine_min_points: float = 2.0
    min_coverage: float = 0.0
    bake_texels: float | None = None
    plain_gate: float | None = None
    plain_gate_points: int = 20000
    plain_refit: bool = False
    mix_refit: bool = False
    mix_weights: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.mix_weights is not None and (not self.mix_weights or any(not 0 < w < 1 for w in self.mix_weights)):
            raise ValueError(f"mix_weights must be None or weights in (0, 1) (the plain DIP's share), got {self.mix_weights}")
        if self.plain_gate is not None and not self.plain_gate > 0:
            raise ValueError(f"plain_gate must be > 0 (a colour noise sigma) or None, got {self.plain_gate}")
        if self.plain_gate_points < 0:
            raise ValueError(f"plain_gate_points must be >= 0, got {self.plain_gate_points}")
        if not 0.0 <= self.min_coverage < 1.0:
            raise ValueError(f"min_coverage must lie in [0, 1) (a share of the image), got {self.min_coverage}")
        if self.bake_texels is not None and not self.bake_texels > 0:
            raise ValueError(f"bake_texels must be > 0 (texels per point) or None, got {self.bake_texels}")
        if not self.refine_min_points >= 0:
            raise ValueError(f"refine_min_points must be >= 0 (points per vertex), got {self.refine_min_points}")
        if not self.refine_min_texels >= 0:
            raise ValueError(f"refine_min_texels must be >= 0 (texels per point), got {self.refine_min_texels}")
        if not 0 <= self.subdivide <= 3:
            raise ValueError(f"subdivide must lie in 0..3 (each one quadruples the faces), got {self.subdivide}")
        if self.refine_fit not in REFINE_FITS:
            raise ValueError(f"unknown refine_fit {self.refine_fit!r}: choose from {', '.join(REFINE_FITS)}")
        if self.refine_neighbors < 3:
            raise ValueError(f"refine_neighbors must be >= 3 (a plane needs three points), got {self.refine_neighbors}")
        if self.patience is not None and self.patience < 1:
            raise ValueError(f"patience must be >= 1 or None, got {self.patience}")
        if self.correction_steps is not None and self.correction_steps < 0:
            raise ValueError(f"correction_steps must be >= 0 or None, got {self.correction_steps}")
        if self.start not in TEXTURE_STARTS:
            raise ValueError(f"unknown texture start {self.start!r}: choose from {', '.join(TEXTURE_STARTS)}")
        if self.start in ("baked", "auto") and self.dip.bf16:
            raise ValueError(
                f"dip.bf16 applies to the plain texture start only; the {self.start} start's correction runs in float32"
            )
        if self.start == "auto" and not self.holdout > 0:
            raise ValueError("the auto texture start picks between its fits by held-out points: it needs holdout > 0")
        if not self.residual_scale > 0:
            raise ValueError(f"residual_scale must be > 0, got {self.residual_scale}")
        if self.bake_neighbors < 1:
            raise ValueError(f"bake_neighbors must be >= 1, got {self.bake_neighbors}")
        if self.bake_bandwidth is not None and not self.bake_bandwidth >= 0:
            raise ValueError(f"bake_bandwidth must be >= 0 or None, got {self.bake_bandwidth}")
        if self.held_error not in ("abs", "squared"):
            raise ValueError(f"held_error must be 'abs' or 'squared', got {self.held_error!r}")
        if self.bake_order not in (0, 1):
            raise ValueError(f"bake_order must be 0 (weighted mean) or 1 (local-linear), got {self.bake_order}")
        if self.residual_support is not None and not self.residual_support > 0:
            raise ValueError(f"residual_support must be > 0 or None, got {self.residual_support}")
        if not 0 <= self.holdout < 1:
            raise ValueError(f"holdout must lie in [0, 1), got {self.holdout}")


@dataclass(frozen=True)
class Preset:
    """All stage settings of one run.

    Attributes:
        name: ``ci``, ``default`` or ``paper``.
        n_points: input points used (more are subsampled, fewer are kept).
        prior3d: 3D-prior settings.
        prior2d: 2D-prior settings.
        texture: texture settings.
        seed: default random seed.
    """

    name: str
    n_points: int
    prior3d: Prior3DConfig = field(default_factory=Prior3DConfig)
    prior2d: Prior2DConfig = field(default_factory=Prior2DConfig)
    texture: TextureConfig = field(default_factory=TextureConfig)
    seed: int = 0


#: The plain DIP's shares tried by ``default``'s texture contest (``TextureConfig.mix_weights``).
MIX_WEIGHTS: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)


def _presets() -> dict[str, Preset]:
    # Where ci and default depart from the paper (each departure is one ablation row of
    # docs/RESULTS.md): the 3D prior starts from an alpha wrap, which keeps holes and cavities, and
    # (default) its Chamfer scales the samples-to-points term down for clouds sparser than the
    # samples; the 2D step leaves out the seam copies of a vertex that read the dense map more than
    # one mean edge length away; the texture starts from a bake of the points' colours with a DIP
    # correction (default: "auto", the bake or the paper's plain DIP, whichever predicts held-out points
    # better, the bake without its correction, which never beat its own step 0 at held-out points at
    # default and cost a quarter of the stage; ci keeps the bake and its correction: its 40 plain
    # steps beat the bake on 2 of 10 shapes even with colour noise, docs/TEXTURE_RESULTS.md, and would
    # cost ci seconds it does not have).
    # texture.subdivide only at default (for now): the texture paints the final mesh subdivided once and
    # laid onto the points (4,000 -> 16,000 faces), which puts colour edges where they are in a render
    # (docs/TEXTURE_RESULTS.md, 2026-12-19 late); ci's own-mesh texture rows were not rerun with it.
    # texture.refine_fit="quadric" (default 2026-12-25): the subdivided vertices go onto the quadric pass's fits,
    # not planes, which sit inside a curved surface; on the own meshes of 10 shapes at 25k points render PSNR
    # 25.04 -> 25.23 dB (up on 8), above both peers 7 -> 9 of 10, the painted mesh's Chamfer down on 9 of 9
    # refined; with colour noise the colour error +3.6 % (docs/TEXTURE_RESULTS.md, 2026-12-25).
    # texture.bake_texels=3 (default 2026-12-24, ci 2026-12-25): the bake on a larger image where the charts hold
    # under 3 texels per point (400-464² for default's 256² at 25k points): on the own meshes of 10 shapes the colour
    # error fell on 10 of 10 (mean -14.5 %) and the render PSNR rose on 10 of 10 (+0.25 dB). ci's 192² holds about 3
    # per point of its 5k points, so it changes little there: on 40 cases (own and GT geometry, 5k points and colour
    # noise) 26 are the same to the digit, the colour error fell on 11 (o3d_sword, whose charts cover 8 % of the
    # image: 0.82 -> 0.71 x the nearest-point colours on its own mesh) and rose on 3 by at most 0.0006; render
    # PSNR -0.22 ... +1.77 dB, mean +0.04 (docs/TEXTURE_RESULTS.md, 2026-12-25).
    # texture.min_coverage stays off: it only ever changed
    # o3d_sword's atlas (8 % -> 24 % covered), whose render PSNR then fell on 5 of 6 cases
    # (docs/TEXTURE_RESULTS.md, 2026-12-24).
    # texture.plain_gate only at default (2026-12-24): "auto" keeps a larger bake without fitting the plain DIP
    # (about 38 of the stage's 43 s on one thread) on clouds of at least 20,000 points whose colour-noise gauge
    # reads under 0.015. Clean inputs of 10 shapes read 0.000-0.002 at 20k and 25k points, the shared Kinect scan
    # 0.009; with colour noise σ 0.03 they read 0.025-0.056, and there the plain DIP won on 3 of 10 shapes
    # (kc_spot at 0.028). With clean colours the bake won 20 of 20 at 25k points, 10 of 10 at 20k, 9 of 10 at 10k
    # (the torus: the plain DIP's held-out error 0.85 x the bake's) and 16 of 20 at 5k (docs/TEXTURE_RESULTS.md).
    # texture.bake_order=1 at both (2026-12-24, late): the bake fits a weighted least-squares plane in each texel's
    # tangent plane instead of a weighted mean (local-linear; the width choice predicts with it too). Bake only, on
    # the GT geometry of 10 shapes at default: render PSNR +0.35 dB at 5k points, +0.31 at 25k, +0.13 with colour
    # noise, at the same colour error (0.0497 -> 0.0499, 0.0234 -> 0.0234, 0.0551 -> 0.0553); on default's own
    # meshes see docs/TEXTURE_RESULTS.md (2026-12-24, late).
    # texture.mix_weights only at default (2026-12-24, night), where "auto" holds a contest: it also scores
    # w · plain DIP + (1 - w) · bake for w = 0.1 ... 0.9 on the same held-out points and keeps the best of the
    # eleven. On default's own meshes of 10 shapes (the same kept meshes both ways) a mix won on 3 of 10 at 5k
    # points (torus, blob, star: render PSNR +0.36 to +0.39 dB, colour error -3 to -4 %) and on 4 of 10 with
    # colour noise (+0.47 to +0.92 dB), and no case got worse; the 25k clean clouds hold no contest
    # (plain_gate) and are untouched (docs/TEXTURE_RESULTS.md).
    # texture.mix_refit only at default (2026-12-25): where a mix wins, its plain DIP is the one fitted on every
    # point, not the one fitted without the held-out tenth. Of 40 cases (10 shapes, own and GT meshes, 5k points
    # and colour noise) a mix won 20; the colour error fell on 16 of them and the render PSNR rose on 16 (the blob
    # at 5k points on its own mesh 0.1148 -> 0.1086); it costs one more plain fit there, 20-25 s on one thread
    # (docs/TEXTURE_RESULTS.md, 2026-12-25).
    # The dataclass defaults are the paper's.
    # cleanup_steps 25 at default (50 before 2026-12-23): each iteration's fresh 3D cleanup halves its seconds
    # at the same F@1 (11 shapes x clean / 1 % / 2 % / 1k points at seed 0, and 8 cases x 3 seeds: inside the
    # seed spread, docs/BENCH_PIPELINE.md "The cleanups"); ci keeps its 20.
    # chamfer_balance only at default: at ci's 500 faces a 1k-point cloud has more points than the
    # mesh has vertices, nothing to dent, and the balanced fit measured worse (blob, star).
    # denoise_gauge only at default: after the last iteration, on heavy noise only (the cloud's noise
    # gauge ≥ 0.72: ≤ 0.69 at 2 % noise and less, ≥ 0.74 at 5 % on 14 shapes × 3 seeds at 25k points),
    # each vertex to the damped mean of the points within 1.75 σ̂ (quadric-fit σ̂; docs/FINAL_PASS.md). ci's 5k points
    # read the gauge lower (fewer points per ball): not calibrated there, so off.
    robust3d = {"init": "wrap"}
    # final_knn at both: after the last iteration, where the heavy-noise pass did not run, each vertex
    # moves to the mean of its 10 nearest input points when the cloud has ≥ 4 points per vertex (25k
    # and 10k points at default, ci's 5k; not 1k or 300): the networks stop short of the points
    # (docs/FINAL_PASS.md; 30 neighbours collapsed the table at 10k points, 10 did not).
    # final_quadric at both (2026-12-24): last of all, where the heavy-noise pass did not run, each
    # vertex onto a quadric of its nearest points on its side of the surface, sized and gated by a
    # cross-validation on the points (dhsp_lite.quadric). On the grid's kept default meshes (seed 0) it opened
    # on every clean input (25k and 5k points, 22 of 22), stayed shut at 1 % and 2 % noise (30 of 30) and at
    # 300 points, and opened on 1 of 4 at 1k points, where the density gate (2 points per vertex) now keeps it
    # off: F@1 % 99.50 -> 99.65 clean, 98.50 -> 99.46 at 5k points (docs/FINAL_PASS.md). At ci too since the
    # evening of 2026-12-24 (11 shapes, seed 0, the same machine both ways): F@1 % 84.77 -> 89.38 clean (up on
    # 11 of 11), 79.87 -> 82.83 at 1 % noise (ci's coarse mesh lies farther off than the noise: it opened on 5),
    # 63.54 -> 64.56 at 2 % (opened on 1); no case lower.
    robust2d = {"max_move": 1.0, "final_knn": 10, "final_quadric": True}
    return {
        "ci": Preset(
            name="ci",
            n_points=5000,
            prior3d=Prior3DConfig(
                init_faces=500,
                stage_faces=(500, 1500),
                stage_steps=(80, 40),
                channels=32,
                res_blocks=3,
                n_samples=4000,
                watertight_resolution=3000,
                **robust3d,
            ),
            prior2d=Prior2DConfig(
                resolution=64,
                dip=DIPConfig(channels=16, depth=4, steps=40),
                iterations=1,
                cleanup_steps=20,
                subdivide=0,
                **robust2d,
            ),
            texture=TextureConfig(
                resolution=192, dip=DIPConfig(channels=16, depth=4, steps=40, lr=5e-3), start="baked", bake_neighbors=16,
                bake_bandwidth=None, bake_order=1, residual_support=2.0, holdout=0.1, patience=20, bake_texels=3.0,
            ),
        ),
        "default": Preset(
            name="default",
            n_points=25000,
            prior3d=Prior3DConfig(chamfer_balance=1.0, **robust3d),
            prior2d=Prior2DConfig(resolution=128, denoise_gauge=0.72, cleanup_steps=25, wide_knn=30,
                                  **robust2d),
            texture=TextureConfig(
                dip=DIPConfig(steps=120, lr=5e-3), start="auto", bake_neighbors=16, bake_bandwidth=None, bake_order=1,
                residual_support=2.0,
                holdout=0.1, patience=40, correction_steps=0, subdivide=1, refine_fit="quadric", bake_texels=3.0,
                plain_gate=0.015,
                mix_weights=MIX_WEIGHTS, mix_refit=True,
            ),
        ),
        "paper": Preset(
            name="paper",
            n_points=25000,
            prior3d=Prior3DConfig(
                init_faces=4000,
                stage_faces=(4000, 8000, 16000),
                stage_steps=(2000, 2000, 2000),
                channels=64,
                res_blocks=6,
                n_samples=25000,
                watertight_resolution=20000,
            ),
            prior2d=Prior2DConfig(
                resolution=1024,
                padding=8,
                dip=DIPConfig(channels=128, steps=4000),
                iterations=3,
                cleanup_steps=2000,
                subdivide=2,
                residual=False,
                output_scale=1.0,
            ),
            texture=TextureConfig(resolution=1024, padding=8, dip=DIPConfig(channels=128, steps=2000), gutter=8),
        ),
    }


def load_preset(name: str | None = None) -> Preset:
    """Return the preset named ``name``, else the one in ``$DHSP_PRESET``.

    Args:
        name: ``"ci"``, ``"default"`` or ``"paper"``; ``None`` reads the
            environment variable ``DHSP_PRESET`` (``"default"`` when unset).

    Returns:
        The preset.

    Raises:
        ValueError: if the name is not one of the presets.
    """
    if name is None:
        name = os.environ.get(PRESET_ENV, "default").strip() or "default"
    presets = _presets()
    if name not in presets:
        raise ValueError(f"unknown preset {name!r}: choose one of {', '.join(PRESET_NAMES)}")
    return presets[name]


def with_init(preset: Preset, init: str) -> Preset:
    """``preset`` with the 3D prior starting from ``init`` (``"hull"`` or ``"wrap"``).

    The same preset when that is already its start; otherwise :func:`with_changes` with
    ``prior3d.init`` (so the name gains ``[prior3d.init=...]`` and benchmark records stay apart).

    Raises:
        ValueError: on an unknown ``init``.
    """
    if init not in INIT_KINDS:
        raise ValueError(f"unknown init {init!r}: choose from {', '.join(INIT_KINDS)}")
    if init == preset.prior3d.init:
        return preset
    return with_changes(preset, {"prior3d.init": init})


#: The stage configs a change may address (``"prior3d.init"``, ``"prior2d.max_move"``, ...).
_STAGES = ("prior3d", "prior2d", "texture")


def _declared_kind(cfg, path: list[str]) -> str | None:
    """``"int"`` where the setting at ``path`` below ``cfg`` is declared ``int`` or ``int | None``,
    ``"floats"`` where it is a ``tuple[float, ...]`` (or None), else None."""
    for name in path[:-1]:
        cfg = getattr(cfg, name)
    declared = {f.name: f.type for f in fields(cfg)}.get(path[-1])
    declared = declared.replace(" ", "") if isinstance(declared, str) else ""
    if declared in ("int", "int|None"):
        return "int"
    return "floats" if declared in ("tuple[float,...]", "tuple[float,...]|None") else None


def _parse_value(text: str, current, kind: str | None = None):
    """A setting's new value from text, typed like its current value (``none`` for None; a setting that is
    None now parses as its declared ``kind``: ``"int"`` an int, ``"floats"`` a comma-separated tuple of floats)."""
    low = text.strip().lower()
    if low in ("none", "off"):
        return None
    if current is None and kind == "int":
        return int(text)
    if current is None and kind == "floats":
        return tuple(float(x) for x in text.split(",") if x.strip())
    if isinstance(current, bool):
        if low not in ("true", "false", "1", "0", "yes", "no"):
            raise ValueError(f"expected true or false, got {text!r}")
        return low in ("true", "1", "yes")
    if isinstance(current, tuple):
        kind = type(current[0]) if current else float
        return tuple(kind(x) for x in text.split(",") if x.strip())
    if isinstance(current, int):
        return int(text)
    if isinstance(current, float) or current is None:
        try:
            return float(text)
        except ValueError:
            if current is None:
                return text
            raise
    return text


def with_changes(preset: Preset, changes: dict[str, object]) -> Preset:
    """``preset`` with single settings changed: one line per ablation, under a name that says so.

    Example: ``with_changes(load_preset("default"), {"prior3d.init": "hull"})`` is the default with
    the paper's convex-hull start, named ``default[prior3d.init=hull]``. String values are parsed
    to the setting's type (``"none"`` / ``"off"`` for None, ``"1,2"`` for a tuple), so a command
    line ``--set prior2d.max_move=off`` works as well.

    Args:
        preset: the preset to change.
        changes: ``"stage.field" -> value`` with stage one of ``prior3d``, ``prior2d``, ``texture``
            (the DIP of a 2D stage: ``"prior2d.dip.field"``, ``"texture.dip.field"``), or
            ``"n_points"``.

    Returns:
        The changed preset (the configs check the new values when built). A change to the value the
        setting already has is left out of the name (``default[texture.bake_order=1]`` is ``default``);
        with no real change the preset itself.

    Raises:
        ValueError: for an unknown stage or field, or a value the setting refuses.
    """
    if not changes:
        return preset
    stages = {stage: getattr(preset, stage) for stage in _STAGES}
    top: dict[str, object] = {}
    labels = []
    for key, value in changes.items():
        stage, *path = key.split(".")
        if key == "n_points":
            value = int(value)
            if value == preset.n_points:
                continue  # a no-op
            top["n_points"] = value
        elif stage not in stages or not path:
            raise ValueError(
                f"unknown setting {key!r}: use 'prior3d.FIELD', 'prior2d.FIELD', 'prior2d.dip.FIELD', "
                "'texture.FIELD', 'texture.dip.FIELD' or 'n_points'"
            )
        else:
            current = _setting(stages[stage], stage, path)
            if isinstance(value, str):
                value = _parse_value(value, current, _declared_kind(stages[stage], path))
            if value == current:
                continue  # a no-op: not part of the name (the preset is the same)
            stages[stage] = _replaced(stages[stage], path, value)
        shown = ",".join(str(v) for v in value) if isinstance(value, tuple) else value
        labels.append(f"{key}={'none' if shown is None else shown}")
    if not labels:
        return preset
    return replace(preset, name=f"{preset.name}[{';'.join(labels)}]", **stages, **top)


def split_preset_name(name: str) -> tuple[str, dict[str, str]]:
    """The preset and the changes a name made by :func:`with_changes` stands for.

    Example: ``"default[prior3d.init=hull;prior2d.max_move=none]"`` gives ``("default",
    {"prior3d.init": "hull", "prior2d.max_move": "none"})``; a plain name gives no changes.
    """
    base, _, rest = name.partition("[")
    return base, dict(item.split("=", 1) for item in rest.removesuffix("]").split(";") if item)


def preset_from_name(name: str) -> Preset:
    """The preset a (possibly changed) preset name stands for: ``load_preset`` of its base with its
    changes (:func:`split_preset_name`), so ``preset_from_name(with_changes(p, c).name)`` is that preset.

    Raises:
        ValueError: an unknown base preset or setting.
    """
    base, changes = split_preset_name(name)
    return with_changes(load_preset(base), changes)


def _setting(cfg, where: str, path: list[str]):
    """The current value at ``path`` (field names) below the config ``cfg``, checked to be a setting."""
    for name in path:
        names = [f.name for f in fields(cfg)]
        if name not in names:
            hint = ""
            if "dip" in names and name in {f.name for f in fields(cfg.dip)}:
                hint = f" (the DIP's settings are under {where}.dip: {where}.dip.{name})"
            raise ValueError(f"{where} has no setting {name!r}{hint}: choose from {', '.join(names)}")
        cfg, where = getattr(cfg, name), f"{where}.{name}"
    if is_dataclass(cfg):
        raise ValueError(f"{where} is a group of settings: change one of {', '.join(f.name for f in fields(cfg))}")
    return cfg


def _replaced(cfg, path: list[str], value):
    """``cfg`` with the setting at ``path`` set to ``value`` (nested configs rebuilt, hence checked)."""
    head, *rest = path
    return replace(cfg, **{head: _replaced(getattr(cfg, head), rest, value) if rest else value})


#: The settings where ``ci`` / ``default`` depart from the paper's method (not its budget: steps,
#: sizes and point counts are scaled for the CPU and are not listed). Each is one ablation row.
DEPARTURES: tuple[str, ...] = (
    "prior3d.init",
    "prior3d.chamfer_balance",
    "prior2d.max_move",
    "prior2d.denoise_gauge",
    "prior2d.final_knn",
    "prior2d.wide_knn",
    "prior2d.final_quadric",
    "texture.start",
    "texture.subdivide",
)


def paper_choices(preset: Preset) -> dict[str, object]:
    """The paper's value of every :data:`DEPARTURES` setting on which ``preset`` departs from it.

    ``with_changes(preset, {key: value})`` for one item is that departure's ablation (the preset
    with the paper's choice put back); for ``paper`` itself the dict is empty.

    Args:
        preset: any preset.

    Returns:
        ``"stage.field" -> the paper's value``, in :data:`DEPARTURES` order.
    """
    paper = load_preset("paper")
    choices: dict[str, object] = {}
    for key in DEPARTURES:
        path = key.split(".")
        ours, theirs = _setting(preset, "preset", path), _setting(paper, "preset", path)
        if ours != theirs:
            choices[key] = theirs
    return choices


def set_seed(seed: int) -> None:
    """Seed Python, NumPy and PyTorch (CPU and CUDA) and make CPU kernels deterministic.

    Deterministic mode also fills every new uninitialised tensor with NaN (torch's
    ``fill_uninitialized_memory``), a write of each activation buffer before its kernel writes it:
    13.9 % of a profiled 3D-prior step (2,000 faces, one thread) went to those fills. Only a
    program that reads memory it never wrote needs them, so they are switched off, as torch's
    documentation allows for valid programs; the pipeline's results are the same to every digit
    either way (``docs/BENCH_PIPELINE.md``).

    ``torch.use_deterministic_algorithms`` also sets the compiler's (inductor's) flag, and imports
    the compiler to do so: about 1.7 s, a fifth of a ``ci`` run. Nothing here compiles, so the
    kernels' flag is set alone (torch's own call for it) unless the compiler is already loaded.

    Args:
        seed: the seed.
    """
    import torch.utils.deterministic

    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)
    kernels_only = getattr(torch._C, "_set_deterministic_algorithms", None)
    if kernels_only is None or "torch._inductor.config" in sys.modules:
        torch.use_deterministic_algorithms(True, warn_only=True)
    else:
        kernels_only(True, warn_only=True)
    torch.utils.deterministic.fill_uninitialized_memory = False


#: Seconds over which :func:`busy_cores` watches the CPUs.
BUSY_SAMPLE_S = 0.3


def busy_cores(sample_s: float = BUSY_SAMPLE_S) -> float | None:
    """How many CPUs the machine's other work keeps busy now, from ``/proc/stat`` over ``sample_s`` seconds.

    This process sleeps while it watches, so what it sees is everything else. Unlike the load
    average, which trails by about a minute (after a ``pip install`` or a test run it still reads
    0.6-1 on a machine that has gone quiet), it answers for the moment the run starts.

    Args:
        sample_s: the watch, in seconds (> 0).

    Returns:
        Busy CPUs in [0, CPU count], or None where ``/proc/stat`` cannot be read (not Linux).
    """

    def totals() -> tuple[int, int]:  # (all jiffies, idle + iowait) of the "cpu" line
        with open("/proc/stat", encoding="ascii") as stat:
            values = [int(v) for v in stat.readline().split()[1:9]]
        return sum(values), values[3] + values[4]

    try:
        total0, idle0 = totals()
        time.sleep(sample_s)
        total1, idle1 = totals()
    except (OSError, ValueError, IndexError):
        return None
    if total1 <= total0:
        return None
    share = 1.0 - (idle1 - idle0) / (total1 - total0)
    return min(max(share, 0.0), 1.0) * (os.cpu_count() or 1)


def free_cores() -> tuple[int, float]:
    """The cores this process may use and how many CPUs other work keeps busy now.

    Busy CPUs are :func:`busy_cores` where it reads, else the 1-minute load average (0 where unknown).
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    busy = busy_cores()
    if busy is None:
        try:
            busy = os.getloadavg()[0]
        except (AttributeError, OSError):
            busy = 0.0
    return cores, busy


def auto_threads(free: tuple[int, float] | None = None) -> int:
    """Torch CPU threads for the cores that are free now: the usable cores minus the busy ones, at least 1.

    Torch's own default uses every core; on a 2-core machine that is doing anything else its
    threads then wait on each other (measured here: a 3D-prior step 0.30 s with one thread, 0.68-1.02 s
    with two under load). Results on the CPU are exactly repeatable for one thread count; another
    count changes the last bits of the sums and so, after many steps, the result slightly.

    Args:
        free: :func:`free_cores`'s answer when the caller has it (read here when None).
    """
    cores, busy = free_cores() if free is None else free
    return max(1, min(cores, int(cores - busy + 0.5)))


def pick_device(device: str | torch.device = "auto") -> torch.device:
    """Choose the torch device.

    Args:
        device: ``"auto"`` (CUDA when available, else CPU), ``"cpu"``, ``"cuda"``
            or a :class:`torch.device`.

    Returns:
        The device.

    Raises:
        ValueError: if CUDA is asked for but not available, or the name is unknown.
    """
    if isinstance(device, torch.device):
        return device
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r} asked for, but CUDA is not available here")
        return torch.device(device)
    if device == "cpu":
        return torch.device("cpu")
    raise ValueError(f"unknown device {device!r}: use 'auto', 'cpu' or 'cuda'")
