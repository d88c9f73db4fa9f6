"""Fuzzed input files: every run ends in a result or an ``InputError``, within a second, never another exception.

Valid PLY (ascii and binary), XYZ, NPZ, OBJ (+ MTL + PNG) and GLB files are mutated with a fixed seed:
truncated at random offsets, bytes flipped, header lines duplicated or dropped, counts, types and
indices changed, non-UTF-8 bytes inserted. Each mutated file goes through its reader
(``read_point_cloud`` / ``read_mesh``), and a share of the mesh files through ``dhsp-lite evaluate``
and ``python -m data_gen --mesh``. A failing mutation is named in the assertion message.
"""

from __future__ import annotations

import contextlib
import functools
import io
import re
import struct
import time
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image
from plyfile import PlyData, PlyElement

from data_gen.__main__ import main as data_gen_main
from data_gen.sample import sample_colored_points, write_mesh_obj
from dhsp_lite.cli import main as cli_main
from dhsp_lite.evaluation import metrics
from dhsp_lite.io import InputError, PointCloud, read_mesh, read_point_cloud, write_point_cloud

SEED = 18
N_READER = 250  # mutations per format for the readers
N_COMMAND = 60  # mutations per mesh format for each of evaluate and data_gen --mesh
CALL_LIMIT_S = 1.0  # every run of a reader or a command on these small files (typically 2-30 ms)
POINT_COUNTS = (0, 1, 3, -1, 10**9, 10**19)

Mutation = Callable[[bytes, np.random.Generator], tuple[bytes, str]]


# ----------------------------------------------------------------------------- valid files


def _textured_sphere() -> trimesh.Trimesh:
    """An icosphere (320 faces) with spherical uv and a 32 x 32 colour texture."""
    sphere = trimesh.creation.icosphere(subdivisions=2)
    v = sphere.vertices
    uv = np.c_[0.5 + np.arctan2(v[:, 1], v[:, 0]) / (2 * np.pi), 0.5 + np.arcsin(np.clip(v[:, 2], -1, 1)) / np.pi]
    pixels = (np.random.default_rng(0).random((32, 32, 3)) * 255).astype(np.uint8)
    visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(pixels))
    return trimesh.Trimesh(v, sphere.faces, visual=visual, process=False)


