"""Sample colored points from a mesh surface and write input / ground-truth pairs.

Sampling is uniform by area. Colors come from the mesh's texture (bilinear
lookup, project UV convention), its vertex or face colors, or none.

Texture lookup convention: pixel (row i, col j) of an (H, W) image has its
centre at ``u = (j + 0.5) / W``, ``v = 1 - (i + 0.5) / H`` (row 0 at v = 1).
Borders (``wrap``): by default (``"edge"``) uv outside [0, 1] wrap around
(tiled textures such as glTF's BoxTextured, uv up to 6) and the bilinear
neighbours beyond the outermost pixel centres are clamped to the edge pixels,
as :func:`dhsp_lite.evaluation.render.bilinear_lookup` does. ``"repeat"`` is OpenGL's
``REPEAT`` (border neighbours wrap too), ``"clamp"`` is ``CLAMP_TO_EDGE``.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from data_gen.shapes import WHITE_MATERIAL, make_shape
from dhsp_lite.io import PointCloud, read_mesh, write_point_cloud

WRAP_MODES = ("edge", "repeat", "clamp")


def _rng(seed: int | np.random.Generator) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def sample_surface(
    mesh: trimesh.Trimesh, n: int, seed: int | np.random.Generator = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample points uniformly by area on a triangle mesh.

    Faces are drawn with probability proportional to their area, then a point
    uniformly inside the face with the square-root trick: for r1, r2 ~ U(0, 1),
    s = sqrt(r1), barycentric = (1 - s, s (1 - r2), s r2).

    Args:
        mesh: the mesh (at least one face of positive area).
        n: number of points (>= 1).
        seed: seed or NumPy Generator.

    Returns:
        ``(points (n, 3) float64, face_index (n,) int64, barycentric (n, 3) float64)``.

    Raises:
        ValueError: if ``n < 1`` or the mesh has no area.
    """
    if int(n) < 1:
        raise ValueError(f"number of points must be at least 1, got {n}")
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(faces) == 0:
        raise ValueError("mesh has no faces to sample")
    area = np.asarray(mesh.area_faces, dtype=np.float64)
    total = area.sum()
    if not np.isfinite(total) or total <= 0.0:
        raise ValueError("mesh has zero (or non-finite) surface area: nothing to sample")
    rng = _rng(seed)
    face_index = rng.choice(len(faces), size=int(n), p=area / total)
    r1, r2 = rng.random((2, int(n)))
    s = np.sqrt(r1)
    bary = np.stack([1.0 - s, s * (1.0 - r2), s * r2], axis=1)
    tri = vertices[faces[face_index]]
    points = np.einsum("nk,nkd->nd", bary, tri)
    return points, face_index.astype(np.int64), bary


def image_to_array(image: Image.Image) -> np.ndarray:
    """RGB float array (H, W, 3) in [0, 1] of a PIL image (alpha dropped, palettes and grey expanded)."""
    if image.mode in ("I;16", "I;16B", "I;16L", "I"):
        arr = np.asarray(image, dtype=np.float64)
        arr = arr / (65535.0 if arr.max() > 255 else 255.0)
        return np.repeat(arr[..., None], 3, axis=2)
    if image.mode == "F":
        return np.repeat(np.clip(np.asarray(image, dtype=np.float64), 0, 1)[..., None], 3, axis=2)
    return np.asarray(image.convert("RGB"), dtype=np.float64) / 255.0


def bilinear_lookup(image: np.ndarray, uv: np.ndarray, wrap: str = "edge") -> np.ndarray:
    """Bilinear texture lookup at uv, project convention (row 0 at v = 1, pixel centres at +0.5).

    Args:
        image: (H, W, C) float array.
        uv: (N, 2) texture coordinates.
        wrap: ``"edge"`` (uv outside [0, 1] wrap, neighbours clamped at the
            image edge), ``"repeat"`` (uv and neighbours wrap) or ``"clamp"``
            (uv and neighbours clamped to the edge pixels).

    Returns:
        (N, C) float64 values.

    Raises:
        ValueError: for an unknown ``wrap``.
    """
    if wrap not in WRAP_MODES:
        raise ValueError(f"unknown wrap mode {wrap!r}: use one of {', '.join(WRAP_MODES)}")
    image = np.asarray(image, dtype=np.float64)
    h, w = image.shape[:2]
    uv = np.asarray(uv, dtype=np.float64)
    if wrap == "edge":
        uv = np.where((uv < 0.0) | (uv > 1.0), uv - np.floor(uv), uv)
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5
    j0, i0 = np.floor(x), np.floor(y)
    fx, fy = (x - j0)[:, None], (y - i0)[:, None]
    j0, i0 = j0.astype(np.int64), i0.astype(np.int64)
    j1, i1 = j0 + 1, i0 + 1
    if wrap == "repeat":
        j0, j1, i0, i1 = j0 % w, j1 % w, i0 % h, i1 % h
    else:
        j0, j1 = np.clip(j0, 0, w - 1), np.clip(j1, 0, w - 1)
        i0, i1 = np.clip(i0, 0, h - 1), np.clip(i1, 0, h - 1)
    top = image[i0, j0] * (1.0 - fx) + image[i0, j1] * fx
    bottom = image[i1, j0] * (1.0 - fx) + image[i1, j1] * fx
    return top * (1.0 - fy) + bottom * fy


