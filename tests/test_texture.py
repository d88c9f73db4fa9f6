"""Tests of dhsp_lite.texture.fit: gutter dilation and the texture fit."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree

from dhsp_lite.config import DIPConfig, TextureConfig, load_preset
from dhsp_lite.prior2d.atlas import make_atlas
from dhsp_lite.prior2d.uvmap import points_uv, project_points, sample_map
from dhsp_lite.texture.bake import bake_side, bake_texture, texel_density
from dhsp_lite.texture.fit import fill_gutter, fit_residual_dip, fit_texture

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_fill_gutter_copies_nearest_chart_color() -> None:
    rng = np.random.default_rng(0)
    h, w, radius = 40, 50, 3
    image = rng.random((h, w, 3))
    yy, xx = np.mgrid[0:h, 0:w]
    mask = ((yy - 12) ** 2 + (xx - 15) ** 2 < 64) | ((yy > 28) & (xx > 35))
    out = fill_gutter(image, mask, pixels=radius)
    assert out.shape == image.shape
    np.testing.assert_array_equal(out[mask], image[mask])  # charts unchanged
    inside = np.stack(np.nonzero(mask), 1)
    outside = np.stack(np.nonzero(~mask), 1)
    dist, _ = cKDTree(inside).query(outside)
    near = dist <= radius
    # Every filled pixel took the color of an inside pixel at the minimum distance (ties allowed).
    colors = {tuple(image[i, j]): (i, j) for i, j in inside}
    for (oy, ox), d in zip(outside[near], dist[near], strict=True):
        src = colors.get(tuple(out[oy, ox]))
        assert src is not None and np.hypot(src[0] - oy, src[1] - ox) == pytest.approx(d)
    far = outside[~near]
    np.testing.assert_array_equal(out[far[:, 0], far[:, 1]], image[far[:, 0], far[:, 1]])
    full = fill_gutter(image, mask, pixels=None)
    assert all(tuple(c) in colors for c in full.reshape(-1, 3))
    with pytest.raises(ValueError):
        fill_gutter(image, np.zeros((h, w), bool))


def _color(p: np.ndarray) -> np.ndarray:
    """A smooth color field on the unit sphere, within [0.15, 0.85]."""
    return 0.5 + 0.35 * np.stack([np.sin(2 * p[:, 0]), p[:, 1] * p[:, 2], np.cos(1.5 * p[:, 2] + p[:, 0])], 1)


def test_fit_texture_reproduces_smooth_colors() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=3)
    cfg = TextureConfig(resolution=64, padding=2, dip=DIPConfig(channels=16, depth=4, steps=120), gutter=2)
    atlas = make_atlas(mesh.vertices, mesh.faces, cfg.resolution, cfg.padding)
    points, _ = trimesh.sample.sample_surface(mesh, 3000, seed=0)
    colors = np.clip(_color(points), 0, 1)
    texture, info = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, cfg, seed=0, progress=False)
    assert texture.shape == (64, 64, 3) and texture.min() >= 0 and texture.max() <= 1
    assert info["distance"].max() < 1e-6 and len(info["history"]) == cfg.dip.steps
    # Held-out surface points: read the texture at their uv, compare with the color field.
    test_pts, _ = trimesh.sample.sample_surface(mesh, 1000, seed=1)
    fid, bary, _ = project_points(mesh.vertices, mesh.faces, test_pts)
    uv = torch.as_tensor(points_uv(atlas, fid, bary), dtype=torch.float32)
    got = sample_map(torch.as_tensor(texture).permute(2, 0, 1), uv).numpy()
    err = np.abs(got - np.clip(_color(test_pts), 0, 1))
    # Measured mean 0.0095, 95th percentile 0.026; the field's own std is 0.09-0.27 per channel.
    assert err.mean() < 0.03 and np.quantile(err, 0.95) < 0.08
    # Gutter: pixels next to the charts copy chart colors; chart pixels keep the DIP output.
    mask = info["mask"]
    np.testing.assert_array_equal(texture[mask], np.clip(info["raw"][mask], 0, 1))
    with pytest.raises(ValueError, match="resolution"):
        fit_texture(
            mesh.vertices, mesh.faces, atlas, points, colors, TextureConfig(resolution=128), progress=False
        )


def test_baked_start_is_the_bake_at_step_zero_and_stays_within_the_bound() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=3)
    points, _ = trimesh.sample.sample_surface(mesh, 3000, seed=0)
    colors = np.clip(_color(points), 0, 1)
    cfg = TextureConfig(resolution=64, padding=2, dip=DIPConfig(channels=16, depth=4, steps=0), gutter=2, start="baked")
    atlas = make_atlas(mesh.vertices, mesh.faces, cfg.resolution, cfg.padding)
    texture, info = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, cfg, seed=0, progress=False)
    bake = bake_texture(mesh.vertices, mesh.faces, atlas, points, colors, cfg.bake_neighbors, cfg.bake_bandwidth)
    mask = info["mask"]
    np.testing.assert_array_equal(mask, bake.mask)
    np.testing.assert_array_equal(texture[mask], bake.image[mask].astype(np.float32))  # step 0 is the bake
    assert info["history"] == []
    # With steps, the DIP moves every pixel by at most residual_scale and lowers the loss at the points.
    cfg = replace(cfg, dip=replace(cfg.dip, steps=30), residual_scale=0.05)
    _, info2 = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, cfg, seed=0, progress=False)
    assert np.abs(info2["raw"] - info["baked"]).max() <= 0.05 + 1e-6
    assert np.abs(info2["raw"] - info["baked"]).max() > 1e-4  # it did move
    assert len(info2["history"]) == 30 and info2["history"][-1] < info2["history"][0]
    # fit_residual_dip on its own: snapshot 0 and a 0-step fit return the base unchanged.
    base = torch.rand(3, 64, 64)
    uv = torch.rand(50, 2)
    res = fit_residual_dip(uv, torch.rand(50, 3), base, replace(cfg, dip=replace(cfg.dip, steps=2)), progress=False, snapshot_steps=(0,))
    torch.testing.assert_close(res.snapshots[0], base)
    with pytest.raises(ValueError, match="base"):
        fit_residual_dip(uv, torch.rand(50, 3), base[:, :32], cfg, progress=False)


def test_correction_fades_where_no_point_projects() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=3)
    points, _ = trimesh.sample.sample_surface(mesh, 4000, seed=0)
    points = points[points[:, 2] > 0.3]  # only the top of the sphere is scanned
    colors = np.clip(_color(points), 0, 1)
    cfg = TextureConfig(resolution=64, padding=2, dip=DIPConfig(channels=16, depth=4, steps=30), gutter=2, start="baked",
                        residual_support=2.0)  # fmt: skip
    atlas = make_atlas(mesh.vertices, mesh.faces, cfg.resolution, cfg.padding)
    _, info = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, cfg, seed=0, progress=False)
    bake = bake_texture(mesh.vertices, mesh.faces, atlas, points, colors, cfg.bake_neighbors, cfg.bake_bandwidth)
    change = np.abs(info["raw"] - info["baked"]).max(axis=2)
    far = bake.mask & (bake.distance > 6 * bake.spacing)  # support below exp(-4.5)
    near = bake.mask & (bake.distance < bake.spacing)
    assert far.sum() > 100 and near.sum() > 100
    assert change[far].max() <= cfg.residual_scale * np.exp(-4.5) + 1e-6
    assert change[near].mean() > 20 * change[far].mean()  # it does correct where the points are
    with pytest.raises(ValueError, match="residual_support"):
        TextureConfig(residual_support=0.0)


def test_holdout_returns_the_best_checked_step() -> None:
    torch.manual_seed(0)
    base = torch.full((3, 64, 64), 0.5)
    uv = torch.rand(400, 2)
    values = (0.5 + 0.2 * torch.randn(400, 3)).clamp(0, 1)  # pure noise around the start: nothing to learn
    held = np.zeros(400, dtype=bool)
    held[:80] = True
    cfg = TextureConfig(resolution=64, dip=DIPConfig(channels=16, depth=4, steps=35), start="baked", holdout=0.2)
    res = fit_residual_dip(uv, values, base, cfg, progress=False, held=held, snapshot_steps=(10, 20, 30, 35))
    assert sorted(res.validation) == [0, 10, 20, 30, 35]
    assert res.best_step == min(res.validation, key=res.validation.get)
    expected = base if res.best_step == 0 else res.snapshots[res.best_step]
    torch.testing.assert_close(res.image, expected)
    # The loss only saw the 320 training points: it fell, while the held-out error did not improve on the start.
    assert res.history[-1] < res.history[0] and res.validation[35] >= res.validation[0] - 1e-3
    with pytest.raises(ValueError, match="held"):
        fit_residual_dip(uv, values, base, cfg, progress=False, held=np.ones(400, dtype=bool))
    with pytest.raises(ValueError, match="holdout"):
        TextureConfig(holdout=1.0)


def test_texture_config_checks_and_the_paper_preset() -> None:
    with pytest.raises(ValueError, match="start"):
        TextureConfig(start="noise")
    with pytest.raises(ValueError, match="residual_scale"):
        TextureConfig(residual_scale=0.0)
    with pytest.raises(ValueError, match="bake_neighbors"):
        TextureConfig(bake_neighbors=0)
    with pytest.raises(ValueError, match="bake_bandwidth"):
        TextureConfig(bake_bandwidth=-0.5)
    paper = load_preset("paper").texture  # the paper's plain DIP from noise, its settings unchanged
    assert (paper.start, paper.resolution, paper.padding, paper.dip.channels, paper.dip.depth, paper.dip.steps, paper.dip.lr,
            paper.gutter) == ("plain", 1024, 8, 128, 5, 2000, 1e-2, 8)  # fmt: skip


def test_ci_texture_beats_the_nearest_point_colours_on_a_data_gen_shape() -> None:
    """At the ``ci`` preset as it is, on the star's own (decimated) geometry and 5k points."""
    from data_gen import make_shape, sample_colored_points
    from dhsp_lite.evaluation.render import color_error
    from dhsp_lite.export import textured_mesh
    from dhsp_lite.prior3d.remesh import decimate
    from dhsp_lite.texture.vertex_color import nearest_point_colors, vertex_colored_mesh

    preset = load_preset("ci")
    cfg = preset.texture
    gt = make_shape("star")
    cloud = sample_colored_points(gt, preset.n_points, seed=0)
    merged = gt.copy()
    merged.merge_vertices(merge_tex=True, merge_norm=True)
    v, f = decimate(merged.vertices, merged.faces, preset.prior3d.stage_faces[-1])
    v, f = np.ascontiguousarray(v), np.ascontiguousarray(f)
    atlas = make_atlas(v, f, cfg.resolution, cfg.padding)
    texture, _ = fit_texture(v, f, atlas, cloud.points, cloud.colors, cfg, seed=0, progress=False)
    tex_err = color_error(textured_mesh(v, f, atlas.vmapping, atlas.faces, atlas.uv, texture), gt)["mae"]
    base_err = color_error(vertex_colored_mesh(v, f, nearest_point_colors(v, cloud.points, cloud.colors)), gt)["mae"]
    # The target: at most 0.8x the baseline's error on the same mesh.
    assert tex_err <= 0.8 * base_err, (tex_err, base_err)


