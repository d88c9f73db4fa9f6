"""Textured mesh export: OBJ + MTL + PNG and a single GLB, written atomically.

A textured mesh is stored the way every viewer wants it: the vertices are
duplicated along the atlas seams so that each one carries exactly one uv.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from dhsp_lite.io import write_bytes_atomic


def to_uint8_image(texture: np.ndarray) -> Image.Image:
    """Convert a float texture (H, W, 3) in [0, 1] (sRGB values) to an 8-bit PIL image.

    Args:
        texture: array of shape (H, W, 3), float in [0, 1] or uint8.

    Returns:
        The RGB image; row 0 is the top of the texture (v = 1).
    """
    texture = np.asarray(texture)
    if texture.ndim != 3 or texture.shape[2] != 3:
        raise ValueError(f"texture must have shape (H, W, 3), got {texture.shape}")
    if texture.dtype != np.uint8:
        texture = np.clip(np.round(np.clip(texture, 0.0, 1.0) * 255.0), 0, 255).astype(np.uint8)
    return Image.fromarray(texture, mode="RGB")


def textured_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    vmapping: np.ndarray,
    atlas_faces: np.ndarray,
    uv: np.ndarray,
    texture: np.ndarray,
    name: str = "mesh",
) -> trimesh.Trimesh:
    """Build a trimesh mesh with a texture from a mesh and its UV atlas.

    Args:
        vertices: float array (V, 3), the mesh's vertex positions.
        faces: int array (F, 3), the mesh's faces (only checked against ``atlas_faces``).
        vmapping: int array (Va,), atlas vertex -> mesh vertex.
        atlas_faces: int array (F, 3), faces in atlas-vertex indices, same order as ``faces``.
        uv: float array (Va, 2) in [0, 1], v up.
        texture: float array (H, W, 3) in [0, 1] or uint8.
        name: material name; the OBJ export names the texture ``{name}.png``.

    Returns:
        A mesh with ``visual.kind == "texture"`` and Va vertices.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    vmapping = np.asarray(vmapping, dtype=np.int64)
    atlas_faces = np.asarray(atlas_faces, dtype=np.int64)
    if len(atlas_faces) != len(faces):
        raise ValueError(f"atlas has {len(atlas_faces)} faces, the mesh {len(faces)}")
    if not np.array_equal(vmapping[atlas_faces], np.asarray(faces)):
        raise ValueError("atlas faces do not map back to the mesh faces through vmapping")
    material = trimesh.visual.material.SimpleMaterial(
        image=to_uint8_image(texture),
        diffuse=[255, 255, 255, 255],
        ambient=[255, 255, 255, 255],
        name=name,
    )
    visual = trimesh.visual.TextureVisuals(uv=np.asarray(uv, dtype=np.float64), material=material)
    return trimesh.Trimesh(vertices[vmapping], atlas_faces, visual=visual, process=False)


def export_mesh(mesh: trimesh.Trimesh, out_dir: str | os.PathLike, name: str = "mesh") -> dict[str, Path]:
    """Write ``mesh`` as ``name.obj`` (+ ``.mtl`` + texture ``.png`` when textured) and ``name.glb``.

    Every file is written to a temporary name and renamed, so a crash never
    leaves a half-written file under a final name.

    Args:
        mesh: the mesh (textured, vertex-colored or plain).
        out_dir: folder to write into (created if needed).
        name: base name of the files.

    Returns:
        The written paths by kind: ``obj``, ``glb`` and, when textured, ``mtl``, ``png``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    textured = mesh.visual.kind == "texture"
    if textured:
        mesh = mesh.copy()
        mesh.visual.material.name = name  # the texture file is named after the material: name.png
        text, files = trimesh.exchange.obj.export_obj(
            mesh, include_texture=True, return_texture=True, mtl_name=f"{name}.mtl", include_normals=False
        )
        for file_name, data in sorted(files.items()):
            path = out_dir / file_name
            write_bytes_atomic(path, data)
            written["mtl" if file_name.endswith(".mtl") else "png"] = path
    else:
        text = trimesh.exchange.obj.export_obj(mesh, include_texture=False, include_normals=False)
    write_bytes_atomic(out_dir / f"{name}.obj", text.encode("utf-8"))
    written["obj"] = out_dir / f"{name}.obj"
    glb = trimesh.exchange.gltf.export_glb(trimesh.Scene(mesh), include_normals=False)
    write_bytes_atomic(out_dir / f"{name}.glb", glb)
    written["glb"] = out_dir / f"{name}.glb"
    return written
