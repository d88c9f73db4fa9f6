"""Reading and writing colored point clouds and meshes.

Point clouds come from PLY (ascii or binary; uchar, ushort or float colors;
normals optional), XYZ/TXT (``x y z [r g b]`` per line) and NPZ (arrays
``points`` and optionally ``colors`` and ``normals``). Every reader checks its
input and raises an :class:`InputError` (a :class:`ValueError`) that names the
file and the problem, whatever the file holds: a truncated or corrupt file, a
header whose counts exceed the file (checked before anything is allocated), a
non-UTF-8 text file. Every writer writes to a temporary file (created with the
user's umask) and renames it, so no half-written file is left under a final
name. :func:`check_output_dir` checks an output folder before any work.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import secrets
import warnings
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

POINT_EXTENSIONS = (".ply", ".xyz", ".txt", ".npz")
MESH_EXTENSIONS = (".obj", ".glb", ".gltf", ".ply", ".off", ".stl")
MIN_POINTS = 4
RUN_FILES = ("checkpoints/run.json", "mesh.obj")  # what an earlier run leaves in its output folder
OUTPUT_FILES = ("mesh.obj", "mesh.mtl", "mesh.png", "mesh.glb", "report.json")
NPZ_ARRAYS = ("points", "colors", "normals")
MAX_ZIP_RATIO = 1100  # deflate expands at most ~1032 : 1; a larger claim is a lie or a zip bomb


class InputError(ValueError):
    """Bad input file or data; the message names the file and the problem."""


class OutputWarning(UserWarning):
    """An output folder holds an earlier run's files, which the new run replaces."""


@dataclass
class PointCloud:
    """A colored point cloud.

    Attributes:
        points: float64 array of shape (N, 3).
        colors: float64 array of shape (N, 3) in [0, 1], or None.
        normals: float64 array of shape (N, 3), or None.
    """

    points: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.points = np.asarray(self.points, dtype=np.float64)
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {self.points.shape}")
        for name in ("colors", "normals"):
            value = getattr(self, name)
            if value is not None:
                value = np.asarray(value, dtype=np.float64)
                if value.shape != self.points.shape:
                    raise ValueError(
                        f"{name} must have the shape of points {self.points.shape}, got {value.shape}"
                    )
                setattr(self, name, value)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def has_colors(self) -> bool:
        """Whether the cloud carries colors."""
        return self.colors is not None

    def subset(self, index: np.ndarray) -> PointCloud:
        """Return the points selected by ``index`` (indices or a boolean mask)."""
        return PointCloud(
            self.points[index],
            None if self.colors is None else self.colors[index],
            None if self.normals is None else self.normals[index],
        )


# ----------------------------------------------------------------------------- atomic writes


def _new_temp_file(folder: Path, stem: str, suffix: str) -> Path:
    """Create an empty, unique file in ``folder`` with mode ``0666 & ~umask``.

    ``tempfile.mkstemp`` would make it 0600, and the rename would keep that.

    Args:
        folder: an existing folder.
        stem: the final file's stem (the name starts with ``.stem.``).
        suffix: the final file's extension.

    Returns:
        The path of the new file.
    """
    while True:
        path = folder / f".{stem}.{secrets.token_hex(4)}.tmp{suffix}"
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        return path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it to ``path`` on success.

    Write the file to the yielded path. If the block raises, the temporary
    file is removed and ``path`` is left as it was. The file gets the mode a
    plain ``open`` would give it (``0666 & ~umask``).

    Args:
        path: the final file name.

    Yields:
        A temporary path in the same folder with the same extension.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp_path = _new_temp_file(path.parent, path.stem, path.suffix)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


# ----------------------------------------------------------------------------- output folders


def _nearest_existing(path: Path) -> Path:
    """``path`` itself or its closest ancestor that exists (a dangling link counts as existing)."""
    while not os.path.lexists(path) and path.parent != path:
        path = path.parent
    return path