def test_patience_stops_the_correction_and_keeps_its_best_check() -> None:
    torch.manual_seed(0)
    base = torch.full((3, 64, 64), 0.5)
    uv = torch.rand(400, 2)
    values = (0.5 + 0.2 * torch.randn(400, 3)).clamp(0, 1)  # nothing to learn: the best check stays early
    held = np.zeros(400, dtype=bool)
    held[:80] = True
    full_cfg = TextureConfig(resolution=64, dip=DIPConfig(channels=16, depth=4, steps=80), start="baked", holdout=0.2)
    full = fit_residual_dip(uv, values, base, full_cfg, progress=False, held=held)
    stopped = fit_residual_dip(uv, values, base, replace(full_cfg, patience=20), progress=False, held=held)
    assert full.best_step <= 30, "the test needs a case whose best check comes early"
    last = max(stopped.validation)
    assert last == full.best_step + 20 and len(stopped.history) == last < len(full.history)
    assert stopped.best_step == full.best_step  # the same steps up to the stop: the same best image
    torch.testing.assert_close(stopped.image, full.image)
    with pytest.raises(ValueError, match="patience"):
        TextureConfig(patience=0)


def test_auto_start_keeps_the_bake_on_sharp_colours_and_the_plain_dip_on_noise() -> None:
    mesh = trimesh.creation.icosphere(2)
    points, _ = trimesh.sample.sample_surface(mesh, 2000, seed=0)
    cfg = TextureConfig(resolution=64, dip=DIPConfig(channels=8, depth=4, steps=60, lr=5e-3), start="auto",
                        bake_neighbors=1, bake_bandwidth=0.0, holdout=0.2)  # fmt: skip
    atlas = make_atlas(mesh.vertices, mesh.faces, cfg.resolution, cfg.padding)
    # Sharp, clean colours: the bake (here the nearest point's colour) predicts unseen points better.
    sharp = np.where(points[:, :1] > 0, 0.8, 0.2) * np.ones((1, 3))
    image, info = fit_texture(mesh.vertices, mesh.faces, atlas, points, sharp, cfg, progress=False)
    assert info["start"] == "baked" and info["validation"]["baked"] < info["validation"]["plain"]
    baked_only, _ = fit_texture(mesh.vertices, mesh.faces, atlas, points, sharp, replace(cfg, start="baked"), progress=False)
    np.testing.assert_array_equal(image, baked_only)  # the auto start changed nothing but the choice
    # One flat colour under strong noise: a nearest-point bake keeps every point's noise, the plain DIP averages it.
    noisy = np.clip(0.5 + 0.2 * np.random.default_rng(0).standard_normal(points.shape), 0, 1)
    image, info = fit_texture(mesh.vertices, mesh.faces, atlas, points, noisy, cfg, progress=False)
    assert info["start"] == "plain" and info["validation"]["plain"] < 0.9 * info["validation"]["baked"]
    baked_only, _ = fit_texture(mesh.vertices, mesh.faces, atlas, points, noisy, replace(cfg, start="baked"), progress=False)
    inside = info["mask"]
    assert np.abs(image[inside] - 0.5).mean() < 0.5 * np.abs(baked_only[inside] - 0.5).mean()
    with pytest.raises(ValueError, match="holdout"):
        TextureConfig(start="auto", holdout=0.0)


