"""Texture from colored points: project to the mesh, fit a DIP, fill the gutter.

The texture is an (H, W, 3) float image in [0, 1] laid out by a
:class:`~dhsp_lite.prior2d.atlas.Atlas` (row 0 at v = 1). Inside the charts it is the
DIP output; the gutter pixels within ``cfg.gutter`` pixels of a chart copy
the color of their nearest chart pixel so that bilinear / mip-mapped reads at
chart borders do not bleed gutter colors.

Two starts (``TextureConfig.start``):

* ``"plain"`` (the paper): a sigmoid DIP paints the whole texture from noise,
  fitted to the colors at the points' uvs.
* ``"baked"``: the points' colors are baked into the atlas first
  (:func:`dhsp_lite.texture.bake.bake_texture`), and a DIP learns a bounded correction
  on top, ``texture = baked + residual_scale * tanh(net(z))``, with the
  network's last layer zero-initialised so that step 0 *is* the baked texture.
* ``"auto"``: both of the above, fitted to the same points; the one that predicts
  the held-out points' colours better is kept (the plain DIP's steps are the price;
  with ``correction_steps = 0`` the bake enters as it is, without a correction). With
  ``TextureConfig.mix_weights`` the contest also scores mixes ``w · plain + (1 − w) · bake`` and
  may keep one: where the two err in different places (the bake in steps between sparse points,
  the plain DIP by smoothing), their mix errs less than either.
  ``TextureConfig.plain_gate`` skips the contest where it is not one: many points (a bake larger than
  the DIP's image, ``plain_gate_points``) with clean colours (:func:`dhsp_lite.texture.gauge.color_noise_gauge`).
  A bake is a local average and keeps
  sharp colour edges of clean scans; under colour noise the plain DIP, which fits
  the image's structure before its noise, denoises far better than any local
  average, and a correction on top of the bake cannot remove the bake's noise.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from scipy import ndimage
from tqdm.auto import tqdm

from dhsp_lite.config import TextureConfig, pick_device
from dhsp_lite.memory import keep_freed_memory
from dhsp_lite.optim import adam
from dhsp_lite.prior2d.atlas import Atlas, chart_mask
from dhsp_lite.prior2d.dip import DIPResult, SkipNet, fit_dip_config, make_input_noise
from dhsp_lite.prior2d.uvmap import points_uv, project_points, sample_map
from dhsp_lite.texture.bake import bake_side, bake_texture
from dhsp_lite.texture.gauge import color_noise_gauge

__all__ = ["ResidualDIPResult", "fill_gutter", "fit_residual_dip", "fit_texture"]

#: Steps between two checks of the held-out error (``TextureConfig.holdout``).
CHECK_EVERY = 10


@dataclass
class ResidualDIPResult(DIPResult):
    """Outcome of :func:`fit_residual_dip`: a :class:`~dhsp_lite.prior2d.dip.DIPResult` and its hold-out checks.

    Attributes:
        best_step: the step whose image is returned (the last one without a hold-out).
        validation: step -> error at the held-out points (``TextureConfig.held_error``; empty without a hold-out).
    """

    best_step: int = 0
    validation: dict[int, float] = field(default_factory=dict)


def fill_gutter(image: np.ndarray, mask: np.ndarray, pixels: int | None = None) -> np.ndarray:
    """Dilate the chart colors outward.

    Every pixel outside ``mask`` whose Euclidean distance (in pixels) to the
    nearest inside pixel is at most ``pixels`` (all outside pixels when
    ``None``) gets the color of that nearest inside pixel
    (``scipy.ndimage.distance_transform_edt`` with ``return_indices``).
    Inside pixels and farther outside pixels are unchanged.

    Args:
        image: (H, W, C) image.
        mask: (H, W) bool, True inside the charts.
        pixels: dilation radius in pixels, or ``None`` for no limit.

    Returns:
        A new (H, W, C) image.

    Raises:
        ValueError: for mismatched shapes, an empty mask or a negative radius.
    """
    image = np.asarray(image)
    mask = np.asarray(mask, dtype=bool)
    if image.ndim != 3 or image.shape[:2] != mask.shape:
        raise ValueError(
            f"image must be (H, W, C) and mask (H, W) of the same size, got {image.shape}, {mask.shape}"
        )
    if not mask.any():
        raise ValueError("the chart mask is empty: nothing to dilate from")
    if pixels is not None and pixels < 0:
        raise ValueError(f"pixels must be >= 0 or None, got {pixels}")
    dist, (ii, jj) = ndimage.distance_transform_edt(~mask, return_indices=True)
    fill = ~mask if pixels is None else (~mask & (dist <= pixels))
    out = image.copy()
    out[fill] = image[ii[fill], jj[fill]]
    return out


def _held_error(image: torch.Tensor, uv: torch.Tensor, values: torch.Tensor, kind: str = "abs") -> float:
    """Mean absolute (``kind="abs"``) or squared (``"squared"``) error of the (C, H, W) ``image`` read at the
    (M, 2) held-out ``uv`` against their (M, C) ``values`` (``TextureConfig.held_error``)."""
    diff = sample_map(image, uv) - values
    return float(torch.mean(diff * diff if kind == "squared" else torch.abs(diff)))


def fit_residual_dip(
    uv: torch.Tensor,
    values: torch.Tensor,
    base: torch.Tensor,
    cfg: TextureConfig,
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: bool = True,
    snapshot_steps: Sequence[int] = (),
    support: torch.Tensor | None = None,
    held: np.ndarray | torch.Tensor | None = None,
) -> ResidualDIPResult:
    """Fit a bounded DIP correction on top of a start image.

    The image is ``base + cfg.residual_scale * support * tanh(net(z + eps))``
    (``support`` defaults to 1): the
    :class:`~dhsp_lite.prior2d.dip.SkipNet` (linear output) has its last 1x1 conv
    zero-initialised, so the image at step 0 equals ``base`` exactly, and no
    step can move a color by more than ``residual_scale``. The loss is the
    mean squared error between the bilinear read of the image at ``uv`` and
    ``values``; z is the fixed input noise of ``cfg.dip`` (``input_noise``, ``input_scale``)
    perturbed every step by fresh noise of std ``cfg.dip.perturb_std``. The returned image is the
    output for the clean z with batch-norm in train mode (the convention of
    :func:`dhsp_lite.prior2d.dip.fit_dip`).

    With ``held`` (a mask of points left out of the loss), every
    :data:`CHECK_EVERY` steps and at the last one the mean absolute error at
    the held-out points is measured, and the image of the best check (step 0,
    the start, included) is returned: the correction stops where it stops
    generalising to points it has not seen, e.g. when it begins to fit colour
    noise. (``base`` should then not have seen them either.)

    Args:
        uv: (N, 2) uvs of the known values.
        values: (N, C) known values.
        base: (C, H, W) start image, H = W = ``cfg.resolution``.
        cfg: sizes, steps, learning rate and ``residual_scale``.
        seed: seed of the weights, z and the perturbations (deterministic on the CPU).
        device: torch device.
        progress: show a tqdm bar.
        snapshot_steps: steps after which to keep a copy of the clean image (0: the start).
        support: optional (H, W) weights in [0, 1] of the correction per pixel (where no point
            constrains the correction, e.g. far from every projected point, it should fade).
        held: optional (N,) bool, the points left out of the loss and used to pick the step.

    Returns:
        The :class:`ResidualDIPResult` (``image`` (C, H, W), ``history``, ``snapshots``,
        ``best_step``, ``validation``).

    Raises:
        ValueError: for mismatched shapes or a resolution the network depth does not allow.
    """
    device = pick_device(device)
    uv = torch.as_tensor(uv, dtype=torch.float32, device=device)
    values = torch.as_tensor(values, dtype=torch.float32, device=device)
    base = torch.as_tensor(base, dtype=torch.float32, device=device)
    res, dip = cfg.resolution, cfg.dip
    if uv.dim() != 2 or uv.shape[1] != 2 or values.dim() != 2 or len(uv) != len(values) or len(uv) == 0:
        raise ValueError(
            f"uv must be (N, 2) and values (N, C) with the same N > 0, got {tuple(uv.shape)}, {tuple(values.shape)}"
        )
    if base.shape != (values.shape[1], res, res):
        raise ValueError(f"base must have shape {(values.shape[1], res, res)}, got {tuple(base.shape)}")
    scale: torch.Tensor | float = cfg.residual_scale
    if support is not None:
        support = torch.as_tensor(support, dtype=torch.float32, device=device)
        if support.shape != (res, res):
            raise ValueError(f"support must have shape {(res, res)}, got {tuple(support.shape)}")
        scale = cfg.residual_scale * support
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = SkipNet(dip.input_channels, values.shape[1], dip.channels, dip.depth, output="linear").to(device)
    net.check_resolution(res, res)
    with torch.no_grad():
        net.head.weight.zero_()
        net.head.bias.zero_()
    gen = torch.Generator(device=device).manual_seed(seed + 1)
    z = make_input_noise(dip.input_channels, res, res, dip.input_noise, dip.input_scale, gen, device)
    opt = adam(net.parameters(), dip.lr)

    def compose(x: torch.Tensor) -> torch.Tensor:
        return base + scale * torch.tanh(net(x)[0])

    def clean_image() -> torch.Tensor:
        net.train()
        with torch.no_grad():
            return compose(z).detach().clone()

    train_uv, train_values = uv, values
    held_uv = held_values = None
    if held is not None:
        held = torch.as_tensor(np.asarray(held, dtype=bool), device=device)
        if held.shape != (len(uv),) or held.all():
            raise ValueError(f"held must be an (N,) bool mask that keeps some points, got {tuple(held.shape)}")
        if held.any():
            held_uv, held_values = uv[held], values[held]
            train_uv, train_values = uv[~held], values[~held]

    wanted = {int(s) for s in snapshot_steps}
    snapshots: dict[int, torch.Tensor] = {0: base.clone()} if 0 in wanted else {}
    history: list[float] = []
    validation: dict[int, float] = {0: _held_error(base, held_uv, held_values, cfg.held_error)} if held_uv is not None else {}
    best_step, best_image = 0, base.clone()
    net.train()
    keep_freed_memory()  # each step's tensors reuse the last step's memory (no page faults)
    for step in tqdm(range(1, dip.steps + 1), disable=not progress, desc="texture", leave=False):
        opt.zero_grad(set_to_none=True)
        zin = z + dip.perturb_std * torch.randn(z.shape, generator=gen, device=device) if dip.perturb_std > 0 else z
        loss = F.mse_loss(sample_map(compose(zin), uv if held_uv is None else train_uv),
                          values if held_uv is None else train_values)  # fmt: skip
        loss.backward()
        opt.step()
        history.append(float(loss.detach()))
        check = held_uv is not None and (step % CHECK_EVERY == 0 or step == dip.steps)
        if step in wanted or check or (held_uv is None and step == dip.steps):
            img = clean_image()
            if step in wanted:
                snapshots[step] = img
            if check:
                validation[step] = _held_error(img, held_uv, held_values, cfg.held_error)
                if validation[step] < validation[best_step]:
                    best_step, best_image = step, img
                elif cfg.patience is not None and step - best_step >= cfg.patience:
                    break  # no better check for `patience` steps: the correction has stopped generalising
            elif held_uv is None and step == dip.steps:
                best_step, best_image = step, img
    return ResidualDIPResult(
        image=best_image, history=history, snapshots=snapshots, net=net, noise=z, best_step=best_step,
        validation=validation,
    )


def fit_texture(
    mesh_vertices: np.ndarray,
    mesh_faces: np.ndarray,
    atlas: Atlas,
    points: np.ndarray,
    colors: np.ndarray,
    cfg: TextureConfig,
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: bool = True,
) -> tuple[np.ndarray, dict]:
    """Fit a texture to colored points.

    Steps: nearest surface point of every point -> sub-pixel uv -> DIP fitted
    to the colors at those uvs -> image -> :func:`fill_gutter` over
    ``cfg.gutter`` pixels beyond the chart mask. With ``cfg.start == "plain"``
    the DIP has a sigmoid output and starts from noise (the paper); with
    ``"baked"`` the colors are first baked into the atlas
    (:func:`dhsp_lite.texture.bake.bake_texture`, gutter filled) and the DIP fits a
    bounded correction on top (:func:`fit_residual_dip`), faded with
    ``cfg.residual_support`` where no projected point lies near a texel:
    with 0 steps (``cfg.correction_steps``, else ``cfg.dip.steps``) the result is the baked texture
    itself. With ``"auto"`` both are fitted to the points not held out and the one with the smaller
    held-out error is kept (or, with ``cfg.mix_weights``, the mix ``w · plain + (1 − w) · bake`` of the
    weight with the smallest held-out error, where it beats both; the plain DIP enters as fitted without
    the held-out points, its gutter filled and resized to the bake's side), unless ``cfg.plain_gate``
    leaves the plain DIP out: a bake larger than ``cfg.resolution`` of at least ``cfg.plain_gate_points``
    points whose colour-noise gauge is below the gate is kept without a contest. With ``cfg.plain_refit`` a
    winning plain DIP, and with ``cfg.mix_refit`` a winning mix's plain part, is fitted again on all the points
    for as many steps as its best held-out check.

    Args:
        mesh_vertices: (V, 3) mesh vertices.
        mesh_faces: (F, 3) mesh faces.
        atlas: atlas of the mesh at ``cfg.resolution``.
        points: (N, 3) point positions.
        colors: (N, 3) point colors in [0, 1].
        cfg: texture settings (resolution, network size, steps, gutter).
        seed: seed of the DIP.
        device: torch device.
        progress: show a progress bar.

    Returns:
        texture: (S, S, 3) float32 image in [0, 1]: S = ``cfg.resolution``, or the bake's larger side
            (``cfg.bake_texels``) when a bake is kept (its uvs are the atlas's, which are in [0, 1]).
        info: ``history`` (loss per step), ``uv`` (N, 2) point uvs,
            ``distance`` (N,) point-to-surface distances, ``mask`` (H, W)
            chart mask, ``raw`` (H, W, 3) DIP output before the gutter fill,
            ``baked`` (H, W, 3) the start image, ``bandwidth`` the bake's kernel width
            in point spacings, ``best_step`` the step of the returned fit (``"baked"`` /
            ``"auto"``, else None), ``start`` the start whose fit was kept (``"mix"``: a mix of both) and
            ``validation`` (``"auto"``) the held-out error of each start's kept fit (``"baked"``, ``"plain"``,
            and with ``cfg.mix_weights`` ``"mix"``, the best mix's), ``mix_weight`` the plain DIP's share of
            the kept mix (else None), ``plain_step`` the held-out plain DIP's best check where the ``auto``
            contest fitted it (else None), ``color_gauge`` the
            points' colour-noise gauge where ``cfg.plain_gate`` read it (else None) and ``plain_skipped``
            whether the plain DIP was left out by that gate.

    Raises:
        ValueError: for mismatched inputs or an atlas at another resolution.
    """
    points = np.asarray(points, dtype=np.float64)
    colors = np.asarray(colors, dtype=np.float64)
    if colors.shape != points.shape or points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points and colors must both be (N, 3), got {points.shape} and {colors.shape}")
    if colors.min() < 0 or colors.max() > 1:
        raise ValueError("colors must lie in [0, 1]")
    if atlas.resolution != cfg.resolution:
        raise ValueError(f"atlas resolution {atlas.resolution} differs from cfg.resolution {cfg.resolution}")
    projection = project_points(mesh_vertices, mesh_faces, points)
    face_index, bary, closest = projection
    uv = points_uv(atlas, face_index, bary)
    uv_t = torch.as_tensor(uv, dtype=torch.float32)
    colors_t = torch.as_tensor(colors, dtype=torch.float32)
    baked = bandwidth = gauge = mix_weight = plain_step = None
    plain_skipped = False
    validation: dict[str, float] = {}
    start_used = cfg.start
    if cfg.start in ("baked", "auto"):
        fit_cfg = cfg  # the correction's fit: cfg.correction_steps steps (None: dip.steps)
        if cfg.correction_steps is not None:
            fit_cfg = dataclasses.replace(cfg, dip=dataclasses.replace(cfg.dip, steps=cfg.correction_steps))
        side = bake_side(atlas, len(points), cfg.bake_texels)  # the bake's image side (>= cfg.resolution)
        if (cfg.start == "auto" and cfg.plain_gate is not None and side > cfg.resolution
                and len(points) >= cfg.plain_gate_points):
            gauge = color_noise_gauge(points, colors)
            plain_skipped = gauge < cfg.plain_gate  # dense points, clean colours: the bake, no plain DIP
        held = np.zeros(len(points), dtype=bool)
        n_held = int(round(cfg.holdout * len(points)))
        fits = fit_cfg.dip.steps > 0 or (cfg.start == "auto" and cfg.dip.steps > 0 and not plain_skipped)
        if fits and 0 < n_held < len(points):
            held[np.random.default_rng(seed + 2).choice(len(points), n_held, replace=False)] = True
        bake_atlas = atlas if side == cfg.resolution else Atlas(atlas.vmapping, atlas.faces, atlas.uv, side)
        bake = bake_texture(
            mesh_vertices, mesh_faces, bake_atlas, points, colors, cfg.bake_neighbors, cfg.bake_bandwidth, projection,
            cfg.bake_order,
        )
        mask = bake.mask
        baked = fill_gutter(bake.image, mask, None).astype(np.float32)
        bandwidth = bake.bandwidth
        start = baked
        if held.any():  # the correction's start must not have seen the held-out points
            keep = ~held
            train_bake = bake_texture(
                mesh_vertices, mesh_faces, bake_atlas, points[keep], colors[keep], cfg.bake_neighbors, bake.bandwidth,
                (face_index[keep], bary[keep], closest[keep]), cfg.bake_order,
            )
            start = fill_gutter(train_bake.image, mask, None).astype(np.float32)
        start_t = torch.as_tensor(start).permute(2, 0, 1)
        support = None
        if cfg.residual_support is not None:
            near = fill_gutter(bake.distance[..., None], mask, None)[..., 0]
            support = torch.as_tensor(np.exp(-0.5 * (near / (cfg.residual_support * bake.spacing)) ** 2))
        fit_start, fit_support = start_t, support
        if side != cfg.resolution:  # the correction is fitted at cfg.resolution, on the bake averaged down
            fit_start = F.adaptive_avg_pool2d(start_t[None], cfg.resolution)[0]
            if support is not None:
                fit_support = F.adaptive_avg_pool2d(support[None, None].float(), cfg.resolution)[0, 0]
        result = fit_residual_dip(
            uv_t, colors_t, fit_start, fit_cfg, seed=seed, device=device,
            progress=progress, support=fit_support, held=held if held.any() else None,
        )
        # The correction found against the training bake, added to the bake of all points.
        correction = result.image - fit_start.to(result.image.device)
        if side != cfg.resolution:
            correction = F.interpolate(correction[None], size=(side, side), mode="bilinear", align_corners=False)[0]
        result.image = torch.as_tensor(baked).permute(2, 0, 1).to(correction.device) + correction
        start_used = "baked"
        if cfg.start == "auto" and held.any() and not plain_skipped:
            # the held-out points, and the bake's image as fitted without them (at the bake's side)
            held_t = torch.as_tensor(held)
            held_uv, held_colors = uv_t[held_t].to(correction.device), colors_t[held_t].to(correction.device)
            held_image = start_t.to(correction.device) + correction
            if side == cfg.resolution:
                validation["baked"] = result.validation[result.best_step]
            else:  # the kept image is the larger one: score it, not the fit's
                validation["baked"] = _held_error(held_image, held_uv, held_colors, cfg.held_error)
            plain, validation["plain"], plain_step = _fit_plain_held(uv_t, colors_t, held, cfg, seed, device, progress)
            plain_side = None
            if cfg.mix_weights is not None:  # w · plain + (1 - w) · bake, both read as fitted without the held-out points
                plain_side = _plain_on_bake(plain.image, atlas, side).to(correction.device)
                mixes = {w: _held_error(w * plain_side + (1 - w) * held_image, held_uv, held_colors, cfg.held_error)
                         for w in cfg.mix_weights}
                mix_weight = min(mixes, key=lambda w: (mixes[w], w))
                validation["mix"] = mixes[mix_weight]
            if mix_weight is not None and validation["mix"] < min(validation["plain"], validation["baked"]):
                if cfg.mix_refit:  # the mix's plain part, fitted to every point
                    plain_all = _refit_plain(uv_t, colors_t, cfg, plain_step, seed, device, progress)
                    plain_side = _plain_on_bake(plain_all.image, atlas, side).to(correction.device)
                result.image = mix_weight * plain_side + (1 - mix_weight) * result.image
                start_used = "mix"
            elif validation["plain"] < validation["baked"]:
                mask, start_used = chart_mask(atlas), "plain"
                if cfg.plain_refit:  # the winner, fitted to every point
                    plain = _refit_plain(uv_t, colors_t, cfg, plain_step, seed, device, progress)
                result = plain
                result.best_step = plain_step
    else:
        mask = chart_mask(atlas)
        result = fit_dip_config(uv_t, colors_t, cfg, output="sigmoid", seed=seed, device=device, progress=progress)
    raw = result.image.detach().cpu().permute(1, 2, 0).numpy().astype(np.float32)
    texture = np.clip(fill_gutter(raw, mask, cfg.gutter), 0.0, 1.0)
    info = {
        "history": result.history,
        "uv": uv,
        "distance": np.linalg.norm(points - closest, axis=1),
        "mask": mask,
        "raw": raw,
        "baked": baked,
        "bandwidth": bandwidth,
        "best_step": getattr(result, "best_step", None),
        "start": start_used,
        "validation": validation,
        "color_gauge": gauge,
        "plain_skipped": plain_skipped,
        "mix_weight": mix_weight if start_used == "mix" else None,
        "plain_step": plain_step,
    }
    return texture, info


def _refit_plain(
    uv: torch.Tensor, colors: torch.Tensor, cfg: TextureConfig, steps: int, seed: int, device: torch.device,
    progress: bool,
) -> DIPResult:
    """The plain DIP fitted to every point for ``steps`` steps (the first ``steps`` of the plain start, same seed).

    Args:
        uv: (N, 2) the points' sub-pixel uvs.
        colors: (N, 3) their colours in [0, 1].
        cfg: the texture settings (its ``dip`` with ``steps`` replaced).
        steps: the held-out fit's best check.
        seed: the plain start's seed (the held-out fit's).
        device: where to fit.
        progress: show a progress bar.

    Returns:
        The fit (``image`` (3, R, R)).
    """
    refit = dataclasses.replace(cfg, dip=dataclasses.replace(cfg.dip, steps=steps))
    return fit_dip_config(uv, colors, refit, output="sigmoid", seed=seed, device=device, progress=progress)


def _plain_on_bake(image: torch.Tensor, atlas: Atlas, side: int) -> torch.Tensor:
    """The plain DIP's (3, R, R) ``image`` with its gutter filled, bilinearly resized to the bake's (3, side, side)."""
    filled = fill_gutter(image.detach().cpu().permute(1, 2, 0).numpy(), chart_mask(atlas), None)
    out = torch.as_tensor(filled, dtype=torch.float32).permute(2, 0, 1)
    if side != out.shape[-1]:
        out = F.interpolate(out[None], size=(side, side), mode="bilinear", align_corners=False)[0]
    return out


def _fit_plain_held(
    uv: torch.Tensor,
    colors: torch.Tensor,
    held: np.ndarray,
    cfg: TextureConfig,
    seed: int,
    device: str | torch.device,
    progress: bool,
) -> tuple[ResidualDIPResult, float, int]:
    """The paper's plain DIP fitted to the points not held out, kept at its best held-out check.

    Args:
        uv: (N, 2) point uvs.
        colors: (N, 3) point colors.
        held: (N,) bool, the held-out points (some, not all).
        cfg: texture settings (``dip`` sizes, steps and learning rate).
        seed: seed of the DIP.
        device: torch device.
        progress: show a progress bar.

    Returns:
        The result (``image`` the best check's, (3, H, W)), its held-out error (``cfg.held_error``) and
        its step (checks every :data:`CHECK_EVERY` steps and at the last one).
    """
    held_t = torch.as_tensor(held)
    checks = sorted({*range(CHECK_EVERY, cfg.dip.steps + 1, CHECK_EVERY), cfg.dip.steps} - {0})
    result = fit_dip_config(
        uv[~held_t], colors[~held_t], cfg, output="sigmoid", seed=seed, device=device, progress=progress,
        snapshot_steps=checks,
    )
    held_uv, held_colors = uv[held_t].to(result.image.device), colors[held_t].to(result.image.device)
    errors = {step: _held_error(img, held_uv, held_colors, cfg.held_error) for step, img in result.snapshots.items()}
    best = min(errors, key=lambda step: (errors[step], step))
    out = ResidualDIPResult(
        image=result.snapshots[best], history=result.history, snapshots=result.snapshots, net=result.net,
        noise=result.noise, best_step=best, validation=errors,
    )
    return out, errors[best], best