def check_writable_dir(path: str | os.PathLike) -> Path:
    """Check that ``path`` is a folder, or can be made one, that this user may write into.

    Nothing is created or written.

    Args:
        path: the output folder (it need not exist yet).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        InputError: ``path`` or one of its ancestors is a file, or the folder
            (or the ancestor it would be created in) is not writable.
    """
    path = Path(path)
    absolute = path.absolute()
    base = _nearest_existing(absolute)
    if not base.is_dir():
        detail = "exists and is not a folder" if base == absolute else f"cannot be a folder: {base} is a file"
        raise InputError(f"{path}: {detail}")
    if not os.access(base, os.W_OK | os.X_OK):
        where = "" if base == absolute else f" ({base}, where it would be created)"
        raise InputError(f"{path}: folder is not writable{where}")
    return path


def check_output_dir(path: str | os.PathLike, resume: bool = False) -> list[str]:
    """Check a reconstruction's output folder before any work starts.

    Nothing is created or written. A folder that holds an earlier run's files
    (``checkpoints/run.json`` or ``mesh.obj``) is used anyway: without
    ``resume`` those files are replaced, and an :class:`OutputWarning` says so.

    Args:
        path: the output folder (it need not exist yet).
        resume: whether the run continues from the folder's checkpoints.

    Returns:
        The earlier run's files that the run replaces (empty with ``resume``).

    Raises:
        InputError: see :func:`check_writable_dir`; also when an output name
            (``mesh.obj``, ..., ``checkpoints``) is taken by the wrong kind of entry.
    """
    path = check_writable_dir(path)
    for name in OUTPUT_FILES:
        if (path / name).is_dir():
            raise InputError(f"{path / name}: is a folder, but the result file goes there")
    ckpt = path / "checkpoints"
    if os.path.lexists(ckpt) and not ckpt.is_dir():
        raise InputError(f"{ckpt}: is a file, but the checkpoints folder goes there")
    found = [] if resume else [name for name in RUN_FILES if (path / name).exists()]
    if found:
        warnings.warn(
            f"{path}: holds an earlier run's files ({', '.join(found)}); they will be replaced "
            "(use --resume / resume=True to continue that run instead)",
            OutputWarning,
            stacklevel=2,
        )
    return found


# ----------------------------------------------------------------------------- validation


def _check_file(path: Path, extensions: tuple[str, ...], what: str) -> None:
    if not path.exists():
        raise InputError(f"{path}: file not found")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, expected a {what} file")
    if path.suffix.lower() not in extensions:
        raise InputError(
            f"{path}: unknown extension {path.suffix!r} for a {what} (use one of {', '.join(extensions)})"
        )
    if path.stat().st_size == 0:
        raise InputError(f"{path}: file is empty")