def test_correction_steps_zero_enters_the_bake_itself_and_keeps_the_plain_fit() -> None:
    mesh = trimesh.creation.icosphere(2)
    points, _ = trimesh.sample.sample_surface(mesh, 2000, seed=0)
    colors = np.clip(0.5 + 0.3 * points + 0.1 * np.random.default_rng(1).standard_normal(points.shape), 0, 1)
    cfg = TextureConfig(resolution=64, dip=DIPConfig(channels=8, depth=4, steps=30, lr=5e-3), start="auto",
                        holdout=0.2, correction_steps=0)  # fmt: skip
    atlas = make_atlas(mesh.vertices, mesh.faces, cfg.resolution, cfg.padding)
    _, bare = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, cfg, progress=False)
    _, full = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, replace(cfg, correction_steps=None),
                          progress=False)  # fmt: skip
    # the plain fit is the same fit; the bare bake is the full correction's step-0 check, which the
    # correction keeps unless a later check beats it
    assert bare["validation"]["plain"] == full["validation"]["plain"]
    assert bare["best_step"] == 0 or bare["start"] == "plain"
    if full["best_step"] == 0:
        assert bare["validation"]["baked"] == full["validation"]["baked"]
    else:
        assert bare["validation"]["baked"] > full["validation"]["baked"]
    baked, info = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, replace(cfg, start="baked"),
                              progress=False)  # fmt: skip
    assert info["best_step"] == 0 and info["history"] == []
    np.testing.assert_array_equal(info["raw"], info["baked"])  # no step taken: the texture is the bake of all points
    with pytest.raises(ValueError, match="correction_steps"):
        TextureConfig(correction_steps=-1)