def material_image(material) -> tuple[Image.Image | None, np.ndarray]:
    """The base-colour image of a trimesh material and the factor (3,) that multiplies it.

    Handles :class:`~trimesh.visual.material.SimpleMaterial` (``image``; factor 1)
    and :class:`~trimesh.visual.material.PBRMaterial` (``baseColorTexture``,
    times ``baseColorFactor`` as glTF prescribes). Without an image the factor is
    the material's flat colour.
    """
    image = getattr(material, "image", None)
    factor = np.ones(3)
    if isinstance(material, trimesh.visual.material.PBRMaterial):
        image = material.baseColorTexture
        if material.baseColorFactor is not None:
            factor = np.asarray(material.baseColorFactor, dtype=np.float64)[:3] / 255.0
    elif image is None and material is not None and getattr(material, "diffuse", None) is not None:
        factor = np.asarray(material.diffuse, dtype=np.float64)[:3] / 255.0
    return image, factor


def texture_colors(
    mesh: trimesh.Trimesh, face_index: np.ndarray, bary: np.ndarray, wrap: str = "edge"
) -> np.ndarray | None:
    """Surface colour at points given by face and barycentric coordinates.

    Textured meshes: the uv of the face corners are interpolated and the image
    is read bilinearly (see :func:`bilinear_lookup` for the convention and
    ``wrap``). Vertex-colored meshes: the vertex colors are interpolated.
    Face-colored meshes: the face color. Otherwise None.

    Args:
        mesh: the mesh.
        face_index: (N,) face of each point.
        bary: (N, 3) barycentric coordinates.
        wrap: ``"edge"``, ``"repeat"`` or ``"clamp"`` (see :func:`bilinear_lookup`).

    Returns:
        (N, 3) float64 RGB in [0, 1], or None when the mesh has no colour.
    """
    face_index = np.asarray(face_index, dtype=np.int64)
    bary = np.asarray(bary, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)[face_index]
    visual = mesh.visual
    kind = visual.kind
    if kind == "texture":
        image, factor = material_image(visual.material)
        uv = getattr(visual, "uv", None)
        if image is None or uv is None or len(uv) != len(mesh.vertices):
            colors = np.broadcast_to(factor, (len(face_index), 3)).copy()
        else:
            uv_pts = np.einsum("nk,nkd->nd", bary, np.asarray(uv, dtype=np.float64)[faces])
            colors = bilinear_lookup(image_to_array(image), uv_pts, wrap=wrap) * factor
        return np.clip(colors, 0.0, 1.0)
    if kind == "vertex":
        vc = np.asarray(visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
        return np.clip(np.einsum("nk,nkd->nd", bary, vc[faces]), 0.0, 1.0)
    if kind == "face":
        return np.asarray(visual.face_colors, dtype=np.float64)[face_index, :3] / 255.0
    return None


def sample_colored_points(
    mesh: trimesh.Trimesh,
    n_points: int,
    noise: float = 0.0,
    color_noise: float = 0.0,
    seed: int = 0,
    wrap: str = "edge",
) -> PointCloud:
    """Sample a colored point cloud from a mesh, optionally noisy.

    Args:
        mesh: the ground truth (textured, vertex-colored or plain).
        n_points: number of points.
        noise: Gaussian position noise σ as a fraction of the mesh's longest
            bounding-box side (0.01 = 1 %).
        color_noise: σ of Gaussian noise added to the colours (range [0, 1]);
            the result is clipped to [0, 1].
        seed: random seed (the same seed gives the same cloud).
        wrap: texture border mode, ``"edge"``, ``"repeat"`` or ``"clamp"``.

    Returns:
        The cloud: points (n, 3), colors (n, 3) in [0, 1] or None for an
        uncoloured mesh, normals (n, 3) of the sampled faces (unit length).

    Raises:
        ValueError: for negative noise levels or a bad ``n_points``.
    """
    if noise < 0 or not np.isfinite(noise):
        raise ValueError(f"position noise must be a finite value >= 0, got {noise}")
    if color_noise < 0 or not np.isfinite(color_noise):
        raise ValueError(f"color noise must be a finite value >= 0, got {color_noise}")
    points, face_index, bary = sample_surface(mesh, n_points, seed)
    colors = texture_colors(mesh, face_index, bary, wrap=wrap)
    normals = np.asarray(mesh.face_normals, dtype=np.float64)[face_index]
    noise_rng = np.random.default_rng([int(seed), 1])
    if noise > 0:
        size = float(np.max(mesh.extents))
        points = points + noise_rng.normal(scale=noise * size, size=points.shape)
    if colors is not None and color_noise > 0:
        colors = np.clip(colors + noise_rng.normal(scale=color_noise, size=colors.shape), 0.0, 1.0)
    return PointCloud(points, colors, normals)


def _exportable(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """A copy whose material is a SimpleMaterial with the base colour baked into its image."""
    out = mesh.copy()
    if out.visual.kind != "texture":
        return out
    image, factor = material_image(out.visual.material)
    if image is None:
        return out
    if not np.allclose(factor, 1.0) or image.mode != "RGB":
        arr = image_to_array(image) * factor
        image = Image.fromarray(np.clip(np.round(arr * 255.0), 0, 255).astype(np.uint8))
    material = trimesh.visual.material.SimpleMaterial(image=image, name="gt", **WHITE_MATERIAL)
    out.visual = trimesh.visual.TextureVisuals(uv=np.asarray(out.visual.uv), material=material)
    return out


def write_mesh_obj(mesh: trimesh.Trimesh, path: str | os.PathLike) -> list[Path]:
    """Write ``mesh`` as OBJ (+ ``.mtl`` + ``.png`` texture when textured) next to ``path``, atomically.

    The files are exported into a temporary folder beside ``path`` and moved
    into place, texture and material first, so no half-written file appears
    under a final name.

    Args:
        mesh: the mesh.
        path: the ``.obj`` file; the material library is ``<stem>.mtl``.

    Returns:
        The paths written (the OBJ last).
    """
    from trimesh.exchange.obj import export_obj

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh = _exportable(mesh)
    text, files = export_obj(mesh, include_texture=True, return_texture=True, mtl_name=f"{path.stem}.mtl")
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.stem}."))
    written = []
    try:
        for name, data in files.items():
            (tmp / name).write_bytes(data)
        (tmp / path.name).write_text(text)
        for name in [*files, path.name]:
            os.replace(tmp / name, path.parent / name)
            written.append(path.parent / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return written


def write_example(
    out_dir: str | os.PathLike,
    shape: str | None = None,
    mesh_path: str | os.PathLike | None = None,
    n_points: int = 25000,
    noise: float = 0.0,
    color_noise: float = 0.0,
    seed: int = 0,
) -> tuple[Path, Path]:
    """Write a colored input cloud and its ground truth into ``out_dir``.

    Args:
        out_dir: folder (created if missing).
        shape: a procedural shape name (see :data:`data_gen.shapes.SHAPES`), or
        mesh_path: a mesh file read with :func:`dhsp_lite.io.read_mesh`, kept in
            its own coordinates. Exactly one of ``shape`` and ``mesh_path``.
        n_points: number of points.
        noise: position noise σ, fraction of the longest bounding-box side.
        color_noise: colour noise σ.
        seed: random seed.

    Returns:
        ``(input.ply path, gt.obj path)``; ``gt.mtl`` and the texture image sit
        beside ``gt.obj`` when the mesh is textured.

    Raises:
        ValueError: if neither or both sources are given, or for bad values.
    """
    if (shape is None) == (mesh_path is None):
        raise ValueError("give exactly one of shape= (a procedural shape) and mesh_path= (a mesh file)")
    mesh = make_shape(shape) if shape is not None else read_mesh(mesh_path)
    pc = sample_colored_points(mesh, n_points, noise=noise, color_noise=color_noise, seed=seed)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    gt_path = out_dir / "gt.obj"
    write_mesh_obj(mesh, gt_path)
    input_path = out_dir / "input.ply"
    write_point_cloud(input_path, pc)
    return input_path, gt_path
