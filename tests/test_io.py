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


# ----------------------------------------------------------------------------- corrupt files


def _binary_ply(path: Path, n: int = 200) -> bytes:
    write_point_cloud(path, _cloud(n))
    return path.read_bytes()


def _with_count(data: bytes, old: int, new: int) -> bytes:
    return data.replace(f"element vertex {old}\n".encode(), f"element vertex {new}\n".encode(), 1)


def test_truncated_binary_ply_says_how_much_is_missing(tmp_path):
    data = _binary_ply(tmp_path / "a.ply")
    (tmp_path / "half.ply").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=r"declares 200 vertex rows \(at least 3000 bytes\) but \d+ bytes follow"):
        read_point_cloud(tmp_path / "half.ply")


@pytest.mark.parametrize("binary", [True, False], ids=["binary", "ascii"])
def test_lying_ply_header_is_refused_before_anything_is_allocated(tmp_path, binary):
    import time
    import tracemalloc

    write_point_cloud(tmp_path / "a.ply", _cloud(200), binary=binary)
    data = _with_count((tmp_path / "a.ply").read_bytes(), 200, 10**9)
    (tmp_path / "huge.ply").write_bytes(data[: data.index(b"end_header\n") + 11 + 1024])
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        with pytest.raises(InputError, match="declares 1000000000 vertex rows"):
            read_point_cloud(tmp_path / "huge.ply")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert time.perf_counter() - t0 < 1.0
    assert peak < 10 * 2**20, peak  # plyfile would have asked for 10^9 rows (15 GB) before reading one


def test_ply_count_below_the_rows_reads_the_declared_rows(tmp_path):
    data = _binary_ply(tmp_path / "a.ply")
    (tmp_path / "fewer.ply").write_bytes(_with_count(data, 200, 150))
    assert len(read_point_cloud(tmp_path / "fewer.ply")) == 150


@pytest.mark.parametrize("newline", ["\n", "\r\n", "\r"], ids=["lf", "crlf", "cr"])
def test_ascii_ply_rows_are_counted_as_lines(tmp_path, newline):
    pts = np.random.default_rng(1).normal(size=(10, 3))
    _write_ascii_ply(tmp_path / "a.ply", pts, None)
    text = (tmp_path / "a.ply").read_text().rstrip("\n").replace("\n", newline)  # no newline after the last row
    (tmp_path / "a.ply").write_bytes(text.encode())
    with pytest.warns(UserWarning, match="no colors"):
        assert len(read_point_cloud(tmp_path / "a.ply")) == 10
    (tmp_path / "b.ply").write_bytes(text.replace("vertex 10", "vertex 11").encode())
    with pytest.raises(InputError, match="declares 11 vertex rows \\(at least 11 lines\\) but 10 lines follow"):
        read_point_cloud(tmp_path / "b.ply")


def test_ply_list_property_as_coordinate_is_refused(tmp_path):
    lines = ["ply", "format ascii 1.0", "element vertex 4", "property list uchar float x",
             "property float y", "property float z", "end_header"]
    rows = ["1 0.5 0 0", "1 1 0 0", "1 0 1 0", "1 0 0 1"]
    (tmp_path / "list.ply").write_text("\n".join(lines + rows) + "\n")
    with pytest.raises(InputError, match="property 'x' is a list"):
        read_point_cloud(tmp_path / "list.ply")


def test_non_utf8_text_files(tmp_path):
    (tmp_path / "a.xyz").write_bytes(b"0 0 0\n1 0 0\n0 1 0\n0 0 \xff1\n")
    with pytest.raises(InputError, match=r"a.xyz: not a text file of numbers \(byte 0xff is not UTF-8\)"):
        read_point_cloud(tmp_path / "a.xyz")
    pts = np.random.default_rng(1).normal(size=(10, 3))
    _write_ascii_ply(tmp_path / "a.ply", pts, None)
    data = (tmp_path / "a.ply").read_bytes()
    (tmp_path / "a.ply").write_bytes(data.replace(b"end_header\n", b"end_header\n\xe9", 1))
    with pytest.raises(InputError, match="a.ply: not a readable PLY file"):
        read_point_cloud(tmp_path / "a.ply")