def test_a_larger_bake_keeps_the_uvs_and_predicts_the_points_better() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=3)
    points, _ = trimesh.sample.sample_surface(mesh, 6000, seed=0)
    stripes = (np.sin(9 * points[:, 0]) > 0).astype(float)  # sharp colour edges, so texels matter
    colors = np.clip(np.stack([stripes, 0.5 + 0.3 * points[:, 1], 1 - stripes], 1), 0, 1)
    cfg = TextureConfig(resolution=64, padding=2, dip=DIPConfig(channels=8, depth=4, steps=0), gutter=2, start="baked",
                        bake_bandwidth=0.25)  # fmt: skip
    atlas = make_atlas(mesh.vertices, mesh.faces, cfg.resolution, cfg.padding)
    have = texel_density(atlas, len(points))["texels_per_point"]
    assert have < 1.0  # 64² is too small for 6k points: the case the option is for
    assert bake_side(atlas, len(points), None) == 64 and bake_side(atlas, len(points), have / 2) == 64
    side = bake_side(atlas, len(points), 3.0)
    assert side % 16 == 0 and side > 64
    big_atlas = replace(atlas, resolution=side)
    assert texel_density(big_atlas, len(points))["texels_per_point"] >= 3.0
    assert bake_side(atlas, len(points), 1e6, max_side=256) == 256
    with pytest.raises(ValueError, match="texels_per_point"):
        bake_side(atlas, len(points), 0.0)
    with pytest.raises(ValueError, match="bake_texels"):
        TextureConfig(bake_texels=-1.0)

    small, _ = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, cfg, progress=False)
    large, info = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, replace(cfg, bake_texels=3.0),
                              progress=False)  # fmt: skip
    assert small.shape == (64, 64, 3) and large.shape == (side, side, 3) and info["mask"].shape == (side, side)
    # the same uvs read both images: the larger one is nearer the colours of surface points it never saw
    test_pts, _ = trimesh.sample.sample_surface(mesh, 3000, seed=5)
    fid, bary, _ = project_points(mesh.vertices, mesh.faces, test_pts)
    uv = torch.as_tensor(points_uv(atlas, fid, bary), dtype=torch.float32)
    truth = np.clip(np.stack([(np.sin(9 * test_pts[:, 0]) > 0), 0.5 + 0.3 * test_pts[:, 1],
                              1 - (np.sin(9 * test_pts[:, 0]) > 0)], 1).astype(float), 0, 1)  # fmt: skip
    errors = [np.abs(sample_map(torch.as_tensor(t).permute(2, 0, 1), uv).numpy() - truth).mean() for t in (small, large)]
    assert errors[1] < 0.85 * errors[0], errors

    # a correction is fitted at cfg.resolution and upsampled onto the larger bake; the auto start scores
    # the larger image, and the plain DIP stays at cfg.resolution
    fit = replace(cfg, bake_texels=3.0, dip=replace(cfg.dip, steps=20), residual_scale=0.05)
    corrected, info2 = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, fit, progress=False)
    assert corrected.shape == (side, side, 3)
    assert np.abs(info2["raw"] - info2["baked"]).max() <= 0.05 + 1e-6
    auto = replace(fit, start="auto", holdout=0.1)
    texture, info3 = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, auto, progress=False)
    assert set(info3["validation"]) == {"baked", "plain"}
    assert texture.shape == ((side, side, 3) if info3["start"] == "baked" else (64, 64, 3))


