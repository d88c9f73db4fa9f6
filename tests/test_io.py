"""Reading, checking and writing point clouds and meshes."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh

from dhsp_lite.io import (
    InputError,
    PointCloud,
    atomic_path,
    read_mesh,
    read_point_cloud,
    write_point_cloud,
)

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def _cloud(n: int = 200, seed: int = 0, colors: bool = True) -> PointCloud:
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3))
    return PointCloud(pts, rng.random((n, 3)) if colors else None, None)


def _write_ascii_ply(path: Path, pts: np.ndarray, rgb: np.ndarray | None, color_type: str = "uchar") -> None:
    lines = ["ply", "format ascii 1.0", f"element vertex {len(pts)}",
             "property float x", "property float y", "property float z"]
    if rgb is not None:
        lines += [f"property {color_type} red", f"property {color_type} green", f"property {color_type} blue"]
    lines.append("end_header")
    for i, p in enumerate(pts):
        row = " ".join(f"{v:.9g}" for v in p)
        if rgb is not None:
            row += " " + " ".join(str(v) for v in rgb[i])
        lines.append(row)
    path.write_text("\n".join(lines) + "\n")


def test_ply_binary_round_trip_uchar_colors_and_normals(tmp_path):
    pc = _cloud()
    pc.normals = pc.points / np.linalg.norm(pc.points, axis=1, keepdims=True)
    write_point_cloud(tmp_path / "a.ply", pc)
    back = read_point_cloud(tmp_path / "a.ply")
    np.testing.assert_allclose(back.points, pc.points, atol=1e-6)  # float32 storage
    np.testing.assert_allclose(back.colors, np.round(pc.colors * 255) / 255, atol=1e-12)
    np.testing.assert_allclose(back.normals, pc.normals, atol=1e-6)


def test_ply_ascii_uchar(tmp_path):
    pts = np.random.default_rng(1).normal(size=(10, 3))
    rgb = np.random.default_rng(2).integers(0, 256, size=(10, 3))
    _write_ascii_ply(tmp_path / "a.ply", pts, rgb)
    back = read_point_cloud(tmp_path / "a.ply")
    np.testing.assert_allclose(back.colors, rgb / 255.0)
    np.testing.assert_allclose(back.points, pts, atol=1e-6)


def test_ply_float_and_16bit_colors_warn(tmp_path):
    pts = np.random.default_rng(1).normal(size=(10, 3))
    rgbf = np.random.default_rng(2).random((10, 3)).round(4)
    _write_ascii_ply(tmp_path / "f.ply", pts, rgbf, "float")
    with pytest.warns(UserWarning, match="float colors"):
        back = read_point_cloud(tmp_path / "f.ply")
    np.testing.assert_allclose(back.colors, rgbf, atol=1e-6)
    rgb16 = np.random.default_rng(3).integers(0, 65536, size=(10, 3))
    _write_ascii_ply(tmp_path / "u.ply", pts, rgb16, "ushort")
    with pytest.warns(UserWarning, match="16-bit"):
        back = read_point_cloud(tmp_path / "u.ply")
    np.testing.assert_allclose(back.colors, rgb16 / 65535.0)


def test_xyz_txt_and_npz(tmp_path):
    pc = _cloud(50)
    np.savetxt(tmp_path / "a.xyz", np.hstack([pc.points, np.round(pc.colors * 255)]))
    back = read_point_cloud(tmp_path / "a.xyz")
    np.testing.assert_allclose(back.colors, np.round(pc.colors * 255) / 255)
    np.savetxt(tmp_path / "b.txt", np.hstack([pc.points, pc.colors]))
    np.testing.assert_allclose(read_point_cloud(tmp_path / "b.txt").colors, pc.colors)
    np.savez(tmp_path / "c.npz", points=pc.points, colors=pc.colors)
    back = read_point_cloud(tmp_path / "c.npz")
    np.testing.assert_allclose(back.points, pc.points)
    np.testing.assert_allclose(back.colors, pc.colors)


def test_no_colors_is_allowed_with_a_warning(tmp_path):
    np.savetxt(tmp_path / "a.xyz", _cloud(30).points)
    with pytest.warns(UserWarning, match="no colors"):
        back = read_point_cloud(tmp_path / "a.xyz")
    assert back.colors is None and len(back) == 30


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("missing.ply", None, "file not found"),
        ("cloud.las", "1 2 3\n", "unknown extension '.las'"),
        ("empty.xyz", "", "file is empty"),
        ("three.xyz", "0 0 0\n1 0 0\n0 1 0\n", "3 points, at least 4"),
        ("plane.xyz", "".join(f"{x} {y} 0\n" for x in range(4) for y in range(4)), "lie on a plane"),
        ("line.xyz", "".join(f"{t} {2 * t} {3 * t}\n" for t in range(10)), "lie on a line"),
        ("dups.xyz", "1 2 3\n" * 10, "distinct point"),
        ("nan.xyz", "0 0 0\n1 0 0\n0 1 0\n0 0 1\nnan 1 1\n1 inf 1\n1 1 1\n", "2 of 7 points have NaN or Inf"),
        ("range.txt", "0 0 0 0.5 0.5 1.5\n1 0 0 0 0 0\n0 1 0 0 0 0\n0 0 1 0 0 0\n", None),
        ("garbage.xyz", "hello world\n", "not a table of numbers"),
        ("bad.ply", "this is not a ply\n", "not a readable PLY"),
    ],
)
def test_bad_input_names_file_and_problem(tmp_path, name, content, message):
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    if name == "range.txt":
        # 1.5 is read as a 0..1 float color (max <= 1 would stay), but > 1 means 0..255: so test NPZ instead
        np.savez(tmp_path / "range.npz", points=np.eye(4, 3) + np.arange(4)[:, None] * [0, 0, 0.1],
                 colors=np.full((4, 3), 1.5))
        path, message = tmp_path / "range.npz", "colors out of range"
    with pytest.raises(InputError, match=message) as info:
        read_point_cloud(path)
    assert str(path) in str(info.value)
    assert "\n" not in str(info.value)


def test_drop_invalid_drops_nan_rows(tmp_path):
    path = tmp_path / "nan.xyz"
    path.write_text("0 0 0\n1 0 0\n0 1 0\n0 0 1\nnan 1 1\n1 1 1\n")
    with pytest.warns(UserWarning, match="dropped 1 points"):
        pc = read_point_cloud(path, drop_invalid=True)
    assert len(pc) == 5 and np.isfinite(pc.points).all()


def test_atomic_path_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.bin"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("crash")
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []
    with atomic_path(target) as tmp:
        tmp.write_bytes(b"whole")
    assert target.read_bytes() == b"whole" and len(list(tmp_path.iterdir())) == 1


def test_read_mesh_formats_and_errors(tmp_path):
    box = trimesh.creation.box()
    for ext in ("ply", "off", "obj", "glb"):
        box.export(tmp_path / f"b.{ext}")
        mesh = read_mesh(tmp_path / f"b.{ext}")
        assert len(mesh.faces) == 12, ext
    with pytest.raises(InputError, match="file not found"):
        read_mesh(tmp_path / "nope.obj")
    (tmp_path / "b.xyz").write_text("0 0 0\n")
    with pytest.raises(InputError, match="unknown extension"):
        read_mesh(tmp_path / "b.xyz")


@pytest.mark.skipif(not SHARED.exists(), reason="../shared/data not present")
def test_real_textured_meshes_and_scan_load():
    spot = read_mesh(SHARED / "kc_spot" / "spot_triangulated.obj")
    assert spot.visual.kind == "texture" and len(spot.faces) == 5856
    duck = read_mesh(SHARED / "gltf_duck" / "Duck.glb")
    assert duck.visual.kind == "texture"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        milk = read_point_cloud(SHARED / "scan_pcl_milk" / "milk_color.ply", drop_invalid=True)
    assert len(milk) > 10000 and milk.colors is not None