def test_xyz_color_columns_say_what_was_detected(tmp_path):
    pts = np.random.default_rng(0).normal(size=(20, 3))
    np.savetxt(tmp_path / "c300.xyz", np.c_[pts, np.tile([300, 20, 20], (20, 1))], fmt="%.6g")
    with pytest.raises(InputError, match=r"colors out of range: read as 0-255 integers \(columns 4-6, values "
                                         r"above 1\), but 20 of 20 points lie outside \[0, 255\] "
                                         r"\(values from 20 to 300\)"):
        read_point_cloud(tmp_path / "c300.xyz")
    np.savetxt(tmp_path / "neg.xyz", np.c_[pts, np.tile([0.5, -0.25, 1], (20, 1))])
    with pytest.raises(InputError, match=r"read as 0-1 floats \(columns 4-6, no value above 1\), but 20 of 20"):
        read_point_cloud(tmp_path / "neg.xyz")
    rgb = np.tile([127.5, 0, 255], (20, 1))
    np.savetxt(tmp_path / "half.xyz", np.c_[pts, rgb])
    np.testing.assert_allclose(read_point_cloud(tmp_path / "half.xyz").colors, rgb / 255)


def test_ply_and_npz_colors_out_of_range_name_their_type(tmp_path):
    pts = np.random.default_rng(1).normal(size=(10, 3))
    _write_ascii_ply(tmp_path / "f.ply", pts, np.full((10, 3), 200.0), "float")
    with pytest.raises(InputError, match=r"read as 0-1 floats \(float32\), but 10 of 10 .*store 0-255 colors as "
                                         r"integers"), pytest.warns(UserWarning, match="float colors"):
        read_point_cloud(tmp_path / "f.ply")
    _write_ascii_ply(tmp_path / "i.ply", pts, np.full((10, 3), 300), "int")
    with pytest.raises(InputError, match=r"read as 0-255 integers \(int32\), but 10 of 10"):
        read_point_cloud(tmp_path / "i.ply")
    np.savez(tmp_path / "c.npz", points=pts, colors=np.full((10, 3), -3, dtype=np.int64))
    with pytest.raises(InputError, match=r"read as 0-255 integers \(int64\).*values from -3 to -3"):
        read_point_cloud(tmp_path / "c.npz")


def _npz_with_header(path: Path, old: bytes, new: bytes) -> None:
    import io
    import zipfile

    buf = io.BytesIO()
    np.save(buf, np.random.default_rng(0).normal(size=(50, 3)))
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("points.npy", buf.getvalue().replace(old, new, 1))


def test_npz_lying_shape_is_refused_before_anything_is_allocated(tmp_path):
    import tracemalloc

    _npz_with_header(tmp_path / "huge.npz", b"(50, 3)", b"(1000000000, 3)")
    tracemalloc.start()
    try:
        with pytest.raises(InputError, match=r"array 'points' declares shape \(1000000000, 3\) "
                                             r"\(24000000000 bytes\) but holds \d+ bytes"):
            read_point_cloud(tmp_path / "huge.npz")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 10 * 2**20, peak