def test_plain_gate_keeps_a_dense_clean_bake_without_fitting_the_plain_dip() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=3)
    points, _ = trimesh.sample.sample_surface(mesh, 6000, seed=0)
    stripes = (np.sin(9 * points[:, 0]) > 0).astype(float)
    clean = np.clip(np.stack([stripes, 0.5 + 0.3 * points[:, 1], 1 - stripes], 1), 0, 1)
    cfg = TextureConfig(resolution=64, padding=2, dip=DIPConfig(channels=8, depth=4, steps=20, lr=5e-3), gutter=2,
                        start="auto", bake_bandwidth=0.25, holdout=0.1, correction_steps=0, bake_texels=3.0,
                        plain_gate_points=5000)  # fmt: skip
    atlas = make_atlas(mesh.vertices, mesh.faces, cfg.resolution, cfg.padding)
    assert bake_side(atlas, len(points), cfg.bake_texels) > cfg.resolution  # the points hold more than 64²
    contest, info = fit_texture(mesh.vertices, mesh.faces, atlas, points, clean, cfg, progress=False)
    assert info["start"] == "baked" and info["color_gauge"] is None and not info["plain_skipped"]
    gated, ginfo = fit_texture(mesh.vertices, mesh.faces, atlas, points, clean, replace(cfg, plain_gate=0.015),
                               progress=False)  # fmt: skip
    # clean colours: the gauge is far below the gate, no plain DIP is fitted, and the texture is the one
    # the contest kept
    assert ginfo["color_gauge"] < 0.01 and ginfo["plain_skipped"] and ginfo["start"] == "baked"
    assert ginfo["validation"] == {} and ginfo["history"] == []
    np.testing.assert_array_equal(gated, contest)
    # noisy colours: the gauge reads the noise, the gate stays open and both fits are scored
    noisy = np.clip(0.2 + 0.6 * clean + 0.1 * np.random.default_rng(3).standard_normal(clean.shape), 0, 1)
    _, ninfo = fit_texture(mesh.vertices, mesh.faces, atlas, points, noisy, replace(cfg, plain_gate=0.015),
                           progress=False)  # fmt: skip
    assert 0.08 < ninfo["color_gauge"] < 0.12 and not ninfo["plain_skipped"]
    assert set(ninfo["validation"]) == {"baked", "plain"}
    # a bake at cfg.resolution (no bake_texels): the gate does not read the points
    _, sinfo = fit_texture(mesh.vertices, mesh.faces, atlas, points, clean,
                           replace(cfg, plain_gate=0.015, bake_texels=None), progress=False)  # fmt: skip
    assert sinfo["color_gauge"] is None and set(sinfo["validation"]) == {"baked", "plain"}
    # fewer points than the gate's floor: not read either
    _, finfo = fit_texture(mesh.vertices, mesh.faces, atlas, points, clean,
                           replace(cfg, plain_gate=0.015, plain_gate_points=len(points) + 1), progress=False)  # fmt: skip
    assert finfo["color_gauge"] is None and set(finfo["validation"]) == {"baked", "plain"}
    with pytest.raises(ValueError, match="plain_gate"):
        TextureConfig(plain_gate=0.0)
    with pytest.raises(ValueError, match="plain_gate_points"):
        TextureConfig(plain_gate_points=-1)