@pytest.fixture(scope="module")
def valid(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One valid file of each fuzzed kind (the OBJ with its MTL and PNG beside it)."""
    root = tmp_path_factory.mktemp("valid")
    mesh = _textured_sphere()
    cloud = sample_colored_points(mesh, 300, seed=0)
    cloud = PointCloud(cloud.points, cloud.colors, cloud.points / np.linalg.norm(cloud.points, axis=1)[:, None])
    write_point_cloud(root / "binary.ply", cloud, binary=True)
    write_point_cloud(root / "ascii.ply", cloud, binary=False)
    faces = np.array([(tuple(f),) for f in mesh.faces], dtype=[("vertex_indices", "i4", (3,))])
    vertex = np.array([tuple(v) for v in mesh.vertices], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    PlyData([PlyElement.describe(vertex, "vertex"), PlyElement.describe(faces, "face")]).write(
        str(root / "faces.ply"))
    np.savetxt(root / "cloud.xyz", np.c_[cloud.points, np.round(cloud.colors * 255)], fmt="%.6g")
    np.savez(root / "cloud.npz", points=cloud.points, colors=cloud.colors, normals=cloud.normals)
    write_mesh_obj(mesh, root / "mesh.obj")
    (root / "mesh.glb").write_bytes(mesh.export(file_type="glb"))
    return {
        "ply-binary": root / "binary.ply", "ply-faces": root / "faces.ply", "ply-ascii": root / "ascii.ply", "xyz": root / "cloud.xyz",
        "npz": root / "cloud.npz", "obj": root / "mesh.obj", "png": root / "gt.png", "glb": root / "mesh.glb",
    }


# ----------------------------------------------------------------------------- mutations


def truncate(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """Cut the file at a random offset (a failed copy)."""
    at = int(rng.integers(1, len(data)))
    return data[:at], f"truncated at {at}"


def flip(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """XOR 1 to 8 random bytes with random non-zero values."""
    out = bytearray(data)
    at = rng.integers(0, len(data), size=int(rng.integers(1, 9)))
    for i in at:
        out[i] ^= int(rng.integers(1, 256))
    return bytes(out), f"bytes flipped at {sorted(at.tolist())}"


def non_utf8(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """Insert bytes that are not UTF-8 at a random offset."""
    at = int(rng.integers(0, len(data)))
    return data[:at] + b"\xff\xfe\xc3" + data[at:], f"non-UTF-8 bytes at {at}"


def _header_end(data: bytes) -> int:
    end = data.find(b"end_header")
    return len(data) if end < 0 else end


def _lines(data: bytes, upto: int | None = None) -> tuple[list[bytes], int]:
    """The file's lines (kept ends) and how many of them lie before ``upto``."""
    lines = data.splitlines(keepends=True)
    if upto is None:
        return lines, len(lines)
    return lines, data[:upto].count(b"\n") + 1


def dup_line(data: bytes, rng: np.random.Generator, header: bool = True) -> tuple[bytes, str]:
    """Duplicate one line (of the PLY header when ``header``)."""
    lines, n = _lines(data, _header_end(data) if header else None)
    i = int(rng.integers(0, n))
    return b"".join(lines[: i + 1] + lines[i:]), f"line {i} duplicated"


def drop_line(data: bytes, rng: np.random.Generator, header: bool = True) -> tuple[bytes, str]:
    """Drop one line (of the PLY header when ``header``)."""
    lines, n = _lines(data, _header_end(data) if header else None)
    i = int(rng.integers(0, n))
    return b"".join(lines[:i] + lines[i + 1 :]), f"line {i} dropped"


def ply_count(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """Change an element's count in the header: a lie in either direction."""
    elements = list(re.finditer(rb"element (\w+) (\d+)", data[: _header_end(data)]))
    match = elements[int(rng.integers(0, len(elements)))]
    n = int(match.group(2))
    new = int(rng.choice([*POINT_COUNTS, n - 1, n + 1, 2 * n]))
    return data[: match.start(2)] + str(new).encode() + data[match.end(2) :], f"count {n} -> {new}"


PLY_TYPES = ("char", "uchar", "short", "ushort", "int", "uint", "float", "double", "int8", "float64",
             "list uchar int", "list int float", "list uchar uchar", "bogus")


def ply_type(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """Give one property another type (a list, a narrower or wider number, an unknown name)."""
    props = list(re.finditer(rb"property (\w+) (\w+)\n", data[: _header_end(data)]))
    prop = props[int(rng.integers(0, len(props)))]
    new = str(rng.choice(PLY_TYPES)).encode()
    return data[: prop.start(1)] + new + data[prop.end(1) :], f"{prop.group(2).decode()} typed {new.decode()}"


def ply_format(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """Claim another encoding than the body has."""
    new = str(rng.choice(["ascii", "binary_little_endian", "binary_big_endian", "binary"])).encode()
    return re.sub(rb"format \w+", b"format " + new, data, count=1), f"format {new.decode()}"


XYZ_TOKENS = ("nan", "inf", "-1e400", "1e30", "300", "-5", "x", "0x1F", "", "1 2")


def xyz_token(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """Replace one number by another token (NaN, overflow, out-of-range colour, text, nothing, two)."""
    tokens = list(re.finditer(rb"\S+", data))
    tok = tokens[int(rng.integers(0, len(tokens)))]
    new = str(rng.choice(XYZ_TOKENS)).encode()
    return data[: tok.start()] + new + data[tok.end() :], f"token {tok.group().decode()!r} -> {new.decode()!r}"


def obj_index(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """Point one face corner at a vertex (or uv) that does not exist."""
    faces = list(re.finditer(rb"^f (\d+)", data, flags=re.M))
    face = faces[int(rng.integers(0, len(faces)))]
    new = str(rng.choice(["0", "-1", "-100000", "100000", "1000000000", "x", "1/999999"])).encode()
    return data[: face.start(1)] + new + data[face.end(1) :], f"face index {face.group(1).decode()} -> {new.decode()}"


def obj_line(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """Replace one line by a malformed one."""
    lines, n = _lines(data)
    i = int(rng.integers(0, n))
    new = bytes(rng.choice([b"f 1 2\n", b"v 1 2\n", b"v nan 0 0\n", b"vt inf 0\n", b"mtllib missing.mtl\n",
                            b"usemtl nowhere\n", b"f\n", b"v 1e400 0 0\n"]))
    return b"".join(lines[:i] + [new] + lines[i + 1 :]), f"line {i} -> {new!r}"


def _npz_members(data: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def _npz(members: dict[str, bytes]) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as archive:
        for name, blob in members.items():
            archive.writestr(name, blob)
    return out.getvalue()


NPY_HEADERS = ((rb"\(300, 3\)", [b"(1000000000, 3)", b"(300,)", b"(3, 300)", b"(300, 4)", b"(0, 3)", b"()",
                                 b"(-1, 3)", b"(300, 3, 1)"]),
               (rb"'<f8'", [b"'<U8'", b"'|O'", b"'<c16'", b"'|b1'", b"'<i8'", b"'>f4'", b"'|V8'", b"'bogus'"]))


def npz_header(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """Give one stored array a lying shape or another dtype, and zip it again (the CRC stays right)."""
    members = _npz_members(data)
    name = str(rng.choice(sorted(members)))
    pattern, choices = NPY_HEADERS[int(rng.integers(0, 2))]
    new = bytes(rng.choice(choices))
    blob = re.sub(pattern, new, members[name], count=1)
    return _npz({**members, name: blob}), f"{name} header {pattern.decode()} -> {new.decode()}"


def npz_member(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """Truncate or drop one stored array, or rename it, and zip again."""
    members = _npz_members(data)
    name = str(rng.choice(sorted(members)))
    how = str(rng.choice(["truncate", "drop", "rename"]))
    if how == "truncate":
        members[name] = members[name][: int(rng.integers(0, len(members[name])))]
    elif how == "drop":
        del members[name]
    else:
        members["other.npy"] = members.pop(name)
    return _npz(members), f"{name} {how}"


def _glb_parts(data: bytes) -> tuple[dict, bytes]:
    json_len = struct.unpack_from("<I", data, 12)[0]
    import json

    return json.loads(data[20 : 20 + json_len]), data[20 + json_len :]


def _glb(doc: dict, rest: bytes) -> bytes:
    import json

    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<I4s", len(text), b"JSON") + text + rest
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


GLB_KEYS = ("count", "byteLength", "byteOffset", "byteStride", "componentType", "bufferView", "indices",
            "POSITION", "TEXCOORD_0", "source", "index", "material", "mesh")


def _numbers(node: object, path: tuple = ()) -> list[tuple]:
    """Paths to the integer fields of GLB_KEYS in a glTF document."""
    found = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else []
    for key, value in items:
        if isinstance(value, int) and not isinstance(value, bool) and key in GLB_KEYS:
            found.append((*path, key))
        found += _numbers(value, (*path, key))
    return found


def glb_json(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """Change one count, length, offset, stride or index in the glTF JSON (chunk lengths kept right)."""
    doc, rest = _glb_parts(data)
    where = _numbers(doc)
    path = where[int(rng.integers(0, len(where)))]
    node = doc
    for key in path[:-1]:
        node = node[key]
    old = node[path[-1]]
    node[path[-1]] = int(rng.choice([0, 1, -1, old - 1, old + 1, 2 * old + 7, 10**9, 2**31, 2**63 - 1]))
    return _glb(doc, rest), f"{'/'.join(map(str, path))} {old} -> {node[path[-1]]}"


def glb_length(data: bytes, rng: np.random.Generator) -> tuple[bytes, str]:
    """Make the file header or a chunk header lie about a length."""
    at = int(rng.choice([8, 12, 20 + struct.unpack_from("<I", data, 12)[0]]))
    new = int(rng.choice([0, 3, 2**31, 2**32 - 1, len(data) * 2]))
    return data[:at] + struct.pack("<I", new) + data[at + 4 :], f"length at {at} -> {new}"


TEXT = (truncate, flip, non_utf8)
PLY_HEADER = (dup_line, drop_line, ply_count, ply_type, ply_format)
MUTATIONS: dict[str, tuple[Mutation, ...]] = {
    "ply-binary": (*TEXT, *PLY_HEADER),
    "ply-faces": (*TEXT, *PLY_HEADER),
    "ply-ascii": (*TEXT, *PLY_HEADER, xyz_token),
    "xyz": (*TEXT, functools.partial(dup_line, header=False), functools.partial(drop_line, header=False),
            xyz_token, xyz_token),
    "npz": (truncate, flip, npz_header, npz_header, npz_member),
    "obj": (*TEXT, functools.partial(dup_line, header=False), functools.partial(drop_line, header=False),
            obj_index, obj_index, obj_line),
    "png": (truncate, flip),
    "glb": (truncate, flip, glb_json, glb_json, glb_json, glb_length),
}


def mutants(valid: dict[str, Path], kind: str, n: int, folder: Path, seed: int) -> list[tuple[Path, str]]:
    """``n`` mutated copies of the valid ``kind`` file in ``folder``, deterministic for ``seed``.

    A mutated texture (``png``) is written beside a copy of the OBJ and MTL that name it,
    so the returned path is then the OBJ.
    """
    rng = np.random.default_rng(seed)
    source = valid[kind]
    data = source.read_bytes()
    out = []
    for i in range(n):
        mutation = MUTATIONS[kind][int(rng.integers(0, len(MUTATIONS[kind])))]
        blob, what = mutation(data, rng)
        if kind == "png":
            where = folder / f"png{i:03d}"
            where.mkdir()
            for name in ("mesh.obj", "mesh.mtl"):
                (where / name).write_bytes((source.parent / name).read_bytes())
            (where / source.name).write_bytes(blob)
            out.append((where / "mesh.obj", f"png: {what}"))
            continue
        path = folder / f"{kind}{i:03d}{source.suffix}"
        if kind == "obj":  # keep the material library and texture reachable
            path = source.parent / f"fuzz{i:03d}.obj"
        path.write_bytes(blob)
        out.append((path, f"{kind}: {what}"))
    return out


# ----------------------------------------------------------------------------- runs


def _timed(call: Callable[[], object]) -> tuple[object, float]:
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = call()
    return result, time.perf_counter() - t0


def _read_outcome(reader: Callable, path: Path, what: str, problems: list[str]) -> str:
    """``"ok"`` or ``"error"`` (an InputError with a one-line message naming the file); else a problem."""
    try:
        _, seconds = _timed(lambda: reader(path))
        outcome = "ok"
    except InputError as err:
        seconds = 0.0
        if "\n" in str(err) or str(path) not in str(err):
            problems.append(f"{what}: message not one line naming the file: {err!r}")
        outcome = "error"
    except Exception as err:  # the defect this test looks for
        problems.append(f"{what}: {type(err).__name__}: {err}")
        return "crash"
    if seconds > CALL_LIMIT_S:
        problems.append(f"{what}: took {seconds:.2f} s")
    return outcome


READERS = {"ply-binary": read_point_cloud, "ply-faces": read_point_cloud, "ply-ascii": read_point_cloud, "xyz": read_point_cloud,
           "npz": read_point_cloud, "obj": read_mesh, "png": read_mesh, "glb": read_mesh}


@pytest.mark.parametrize("kind", sorted(READERS))
def test_fuzzed_files_end_in_a_result_or_an_input_error(valid, tmp_path, kind) -> None:
    reader = READERS[kind]
    reader(valid["obj" if kind == "png" else kind])  # warm up imports outside the timed calls
    seed = SEED * 100 + sorted(READERS).index(kind)
    problems: list[str] = []
    outcomes = [_read_outcome(reader, path, what, problems)
                for path, what in mutants(valid, kind, N_READER, tmp_path, seed)]
    assert not problems, "\n".join(problems[:20])
    # the mutations reach both ends: some files stay readable, most are refused
    assert outcomes.count("error") >= N_READER // 4, outcomes.count("error")
    assert outcomes.count("ok") >= 1


def _command(argv_main: Callable[[], int]) -> tuple[int, list[str], float]:
    """Run a command's ``main``; returns the exit code, its stderr lines and the seconds taken."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code, seconds = _timed(argv_main)
        except SystemExit as stop:  # argparse's own exit
            code, seconds = stop.code, 0.0
    return int(code), err.getvalue().strip().splitlines(), seconds


@pytest.mark.parametrize("kind", ["obj", "png", "glb"])
def test_fuzzed_meshes_through_evaluate_and_data_gen(valid, tmp_path, monkeypatch, kind) -> None:
    """``dhsp-lite evaluate`` (either side) and ``data_gen --mesh``: exit 0, or exit 2 after one error line."""
    # the commands' code paths with fewer samples, so that a run takes milliseconds
    monkeypatch.setattr(metrics, "geometry_metrics",
                        functools.partial(metrics.geometry_metrics, n_samples=3000, emd_samples=100))
    good = str(valid["obj" if kind == "png" else kind])
    assert cli_main(["evaluate", good, good]) == 0  # warm up
    problems: list[str] = []
    codes = []
    seed = SEED * 1000 + ["obj", "png", "glb"].index(kind)
    for i, (path, what) in enumerate(mutants(valid, kind, N_COMMAND, tmp_path, seed)):
        pair = [str(path), good] if i % 2 == 0 else [good, str(path)]
        out = tmp_path / f"gen{i:03d}"
        for name, run, prefix in (
            ("evaluate", lambda pair=pair: cli_main(["evaluate", *pair]), "dhsp-lite: error:"),
            ("data_gen", lambda path=path, out=out: data_gen_main(["--mesh", str(path), "--points", "200",
                                                                   "-o", str(out)]), "python -m data_gen: error:"),
        ):
            try:
                code, lines, seconds = _command(run)
            except Exception as err:  # the defect this test looks for
                problems.append(f"{name} {what}: {type(err).__name__}: {err}")
                continue
            codes.append(code)
            errors = [line for line in lines if line.startswith(prefix)]
            if code not in (0, 2) or (code == 2 and len(errors) != 1) or seconds > CALL_LIMIT_S:
                problems.append(f"{name} {what}: exit {code} in {seconds:.2f} s, stderr {lines[-3:]}")
            if name == "data_gen" and code == 2 and out.exists():
                problems.append(f"{name} {what}: wrote {sorted(p.name for p in out.iterdir())} and failed")
    assert not problems, "\n".join(problems[:20])
    assert codes.count(2) >= N_COMMAND // 4 and codes.count(0) >= 1