def validate_point_cloud(pc: PointCloud, source: str = "input", drop_invalid: bool = False) -> PointCloud:
    """Check a point cloud and return it (without invalid rows if asked).

    Args:
        pc: the cloud.
        source: name used in error messages (usually the file name).
        drop_invalid: drop rows with NaN/Inf coordinates or colors instead of failing.

    Returns:
        The checked cloud.

    Raises:
        InputError: fewer than 4 points, NaN/Inf rows, colors outside [0, 1],
            only duplicate points, or all points on a line or a plane.
    """
    bad = ~np.isfinite(pc.points).all(axis=1)
    if pc.colors is not None:
        bad |= ~np.isfinite(pc.colors).all(axis=1)
    if bad.any():
        if not drop_invalid:
            raise InputError(
                f"{source}: {int(bad.sum())} of {len(pc)} points have NaN or Inf values "
                "(pass drop_invalid=True / --drop-invalid to drop them)"
            )
        warnings.warn(f"{source}: dropped {int(bad.sum())} points with NaN or Inf values", stacklevel=2)
        pc = pc.subset(~bad)
    if len(pc) < MIN_POINTS:
        raise InputError(f"{source}: {len(pc)} points, at least {MIN_POINTS} are needed")
    if pc.colors is not None and (pc.colors.min() < 0.0 or pc.colors.max() > 1.0):
        raise InputError(
            f"{source}: colors out of range [{pc.colors.min():.4g}, {pc.colors.max():.4g}]; "
            "a PointCloud's colors must lie in [0, 1]"
        )
    unique = np.unique(pc.points, axis=0)
    if len(unique) < MIN_POINTS:
        raise InputError(f"{source}: only {len(unique)} distinct point(s); the points are duplicates")
    centered = unique - unique.mean(axis=0)
    sv = np.linalg.svd(centered[:: max(1, len(centered) // 20000)], compute_uv=False)
    if sv[1] <= 1e-9 * sv[0]:
        raise InputError(f"{source}: all points lie on a line; a surface needs 3D extent")
    if sv[2] <= 1e-9 * sv[0]:
        raise InputError(f"{source}: all points lie on a plane; a surface needs 3D extent")
    return pc


# ----------------------------------------------------------------------------- readers


def _reason(err: BaseException, limit: int = 200) -> str:
    """A library exception as one short printable line: ``Class: message``."""
    text = " ".join(str(err).split())
    text = "".join(c if c.isprintable() else "?" for c in text)
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


@contextlib.contextmanager
def _parse_errors(path: Path, problem: str) -> Iterator[None]:
    """Turn whatever a file parser raises into an :class:`InputError` naming the file.

    Parsers (plyfile, zipfile, trimesh) raise many kinds of exception on a
    corrupt file; each becomes ``PATH: problem (Class: message)``. An
    :class:`InputError` raised inside passes unchanged.

    Args:
        path: the file being read.
        problem: what to say, e.g. ``"not a readable PLY file"``.
    """
    try:
        yield
    except InputError:
        raise
    except Exception as err:
        raise InputError(f"{path}: {problem} ({_reason(err)})") from err


def _check_color_range(rgb: np.ndarray, source: str, detected: str, top: float, advice: str = "") -> None:
    """Fail when finite color values lie outside ``[0, top]``, saying how they were read.

    Args:
        rgb: (N, 3) color values as stored.
        source: the file name, for the message.
        detected: how the values were read, e.g. ``"0-255 integers (int32)"``.
        top: the largest allowed value (1 or 255).
        advice: appended to the message.

    Raises:
        InputError: ``FILE: colors out of range: read as ..., but K of N points lie outside [0, top] ...``.
    """
    finite = np.isfinite(rgb)
    with np.errstate(invalid="ignore"):
        outside = (finite & ((rgb < 0) | (rgb > top))).any(axis=1)
    if outside.any():
        values = rgb[finite]
        raise InputError(
            f"{source}: colors out of range: read as {detected}, but {int(outside.sum())} of {len(rgb)} "
            f"points lie outside [0, {top:g}] (values from {values.min():.6g} to {values.max():.6g}){advice}"
        )


def _colors_from_array(rgb: np.ndarray, source: str) -> np.ndarray:
    """Convert stored color values (PLY properties, NPZ arrays) to floats in [0, 1].

    ``uint8`` is divided by 255, ``uint16`` by 65535 (with a warning), other
    integers by 255 (they must lie in 0-255), floats are kept (they must lie
    in [0, 1]).

    Raises:
        InputError: values outside the range their type implies.
    """
    if rgb.dtype == np.uint8:
        return rgb.astype(np.float64) / 255.0
    if rgb.dtype == np.uint16:
        warnings.warn(f"{source}: 16-bit colors, scaled by 1/65535", stacklevel=3)
        return rgb.astype(np.float64) / 65535.0
    if np.issubdtype(rgb.dtype, np.integer):
        _check_color_range(rgb, source, f"0-255 integers ({rgb.dtype})", 255.0)
        return rgb.astype(np.float64) / 255.0
    _check_color_range(rgb, source, f"0-1 floats ({rgb.dtype})", 1.0,
                       "; store 0-255 colors as integers (uchar)")
    return rgb.astype(np.float64)


def _xyz_colors(rgb: np.ndarray, source: str) -> np.ndarray:
    """Colors of text columns 4-6: 0-1 floats when no value exceeds 1, else 0-255 values.

    Raises:
        InputError: values outside the range detected.
    """
    finite = rgb[np.isfinite(rgb)]
    if finite.size == 0 or finite.max() <= 1.0:
        _check_color_range(rgb, source, "0-1 floats (columns 4-6, no value above 1)", 1.0)
        return rgb
    kind = "integers" if np.array_equal(finite, np.round(finite)) else "values"
    _check_color_range(rgb, source, f"0-255 {kind} (columns 4-6, values above 1)", 255.0)
    return rgb / 255.0


def _ply_row_bytes(element, byte_order: str) -> int:
    """The fewest bytes one binary row of a plyfile element takes (a list counts as empty)."""
    from plyfile import PlyListProperty

    size = 0
    for prop in element.properties:
        dtype = prop.list_dtype(byte_order)[0] if isinstance(prop, PlyListProperty) else prop.dtype(byte_order)
        size += np.dtype(dtype).itemsize
    return size


def _count_lines(stream: io.BufferedIOBase) -> int:
    """Lines from the stream's position to its end, as universal newlines count them, in 1 MiB chunks.

    LF, CRLF and CR each end a line (plyfile reads ascii PLY through such a text stream).
    """
    lf = cr = crlf = 0
    last = b""
    while chunk := stream.read(1 << 20):
        lf += chunk.count(b"\n")
        cr += chunk.count(b"\r")
        crlf += chunk.count(b"\r\n") + (last == b"\r" and chunk[:1] == b"\n")
        last = chunk[-1:]
    return lf + cr - crlf + (last not in (b"", b"\n", b"\r"))


def _check_ply_counts(path: Path) -> None:
    """Compare a PLY header's row counts with what follows the header, before anything is allocated.

    plyfile allocates every element's rows as the header declares them, so a
    lying header (10^9 vertices in a 1 KB file) is caught here: binary rows
    need their byte size each, ascii rows a line each.

    Raises:
        InputError: a negative count, or more rows declared than the file can hold.
        PlyHeaderParseError: from plyfile, for a malformed header.
    """
    from plyfile import PlyData

    with open(path, "rb") as stream:
        header = PlyData._parse_header(stream)  # plyfile's own header parser; reads the header only
        if header.text:
            unit, have = "lines", _count_lines(stream)
            need = sum(e.count for e in header.elements)
        else:
            unit, have = "bytes", path.stat().st_size - stream.tell()
            need = sum(e.count * _ply_row_bytes(e, header.byte_order) for e in header.elements)
    declared = " + ".join(f"{e.count} {e.name}" for e in header.elements)
    if any(e.count < 0 for e in header.elements):
        raise InputError(f"{path}: not a readable PLY file: the header declares {declared} rows")
    if need > have:
        raise InputError(
            f"{path}: not a readable PLY file: the header declares {declared} rows (at least {need} {unit}) "
            f"but {have} {unit} follow it (a truncated or corrupt file)"
        )


def _ply_column(data: np.ndarray, name: str, path: Path) -> np.ndarray:
    """One numeric property of the PLY vertices (a list property is refused)."""
    if data.dtype[name].kind not in "biuf":
        raise InputError(f"{path}: PLY property '{name}' is a list, expected one number per vertex")
    return data[name]


def _read_ply(path: Path) -> PointCloud:
    from plyfile import PlyData

    with _parse_errors(path, "not a readable PLY file"):
        _check_ply_counts(path)
        ply = PlyData.read(str(path))
    if "vertex" not in ply:
        raise InputError(f"{path}: PLY file has no 'vertex' element")
    v = ply["vertex"].data
    names = v.dtype.names or ()
    if not {"x", "y", "z"} <= set(names):
        raise InputError(f"{path}: PLY vertices lack x, y, z properties")
    points = np.stack([_ply_column(v, k, path) for k in "xyz"], axis=1).astype(np.float64)
    colors = None
    for keys in (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue")):
        if set(keys) <= set(names):
            rgb = np.stack([_ply_column(v, k, path) for k in keys], axis=1)
            if not np.issubdtype(rgb.dtype, np.integer):
                warnings.warn(f"{path}: float colors, read as values in [0, 1]", stacklevel=2)
            colors = _colors_from_array(rgb, str(path))
            break
    normals = None
    if {"nx", "ny", "nz"} <= set(names):
        normals = np.stack([_ply_column(v, k, path) for k in ("nx", "ny", "nz")], axis=1).astype(np.float64)
    return PointCloud(points, colors, normals)


def _read_xyz(path: Path) -> PointCloud:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data = np.loadtxt(path, ndmin=2, comments="#")
    except UnicodeDecodeError as err:
        raise InputError(f"{path}: not a text file of numbers (byte {err.object[err.start]:#04x} is not UTF-8)") from err
    except Exception as err:  # loadtxt: ValueError for a bad table; anything else is a broken file too
        raise InputError(f"{path}: not a table of numbers ({_reason(err)})") from err
    if data.size == 0:
        raise InputError(f"{path}: file holds no points")
    if data.shape[1] not in (3, 6, 9):
        raise InputError(f"{path}: expected 3 (x y z), 6 (x y z r g b) or 9 columns, got {data.shape[1]}")
    colors = _xyz_colors(data[:, 3:6], str(path)) if data.shape[1] >= 6 else None
    normals = data[:, 6:9] if data.shape[1] == 9 else None
    return PointCloud(data[:, :3], colors, normals)


def _npy_member(archive: zipfile.ZipFile, name: str, path: Path) -> np.ndarray:
    """One ``.npy`` array of an NPZ archive, its declared size checked before anything is allocated.

    ``numpy.load`` allocates the shape an array's header declares before it
    reads the data; here the header is read first and compared with the bytes
    that follow it.

    Raises:
        InputError: a size the member cannot hold, or Python objects in it.
    """
    info = archive.getinfo(name)
    if info.file_size > MAX_ZIP_RATIO * info.compress_size + 4096:
        raise InputError(f"{path}: not a readable NPZ file: {name} claims {info.file_size} bytes "
                         f"from {info.compress_size} compressed")
    stream = io.BytesIO(archive.read(name))
    version = np.lib.format.read_magic(stream)
    read_header = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}
    if version not in read_header:
        raise InputError(f"{path}: not a readable NPZ file: {name} has .npy format version {version}")
    shape, _, dtype = read_header[version](stream)
    if dtype.hasobject or dtype.kind not in "biuf":
        raise InputError(f"{path}: array {name[:-4]!r} holds {dtype}, expected numbers")
    need, have = math.prod(shape) * dtype.itemsize, len(stream.getbuffer()) - stream.tell()
    if need > have:
        raise InputError(f"{path}: not a readable NPZ file: array {name[:-4]!r} declares shape {shape} "
                         f"({need} bytes) but holds {have} bytes")
    stream.seek(0)
    return np.lib.format.read_array(stream, allow_pickle=False)


def _read_npz(path: Path) -> PointCloud:
    with _parse_errors(path, "not a readable NPZ file"), zipfile.ZipFile(path) as archive:
        stored = set(archive.namelist())
        if "points.npy" not in stored:
            raise InputError(f"{path}: NPZ file has no 'points' array")
        arrays = {key: _npy_member(archive, f"{key}.npy", path) for key in NPZ_ARRAYS if f"{key}.npy" in stored}
    colors = arrays.get("colors")
    if colors is not None:
        colors = _colors_from_array(colors, str(path))
    try:
        return PointCloud(arrays["points"], colors, arrays.get("normals"))
    except ValueError as err:
        raise InputError(f"{path}: {err}") from err


def read_point_cloud(path: str | os.PathLike, drop_invalid: bool = False) -> PointCloud:
    """Read and check a colored point cloud.

    Args:
        path: a ``.ply``, ``.xyz``, ``.txt`` or ``.npz`` file.
        drop_invalid: drop NaN/Inf rows (with a warning) instead of failing.

    Returns:
        The cloud; ``colors`` is None when the file has none (a warning says
        that the texture stages will be skipped).

    Raises:
        InputError: naming the file and the problem (see :func:`validate_point_cloud`).
    """
    path = Path(path)
    _check_file(path, POINT_EXTENSIONS, "point cloud")
    ext = path.suffix.lower()
    reader = {".ply": _read_ply, ".xyz": _read_xyz, ".txt": _read_xyz, ".npz": _read_npz}[ext]
    pc = reader(path)
    if len(pc) == 0:
        raise InputError(f"{path}: file holds no points")
    pc = validate_point_cloud(pc, str(path), drop_invalid=drop_invalid)
    if pc.colors is None:
        warnings.warn(f"{path}: no colors; geometry only, texture stages will be skipped", stacklevel=2)
    return pc


def write_point_cloud(path: str | os.PathLike, pc: PointCloud, binary: bool = True) -> None:
    """Write a point cloud as PLY (float xyz, uchar colors, float normals), atomically.

    Args:
        path: the ``.ply`` file to write.
        pc: the cloud.
        binary: binary little-endian (default) or ascii.
    """
    from plyfile import PlyData, PlyElement

    fields = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    if pc.normals is not None:
        fields += [("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
    if pc.colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    data = np.empty(len(pc), dtype=fields)
    data["x"], data["y"], data["z"] = pc.points.T
    if pc.normals is not None:
        data["nx"], data["ny"], data["nz"] = pc.normals.T
    if pc.colors is not None:
        rgb = np.clip(np.round(pc.colors * 255.0), 0, 255).astype(np.uint8)
        data["red"], data["green"], data["blue"] = rgb.T
    ply = PlyData([PlyElement.describe(data, "vertex")], text=not binary)
    with atomic_path(path) as tmp:
        ply.write(str(tmp))


def _load_mesh(path: Path) -> trimesh.Trimesh:
    """Load a mesh file with trimesh and merge a scene's geometries into one mesh."""
    loaded = trimesh.load(str(path), process=False)
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)]
        if not geoms:
            raise InputError(f"{path}: scene holds no triangle mesh")
        loaded = geoms[0] if len(geoms) == 1 else trimesh.util.concatenate(geoms)
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise InputError(f"{path}: file holds no triangles")
    return loaded


def _load_textures(mesh: trimesh.Trimesh, path: Path) -> None:
    """Decode the material's images now (PIL opens them lazily), so that a broken one fails here."""
    from PIL import Image

    material = getattr(mesh.visual, "material", None)
    for name in ("image", "baseColorTexture", "metallicRoughnessTexture", "normalTexture",
                 "emissiveTexture", "occlusionTexture"):
        image = getattr(material, name, None)
        if isinstance(image, Image.Image):
            with _parse_errors(path, "its texture image is unreadable"):
                image.load()


def _check_mesh(mesh: trimesh.Trimesh, path: Path) -> None:
    """Refuse malformed arrays, NaN/Inf vertices or uv, faces that index no vertex, and meshes without area."""
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise InputError(f"{path}: vertices of shape {vertices.shape} and faces of shape {faces.shape}, "
                         "expected (N, 3) each")
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        raise InputError(f"{path}: {int(bad.sum())} of {len(vertices)} vertices have NaN or Inf coordinates")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError(f"{path}: faces refer to vertices {faces.min()}..{faces.max()}, "
                         f"but there are {len(vertices)} vertices")
    uv = getattr(mesh.visual, "uv", None)
    if uv is not None and not np.isfinite(np.asarray(uv, dtype=np.float64)).all():
        raise InputError(f"{path}: texture coordinates have NaN or Inf values")
    with np.errstate(all="ignore"):
        area = float(mesh.area)
    if not area > 0:
        raise InputError(f"{path}: the triangles have no area")


def read_mesh(path: str | os.PathLike) -> trimesh.Trimesh:
    """Read a triangle mesh (OBJ with MTL and texture, GLB/GLTF, PLY, OFF, STL).

    Scenes with several geometries are merged into one mesh (their textures
    are kept only when there is a single geometry). Texture images are decoded
    here, so that a broken one fails now rather than in a later stage.

    Args:
        path: the mesh file.

    Returns:
        The mesh, with ``visual.kind == "texture"`` when the file has a texture.

    Raises:
        InputError: missing, empty, unknown extension, a file that does not
            parse, no faces, NaN/Inf vertices, faces indexing missing
            vertices, or no surface area.
    """
    path = Path(path)
    _check_file(path, MESH_EXTENSIONS, "mesh")
    with _parse_errors(path, f"not a readable {path.suffix.lower()[1:].upper()} mesh"):
        mesh = _load_mesh(path)
    _load_textures(mesh, path)
    _check_mesh(mesh, path)
    return mesh