def test_plain_refit_keeps_the_plain_start_fitted_to_every_point() -> None:
    mesh = trimesh.creation.icosphere(2)
    points, _ = trimesh.sample.sample_surface(mesh, 2000, seed=0)
    noisy = np.clip(0.5 + 0.2 * np.random.default_rng(0).standard_normal(points.shape), 0, 1)
    cfg = TextureConfig(resolution=64, dip=DIPConfig(channels=8, depth=4, steps=30, lr=5e-3), start="auto",
                        bake_neighbors=1, bake_bandwidth=0.0, holdout=0.2, correction_steps=0)  # fmt: skip
    atlas = make_atlas(mesh.vertices, mesh.faces, cfg.resolution, cfg.padding)
    held_fit, info = fit_texture(mesh.vertices, mesh.faces, atlas, points, noisy, cfg, progress=False)
    refit, rinfo = fit_texture(mesh.vertices, mesh.faces, atlas, points, noisy, replace(cfg, plain_refit=True),
                               progress=False)  # fmt: skip
    assert info["start"] == rinfo["start"] == "plain" and rinfo["validation"] == info["validation"]
    step = rinfo["best_step"]
    plain, _ = fit_texture(mesh.vertices, mesh.faces, atlas, points, noisy,
                           replace(cfg, start="plain", dip=replace(cfg.dip, steps=step)), progress=False)  # fmt: skip
    np.testing.assert_array_equal(refit, plain)  # the plain start itself, on all the points
    assert not np.array_equal(refit, held_fit)  # not the fit that never saw the held-out points
    # where the bake wins there is nothing to refit
    sharp = np.where(points[:, :1] > 0, 0.8, 0.2) * np.ones((1, 3))
    a, ainfo = fit_texture(mesh.vertices, mesh.faces, atlas, points, sharp, cfg, progress=False)
    b, _ = fit_texture(mesh.vertices, mesh.faces, atlas, points, sharp, replace(cfg, plain_refit=True), progress=False)
    assert ainfo["start"] == "baked"
    np.testing.assert_array_equal(a, b)


def test_hold_out_checks_read_the_absolute_or_the_squared_error() -> None:
    """``TextureConfig.held_error``: what the hold-out checks (and the ``auto`` contest) compare."""
    from dhsp_lite.texture.fit import _held_error

    image = torch.zeros(3, 8, 8)
    uv = torch.rand(20, 2, generator=torch.Generator().manual_seed(0))
    values = torch.full((20, 3), 0.5)
    values[:10] = 0.1
    assert _held_error(image, uv, values) == pytest.approx(0.3)  # (0.5 + 0.1) / 2
    assert _held_error(image, uv, values, "squared") == pytest.approx(0.13)  # (0.25 + 0.01) / 2
    assert TextureConfig().held_error == "abs"
    with pytest.raises(ValueError, match="held_error must be 'abs' or 'squared'"):
        TextureConfig(held_error="l1")


