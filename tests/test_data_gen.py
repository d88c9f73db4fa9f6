"""Tests of the synthetic inputs: shapes, area-uniform sampling, texture colours, files and CLI."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import point_cloud_utils as pcu
import pytest
import trimesh
from PIL import Image

from data_gen import (
    SHAPES,
    WATERTIGHT,
    is_closed_surface,
    make_shape,
    sample_colored_points,
    sample_surface,
    texture_colors,
    write_example,
)
from data_gen.__main__ import main as cli_main
from data_gen.sample import bilinear_lookup
from dhsp_lite.io import read_mesh, read_point_cloud
from dhsp_lite.shared_data import data_dir, shared_file

SPOT = shared_file("kc_spot")
DUCK = shared_file("gltf_duck")
NO_DATA = f"the shared meshes are not in {data_dir()} (set $DHSP_DATA)"


def _surface_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    dist, _, _ = pcu.closest_points_on_mesh(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(mesh.vertices, dtype=np.float64),
        np.ascontiguousarray(mesh.faces, dtype=np.int64),
    )
    return np.abs(dist)


def _gradient_square(wrap_margin: float = 0.1) -> trimesh.Trimesh:
    """Unit square (two triangles, z = 0) whose uv = margin + (1 - 2 margin) (x, y) on a 256² linear-ramp texture.

    Texture: red = column index j, green = 255 - row index i, so at pixel centres
    red / 255 = (256 u - 0.5) / 255 and green / 255 = (256 v - 0.5) / 255 (project
    convention, row 0 at v = 1): a linear function, which bilinear lookup reproduces exactly.
    """
    size = 256
    j = np.arange(size)
    img = np.zeros((size, size, 3), dtype=np.uint8)
    img[:, :, 0] = j[None, :]
    img[:, :, 1] = 255 - j[:, None]
    img[:, :, 2] = 77
    vertices = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    uv = wrap_margin + (1.0 - 2.0 * wrap_margin) * vertices[:, :2]
    visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(img))
    return trimesh.Trimesh(vertices, faces, visual=visual, process=False)


def _expected_ramp(points: np.ndarray, margin: float = 0.1) -> np.ndarray:
    uv = margin + (1.0 - 2.0 * margin) * points[:, :2]
    return np.stack(
        [(256 * uv[:, 0] - 0.5) / 255, (256 * uv[:, 1] - 0.5) / 255, np.full(len(uv), 77 / 255)], 1
    )


# ----------------------------------------------------------------------------- shapes


@pytest.mark.parametrize("name", SHAPES)
def test_shape_builds_textured_unit_box(name: str) -> None:
    mesh = make_shape(name)
    assert mesh.visual.kind == "texture"
    assert mesh.visual.uv.shape == (len(mesh.vertices), 2)
    assert mesh.visual.material.image.size == (512, 512)
    assert abs(mesh.extents.max() - 1.0) < 1e-12
    np.testing.assert_allclose(mesh.bounds.mean(axis=0), 0.0, atol=1e-12)
    assert 1000 <= len(mesh.faces) <= 10000
    assert (mesh.area_faces > 0).all()
    assert is_closed_surface(mesh) == (name in WATERTIGHT)


def test_composite_parts_are_closed_before_trimming() -> None:
    for name in set(SHAPES) - WATERTIGHT:
        assert is_closed_surface(make_shape(name, trim_hidden=False)), name


def test_trimming_removes_only_hidden_surface() -> None:
    full, trimmed = make_shape("plane", trim_hidden=False), make_shape("plane")
    assert len(trimmed.faces) < len(full.faces)
    # what is left lies on the untrimmed surface, and is less than 10 % smaller
    pc = sample_colored_points(trimmed, 2000, seed=3)
    assert _surface_distance(full, pc.points).max() < 1e-9
    assert 0.9 * full.area < trimmed.area < full.area


def test_topology_sphere_and_torus() -> None:
    for name, euler in (("sphere", 2), ("torus", 0)):
        mesh = make_shape(name)
        merged = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
        assert merged.euler_number == euler, name


def test_unknown_shape_lists_names() -> None:
    with pytest.raises(ValueError, match="torus"):
        make_shape("teapot")


def test_make_shape_returns_a_copy() -> None:
    a = make_shape("sphere")
    a.vertices[:] = 0.0
    assert make_shape("sphere").extents.max() == pytest.approx(1.0)


# ----------------------------------------------------------------------------- sampling


@pytest.mark.parametrize("name", ["torus", "star", "mug"])
def test_clean_points_lie_on_surface(name: str) -> None:
    mesh = make_shape(name)
    pc = sample_colored_points(mesh, 3000, seed=1)
    assert pc.points.shape == (3000, 3) and pc.colors.shape == (3000, 3)
    assert _surface_distance(mesh, pc.points).max() <= 1e-9
    assert pc.colors.min() >= 0.0 and pc.colors.max() <= 1.0
    np.testing.assert_allclose(np.linalg.norm(pc.normals, axis=1), 1.0, atol=1e-9)


def test_noisy_points_within_three_sigma() -> None:
    """Isotropic noise σ: the distance to a smooth surface is about |N(0, σ)| (mean σ √(2/π))."""
    mesh = make_shape("sphere")
    sigma = 0.01
    pc = sample_colored_points(mesh, 5000, noise=sigma, seed=2)
    dist = _surface_distance(mesh, pc.points)
    assert np.mean(dist <= 3 * sigma * 1.0) >= 0.99  # expected 99.73 %
    assert abs(dist.mean() / (sigma * np.sqrt(2 / np.pi)) - 1.0) < 0.1


def test_color_noise_changes_colors_and_stays_in_range() -> None:
    mesh = make_shape("torus")
    clean = sample_colored_points(mesh, 4000, seed=4)
    noisy = sample_colored_points(mesh, 4000, color_noise=0.1, seed=4)
    np.testing.assert_array_equal(clean.points, noisy.points)
    assert noisy.colors.min() >= 0.0 and noisy.colors.max() <= 1.0
    diff = noisy.colors - clean.colors
    inner = (clean.colors > 0.35) & (clean.colors < 0.65)  # no clipping within 3.5 σ
    if inner.sum() > 200:
        assert abs(diff[inner].std() - 0.1) < 0.015
    assert np.abs(diff).mean() > 0.03


def test_uniform_by_area_counts() -> None:
    """Two disjoint triangles of areas 1 and 3: counts 1 : 3 within 4 binomial σ."""
    vertices = np.array([[0, 0, 0], [2, 0, 0], [0, 1, 0], [5, 0, 0], [8, 0, 0], [5, 2, 0]], dtype=np.float64)
    mesh = trimesh.Trimesh(vertices, [[0, 1, 2], [3, 4, 5]], process=False)
    np.testing.assert_allclose(mesh.area_faces, [1.0, 3.0])
    n = 40000
    _, face_index, bary = sample_surface(mesh, n, seed=0)
    count = int((face_index == 0).sum())
    sigma = np.sqrt(n * 0.25 * 0.75)
    assert abs(count - n / 4) < 4 * sigma
    # uniform inside the triangle: each barycentric coordinate has mean 1/3, variance 1/18
    assert np.abs(bary.mean(axis=0) - 1 / 3).max() < 4 * np.sqrt(1 / 18 / n)
    np.testing.assert_allclose(bary.sum(axis=1), 1.0, atol=1e-12)
    assert bary.min() >= 0.0


def test_same_seed_same_points() -> None:
    mesh = make_shape("blob")
    a = sample_colored_points(mesh, 1000, noise=0.01, color_noise=0.05, seed=7)
    b = sample_colored_points(mesh, 1000, noise=0.01, color_noise=0.05, seed=7)
    c = sample_colored_points(mesh, 1000, noise=0.01, color_noise=0.05, seed=8)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.colors, b.colors)
    assert not np.allclose(a.points, c.points)


def test_bad_sampling_arguments() -> None:
    mesh = make_shape("sphere")
    with pytest.raises(ValueError, match="noise"):
        sample_colored_points(mesh, 10, noise=-0.1)
    with pytest.raises(ValueError, match="at least 1"):
        sample_colored_points(mesh, 0)
    with pytest.raises(ValueError, match="area"):
        sample_surface(trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False), 5)


# ----------------------------------------------------------------------------- colours


def test_colors_of_linear_ramp_texture_are_exact() -> None:
    """Bilinear lookup of a linear ramp is exact: checks uv interpolation, v up, row 0 at the top, pixel centres."""
    mesh = _gradient_square()
    pc = sample_colored_points(mesh, 2000, seed=5)
    np.testing.assert_allclose(pc.colors, _expected_ramp(pc.points), atol=1e-9)


def test_bilinear_lookup_hand_values() -> None:
    img = np.array([[[0.0], [1.0]], [[2.0], [4.0]]])  # row 0 (top, v = 1): 0 1; row 1 (bottom): 2 4
    uv = np.array([[0.25, 0.75], [0.75, 0.25], [0.5, 0.5], [0.0, 0.75], [1.25, 0.75], [-0.25, 0.75]])
    # pixel centres give the pixel, the middle the mean of four; u = 0 is outside the first column's centre
    np.testing.assert_allclose(bilinear_lookup(img, uv, "edge")[:, 0], [0.0, 4.0, 1.75, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(bilinear_lookup(img, uv, "clamp")[:, 0], [0.0, 4.0, 1.75, 0.0, 1.0, 0.0])
    # repeat: u = 0 sits halfway between column 1 (wrapped) and column 0
    np.testing.assert_allclose(bilinear_lookup(img, uv, "repeat")[:, 0], [0.0, 4.0, 1.75, 0.5, 0.0, 1.0])
    with pytest.raises(ValueError, match="wrap"):
        bilinear_lookup(img, uv, "mirror")


def test_default_lookup_matches_renderer() -> None:
    """The input colours and the evaluation renders must read textures the same way."""
    from dhsp_lite.evaluation import render  # our own module: a broken import must fail, not skip
    rng = np.random.default_rng(0)
    img = rng.random((5, 7, 3))
    uv = rng.uniform(-1.5, 2.5, size=(500, 2))
    uv[:20] = rng.choice([0.0, 1.0], size=(20, 2))
    np.testing.assert_allclose(bilinear_lookup(img, uv), render.bilinear_lookup(img, uv), atol=1e-12)


def test_torus_checker_matches_analytic_pattern() -> None:
    """Recover (u, v) from the torus position and compare with the 16 x 8 checker away from square edges."""
    mesh = make_shape("torus")
    pc = sample_colored_points(mesh, 4000, seed=6)
    p = pc.points * 2.8  # normalisation of a torus with R = 1, r = 0.4
    u = (np.arctan2(p[:, 1], p[:, 0]) / (2 * np.pi)) % 1.0
    v = (np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]) - 1.0) / (2 * np.pi)) % 1.0
    edge = 2.0 / 512  # stay two pixels (plus the mesh's chordal error) away from square borders
    fu, fv = (16 * u) % 1.0, (8 * v) % 1.0
    keep = (np.minimum(fu, 1 - fu) > 16 * edge) & (np.minimum(fv, 1 - fv) > 8 * edge)
    assert keep.sum() > 1500
    odd = (np.floor(16 * u) + np.floor(8 * v)) % 2 == 1
    light = np.round(np.array([0.95, 0.93, 0.85]) * 255) / 255
    dark = np.round(np.array([0.12, 0.25, 0.55]) * 255) / 255
    expected = np.where(odd[:, None], dark, light)
    np.testing.assert_allclose(pc.colors[keep], expected[keep], atol=1e-9)


def test_vertex_colors_are_interpolated() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=2)
    rgb = np.round((0.5 + 0.5 * mesh.vertices) * 255).astype(np.uint8)
    mesh.visual = trimesh.visual.ColorVisuals(
        mesh, vertex_colors=np.c_[rgb, np.full(len(rgb), 255, np.uint8)]
    )
    assert mesh.visual.kind == "vertex"
    pc = sample_colored_points(mesh, 2000, seed=0)
    # linear in position up to the uint8 rounding of the vertex colours
    np.testing.assert_allclose(pc.colors, 0.5 + 0.5 * pc.points, atol=0.5 / 255 + 1e-9)


def test_untextured_mesh_has_no_colors() -> None:
    pc = sample_colored_points(trimesh.creation.box(), 100, seed=0)
    assert pc.colors is None and pc.points.shape == (100, 3)


def test_pbr_base_color_texture_and_factor() -> None:
    simple = _gradient_square()
    image = simple.visual.material.image
    factor = np.array([255, 128, 255, 255])
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=image, baseColorFactor=factor)
    pbr = trimesh.Trimesh(
        simple.vertices,
        simple.faces,
        visual=trimesh.visual.TextureVisuals(uv=simple.visual.uv, material=material),
        process=False,
    )
    points, fi, bary = sample_surface(pbr, 500, seed=1)
    np.testing.assert_allclose(
        texture_colors(pbr, fi, bary), _expected_ramp(points) * factor[:3] / 255, atol=1e-9
    )


# ----------------------------------------------------------------------------- files and CLI


def test_write_example_round_trip(tmp_path: Path) -> None:
    input_path, gt_path = write_example(tmp_path / "ex", shape="mug", n_points=1500, noise=0.0, seed=3)
    assert sorted(p.name for p in (tmp_path / "ex").iterdir()) == ["gt.mtl", "gt.obj", "gt.png", "input.ply"]
    pc = read_point_cloud(input_path)
    gt = read_mesh(gt_path)
    assert len(pc) == 1500 and pc.colors is not None and pc.normals is not None
    assert gt.visual.kind == "texture"
    original = make_shape("mug")
    np.testing.assert_allclose(gt.vertices, original.vertices, atol=1e-7)
    # points (float32 in the PLY) lie on the written GT; colours read back within 8-bit rounding
    assert _surface_distance(gt, pc.points).max() < 1e-6
    # the PNG is lossless; the OBJ keeps 8 decimals of uv (1e-8 · 512 px · ≤ 1 per px at letter edges)
    points, fi, bary = sample_surface(gt, 1000, seed=0)
    np.testing.assert_allclose(texture_colors(gt, fi, bary), texture_colors(original, fi, bary), atol=1e-5)


def test_write_example_needs_one_source(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="exactly one"):
        write_example(tmp_path)
    with pytest.raises(ValueError, match="exactly one"):
        write_example(tmp_path, shape="torus", mesh_path="x.obj")
    assert list(tmp_path.iterdir()) == []


def test_cli_writes_files(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "cli"
    assert (
        cli_main(["--shape", "torus", "--points", "800", "--noise", "0.01", "--seed", "2", "-o", str(out)])
        == 0
    )
    assert "input.ply" in capsys.readouterr().out
    pc = read_point_cloud(out / "input.ply")
    assert len(pc) == 800
    assert read_mesh(out / "gt.obj").visual.kind == "texture"


def test_cli_list_and_bad_arguments(tmp_path: Path) -> None:
    assert cli_main(["--list"]) == 0
    for argv in (
        ["--shape", "teapot", "-o", str(tmp_path)],
        ["--shape", "torus", "--noise", "-1", "-o", str(tmp_path)],
        ["--shape", "torus"],
        ["-o", str(tmp_path)],
    ):
        with pytest.raises(SystemExit) as err:
            cli_main(argv)
        assert err.value.code == 2, argv
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "data_gen",
            "--mesh",
            str(tmp_path / "missing.obj"),
            "-o",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and "file not found" in result.stderr


def test_cli_bad_mesh_or_output_folder_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00 not a scene")
    (tmp_path / "afile").write_text("keep")
    cases = [
        (["--mesh", str(bad), "-o", str(tmp_path / "o")], f"{bad}: not a readable GLB mesh"),
        (["--shape", "torus", "--points", "100", "-o", str(tmp_path / "afile")], "afile: exists and is not a folder"),
    ]
    for argv, message in cases:
        assert cli_main(argv) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("python -m data_gen: error: ") and message in lines[0], lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "bad.glb"]
    assert (tmp_path / "afile").read_text() == "keep"


# ----------------------------------------------------------------------------- shared real meshes


@pytest.mark.skipif(SPOT is None, reason=NO_DATA)
def test_spot_samples_on_surface_with_texture() -> None:
    mesh = read_mesh(SPOT)
    pc = sample_colored_points(mesh, 2000, seed=0)
    assert _surface_distance(mesh, pc.points).max() <= 1e-9
    assert pc.colors.shape == (2000, 3) and 0.0 <= pc.colors.min() and pc.colors.max() <= 1.0
    assert pc.colors.std(axis=0).min() > 0.02  # a real texture, not a flat colour


@pytest.mark.skipif(DUCK is None, reason=NO_DATA)
def test_duck_glb_pbr_texture(tmp_path: Path) -> None:
    mesh = read_mesh(DUCK)
    assert isinstance(mesh.visual.material, trimesh.visual.material.PBRMaterial)
    pc = sample_colored_points(mesh, 2000, seed=0)
    red, green, blue = pc.colors.mean(axis=0)
    assert red > 0.8 and green > 0.6 and blue < 0.2  # the duck is yellow
    _, gt_path = write_example(tmp_path, mesh_path=DUCK, n_points=500)
    gt = read_mesh(gt_path)
    np.testing.assert_allclose(gt.vertices, mesh.vertices, atol=1e-7)  # own coordinates kept
    points, fi, bary = sample_surface(gt, 500, seed=0)
    np.testing.assert_allclose(texture_colors(gt, fi, bary), texture_colors(mesh, fi, bary), atol=1e-6)


def test_splat_culls_back_faces() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dhsp_lite.viewing.plotting import splat, view_basis

    right, up, toward = view_basis(30.0, -45.0)
    np.testing.assert_allclose(np.cross(right, up), toward, atol=1e-12)  # right-handed screen frame
    np.testing.assert_allclose(
        toward, [np.cos(np.pi / 6) * np.cos(-np.pi / 4), np.cos(np.pi / 6) * np.sin(-np.pi / 4), 0.5]
    )
    n = 4000
    cloud = sample_colored_points(make_shape("sphere"), n, seed=0)
    fig, ax = plt.subplots()
    drawn = splat(ax, cloud, elev=30.0, azim=-45.0)
    plt.close(fig)
    # a sphere shows half its area to an orthographic camera: binomial count within 4 σ
    assert abs(drawn - n / 2) < 4 * np.sqrt(n / 4)
