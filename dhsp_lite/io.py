"""Reading and writing colored point clouds and meshes.

Point clouds come from PLY (ascii or binary; uchar, ushort or float colors;
normals optional), XYZ/TXT (``x y z [r g b]`` per line) and NPZ (arrays
``points`` and optionally ``colors`` and ``normals``). Every reader checks its
input and raises a :class:`ValueError` that names the file and the problem.
Every writer writes to a temporary file and renames it, so no half-written
file is left under a final name.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

POINT_EXTENSIONS = (".ply", ".xyz", ".txt", ".npz")
MESH_EXTENSIONS = (".obj", ".glb", ".gltf", ".ply", ".off", ".stl")
MIN_POINTS = 4


class InputError(ValueError):
    """Bad input file or data; the message names the file and the problem."""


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


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it to ``path`` on success.

    Write the file to the yielded path. If the block raises, the temporary
    file is removed and ``path`` is left as it was.

    Args:
        path: the final file name.

    Yields:
        A temporary path in the same folder with the same extension.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    tmp_path = Path(tmp)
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
            "float colors must lie in [0, 1]"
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


def _colors_from_array(rgb: np.ndarray, source: str) -> np.ndarray:
    """Convert integer or float color columns to float in [0, 1]."""
    if rgb.dtype == np.uint8:
        return rgb.astype(np.float64) / 255.0
    if rgb.dtype == np.uint16:
        warnings.warn(f"{source}: 16-bit colors, scaled by 1/65535", stacklevel=3)
        return rgb.astype(np.float64) / 65535.0
    if np.issubdtype(rgb.dtype, np.integer):
        return rgb.astype(np.float64) / 255.0
    return rgb.astype(np.float64)


def _read_ply(path: Path) -> PointCloud:
    from plyfile import PlyData, PlyHeaderParseError

    try:
        ply = PlyData.read(str(path))
    except (PlyHeaderParseError, ValueError, EOFError, IndexError) as err:
        raise InputError(f"{path}: not a readable PLY file ({err})") from err
    if "vertex" not in ply:
        raise InputError(f"{path}: PLY file has no 'vertex' element")
    v = ply["vertex"].data
    names = v.dtype.names or ()
    if not {"x", "y", "z"} <= set(names):
        raise InputError(f"{path}: PLY vertices lack x, y, z properties")
    points = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    colors = None
    for keys in (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue")):
        if set(keys) <= set(names):
            colors = _colors_from_array(np.stack([v[k] for k in keys], axis=1), str(path))
            if not np.issubdtype(v[keys[0]].dtype, np.integer):
                warnings.warn(f"{path}: float colors, read as values in [0, 1]", stacklevel=2)
            break
    normals = None
    if {"nx", "ny", "nz"} <= set(names):
        normals = np.stack([v["nx"], v["ny"], v["nz"]], axis=1).astype(np.float64)
    return PointCloud(points, colors, normals)


def _read_xyz(path: Path) -> PointCloud:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data = np.loadtxt(path, ndmin=2, comments="#")
    except ValueError as err:
        raise InputError(f"{path}: not a table of numbers ({err})") from err
    if data.size == 0:
        raise InputError(f"{path}: file holds no points")
    if data.shape[1] not in (3, 6, 9):
        raise InputError(f"{path}: expected 3 (x y z), 6 (x y z r g b) or 9 columns, got {data.shape[1]}")
    colors = None
    normals = None
    if data.shape[1] >= 6:
        rgb = data[:, 3:6]
        finite = rgb[np.isfinite(rgb)]
        if finite.size and finite.max() > 1.0:
            rgb = rgb / 255.0
        colors = rgb
    if data.shape[1] == 9:
        normals = data[:, 6:9]
    return PointCloud(data[:, :3], colors, normals)


def _read_npz(path: Path) -> PointCloud:
    try:
        with np.load(path) as data:
            if "points" not in data:
                raise InputError(f"{path}: NPZ file has no 'points' array")
            points = data["points"]
            colors = data["colors"] if "colors" in data else None
            normals = data["normals"] if "normals" in data else None
    except (OSError, EOFError) as err:
        raise InputError(f"{path}: not a readable NPZ file ({err})") from err
    if colors is not None:
        colors = _colors_from_array(np.asarray(colors), str(path))
    try:
        return PointCloud(points, colors, normals)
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


def read_mesh(path: str | os.PathLike) -> trimesh.Trimesh:
    """Read a triangle mesh (OBJ with MTL and texture, GLB/GLTF, PLY, OFF, STL).

    Scenes with several geometries are merged into one mesh (their textures
    are kept only when there is a single geometry).

    Args:
        path: the mesh file.

    Returns:
        The mesh, with ``visual.kind == "texture"`` when the file has a texture.

    Raises:
        InputError: missing, empty, unknown extension, or no faces.
    """
    path = Path(path)
    _check_file(path, MESH_EXTENSIONS, "mesh")
    loaded = trimesh.load(str(path), process=False)
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)]
        if not geoms:
            raise InputError(f"{path}: scene holds no triangle mesh")
        loaded = geoms[0] if len(geoms) == 1 else trimesh.util.concatenate(geoms)
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise InputError(f"{path}: file holds no triangles")
    return loaded