def test_auto_contest_keeps_a_mix_of_the_plain_dip_and_the_bake_where_it_predicts_better() -> None:
    """``TextureConfig.mix_weights``: the contest also scores ``w · plain + (1 − w) · bake`` on the held-out points."""
    from dhsp_lite.texture.fit import _fit_plain_held, _plain_on_bake

    mesh = trimesh.creation.icosphere(3)
    points, _ = trimesh.sample.sample_surface(mesh, 1000, seed=0)
    # a smooth field on sparse points: the nearest-point bake errs in steps, the plain DIP by smoothing (4 % apart)
    colors = 0.5 + 0.4 * np.sin(6 * points)
    cfg = TextureConfig(resolution=64, dip=DIPConfig(channels=8, depth=4, steps=60, lr=5e-3), start="auto",
                        bake_neighbors=16, bake_bandwidth=0.0, holdout=0.2, correction_steps=0)  # fmt: skip
    atlas = make_atlas(mesh.vertices, mesh.faces, cfg.resolution, cfg.padding)
    _, two = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, cfg, progress=False)
    assert "mix" not in two["validation"] and two["mix_weight"] is None  # no weights: the contest of two
    mixed, info = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, replace(cfg, mix_weights=(0.25, 0.5, 0.75)),
                              progress=False)  # fmt: skip
    assert {k: info["validation"][k] for k in ("baked", "plain")} == two["validation"]  # the same two fits
    assert info["start"] == "mix" and info["mix_weight"] in (0.25, 0.5, 0.75)
    assert info["validation"]["mix"] < 0.99 * min(info["validation"]["baked"], info["validation"]["plain"])
    # the kept image is that mix of the bake of all points and the plain DIP fitted without the held-out ones
    baked, _ = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, replace(cfg, start="baked"), progress=False)
    held = np.zeros(len(points), dtype=bool)
    held[np.random.default_rng(2).choice(len(points), int(round(0.2 * len(points))), replace=False)] = True
    uv, colors_t = torch.as_tensor(info["uv"], dtype=torch.float32), torch.as_tensor(colors, dtype=torch.float32)
    plain, plain_error, _ = _fit_plain_held(uv, colors_t, held, cfg, 0, "cpu", False)
    assert plain_error == info["validation"]["plain"]
    w = info["mix_weight"]
    expect = w * _plain_on_bake(plain.image, atlas, cfg.resolution).permute(1, 2, 0).numpy() + (1 - w) * baked
    inside = info["mask"]
    np.testing.assert_allclose(mixed[inside], np.clip(expect, 0, 1)[inside], atol=1e-5)
    with pytest.raises(ValueError, match="mix_weights"):
        TextureConfig(mix_weights=(0.5, 1.0))


def test_mix_refit_mixes_the_plain_start_fitted_to_every_point() -> None:
    """``TextureConfig.mix_refit``: a winning mix takes the plain DIP of all the points, at the same weight."""
    mesh = trimesh.creation.icosphere(2)
    points, _ = trimesh.sample.sample_surface(mesh, 2000, seed=0)
    rng = np.random.default_rng(1)
    # a smooth field under noise: neither the bake nor the plain DIP alone predicts the held-out points best
    colors = np.clip(0.5 + 0.3 * np.sin(3 * points[:, :1]) + 0.1 * rng.standard_normal(points.shape), 0, 1)
    cfg = TextureConfig(resolution=64, dip=DIPConfig(channels=8, depth=4, steps=30, lr=5e-3), start="auto",
                        bake_neighbors=8, holdout=0.2, correction_steps=0, mix_weights=(0.25, 0.5, 0.75))  # fmt: skip
    atlas = make_atlas(mesh.vertices, mesh.faces, cfg.resolution, cfg.padding)
    held_mix, info = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, cfg, progress=False)
    refit, rinfo = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, replace(cfg, mix_refit=True),
                               progress=False)  # fmt: skip
    assert info["start"] == rinfo["start"] == "mix" and rinfo["mix_weight"] == info["mix_weight"]
    assert rinfo["validation"] == info["validation"]  # the contest is the same; only the kept image differs
    w = rinfo["mix_weight"]
    plain, _ = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors,
                           replace(cfg, start="plain", dip=replace(cfg.dip, steps=rinfo["plain_step"])),
                           progress=False)  # fmt: skip
    assert not np.array_equal(refit, held_mix)
    # undo the mix: (refit - (1 - w) bake) / w is the plain DIP of every point on the kept charts
    bake, _ = fit_texture(mesh.vertices, mesh.faces, atlas, points, colors, replace(cfg, start="baked"), progress=False)
    mask = rinfo["mask"]
    recovered = (refit - (1 - w) * bake) / w
    np.testing.assert_allclose(recovered[mask], plain[mask], atol=2e-5)