def test_npz_corrupt_files(tmp_path):
    _npz_with_header(tmp_path / "obj.npz", b"'<f8'", b"'|O' ")
    with pytest.raises(InputError, match="array 'points' holds object, expected numbers"):
        read_point_cloud(tmp_path / "obj.npz")
    np.save(tmp_path / "plain.npy", np.eye(4, 3))
    (tmp_path / "plain.npz").write_bytes((tmp_path / "plain.npy").read_bytes())
    with pytest.raises(InputError, match=r"plain.npz: not a readable NPZ file \(BadZipFile"):
        read_point_cloud(tmp_path / "plain.npz")
    np.savez(tmp_path / "ok.npz", points=np.random.default_rng(0).normal(size=(50, 3)))
    data = (tmp_path / "ok.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) - 30])
    with pytest.raises(InputError, match="cut.npz: not a readable NPZ file"):
        read_point_cloud(tmp_path / "cut.npz")


def _textured_box(tmp_path: Path) -> Path:
    from data_gen.sample import write_mesh_obj
    from data_gen.shapes import make_shape

    write_mesh_obj(make_shape("sphere"), tmp_path / "gt.obj")
    return tmp_path / "gt.obj"


def test_corrupt_meshes_name_the_file_and_problem(tmp_path):
    box = trimesh.creation.box()
    cases = {
        "garbage.obj": (b"v 1 2\nf 1 2 3 x\n\xff\x00", r"garbage.obj: not a readable OBJ mesh \(ValueError"),
        "nan.obj": (b"v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", "1 of 3 vertices have NaN or Inf"),
        "flat.obj": (b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "the triangles have no area"),
        "cut.glb": (box.export(file_type="glb")[:300], r"cut.glb: not a readable GLB mesh \("),
        "text.glb": (b"glTF not really", r"text.glb: not a readable GLB mesh \("),
    }
    for name, (data, message) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(InputError, match=message) as info:
            read_mesh(tmp_path / name)
        assert "\n" not in str(info.value)
    obj = _textured_box(tmp_path)
    png = tmp_path / "gt.png"
    png.write_bytes(png.read_bytes()[:200])
    with pytest.raises(InputError, match=r"gt.obj: its texture image is unreadable \(OSError"):
        read_mesh(obj)


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_atomic_writes_keep_the_umask(tmp_path, umask):
    import os
    import stat

    old = os.umask(umask)
    try:
        write_point_cloud(tmp_path / "a.ply", _cloud(10))
        with atomic_path(tmp_path / "b.bin") as tmp:
            tmp.write_bytes(b"x")
        (tmp_path / "plain").write_bytes(b"x")
    finally:
        os.umask(old)
    expected = 0o666 & ~umask
    for name in ("a.ply", "b.bin", "plain"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == expected, name


# ----------------------------------------------------------------------------- output folders


def test_check_output_dir_refuses_files_and_writes_nothing(tmp_path):
    from dhsp_lite.io import check_output_dir

    (tmp_path / "afile").write_text("x")
    with pytest.raises(InputError, match="afile: exists and is not a folder"):
        check_output_dir(tmp_path / "afile")
    with pytest.raises(InputError, match=r"afile/out: cannot be a folder: .*afile is a file"):
        check_output_dir(tmp_path / "afile" / "out")
    (tmp_path / "run" / "mesh.obj").mkdir(parents=True)
    with pytest.raises(InputError, match="mesh.obj: is a folder"):
        check_output_dir(tmp_path / "run")
    assert check_output_dir(tmp_path / "new" / "deeper") == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "run"]  # nothing created
    assert (tmp_path / "afile").read_text() == "x"


def test_check_output_dir_refuses_an_unwritable_folder(tmp_path, monkeypatch):
    import os

    from dhsp_lite import io as dio

    ro = tmp_path / "ro"
    ro.mkdir()
    real_access = os.access
    monkeypatch.setattr(dio.os, "access", lambda p, mode: Path(p) != ro and real_access(p, mode))
    with pytest.raises(InputError, match="ro: folder is not writable$"):
        dio.check_output_dir(ro)
    with pytest.raises(InputError, match=r"ro/out: folder is not writable \(.*ro, where it would be created\)"):
        dio.check_output_dir(ro / "out")


@pytest.mark.skipif(not hasattr(__import__("os"), "geteuid") or __import__("os").geteuid() == 0,
                    reason="root may write into any folder")
def test_check_output_dir_refuses_a_read_only_folder(tmp_path):
    from dhsp_lite.io import check_output_dir

    ro = tmp_path / "ro"
    ro.mkdir(mode=0o555)
    try:
        with pytest.raises(InputError, match="folder is not writable"):
            check_output_dir(ro / "out")
    finally:
        ro.chmod(0o755)


def test_check_output_dir_warns_that_an_earlier_run_is_replaced(tmp_path):
    from dhsp_lite.io import OutputWarning, check_output_dir

    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "run.json").write_text("{}")
    (tmp_path / "mesh.obj").write_text("v 0 0 0\n")
    with pytest.warns(OutputWarning, match=r"holds an earlier run's files \(checkpoints/run.json, mesh.obj\); "
                                           "they will be replaced"):
        assert check_output_dir(tmp_path) == ["checkpoints/run.json", "mesh.obj"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check_output_dir(tmp_path, resume=True) == []
    (tmp_path / "checkpoints" / "run.json").unlink()
    (tmp_path / "checkpoints").rmdir()
    (tmp_path / "checkpoints").write_text("")
    with pytest.raises(InputError, match="checkpoints: is a file"):
        check_output_dir(tmp_path, resume=True)
