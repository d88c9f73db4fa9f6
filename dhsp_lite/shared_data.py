"""Where the optional real meshes live: ``$DHSP_DATA``, else ``../shared/data`` beside the repository.

The benchmarks and a few tests use real meshes and one real scan that are not part of the
project (their sources and licences are in that folder's README). Nothing requires them: a
missing folder or file is reported by :func:`shared_mesh_path` returning ``None``, and callers
skip what needs it.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["DATA_ENV", "SHARED_MESHES", "SHARED_SCANS", "data_dir", "shared_file"]

DATA_ENV = "DHSP_DATA"

#: Shared meshes: name -> file inside the data folder.
SHARED_MESHES: dict[str, str] = {
    "kc_spot": "kc_spot/spot_triangulated.obj",
    "kc_bob": "kc_bob/bob_tri.obj",
    "o3d_sword": "o3d_sword/UV.obj",
    "ut_fandisk": "ut_fandisk/fandisk.obj",
    "ut_knot": "ut_knot/knot.ply",
    "trimesh_capsule": "trimesh_capsule/capsule.obj",
    "gltf_duck": "gltf_duck/Duck.glb",
    "gltf_boxtextured": "gltf_boxtextured/BoxTextured.glb",
}
#: Shared real scans (colored points, no ground truth): name -> file inside the data folder.
SHARED_SCANS: dict[str, str] = {"scan_pcl_milk": "scan_pcl_milk/milk_color.ply"}


def data_dir() -> Path:
    """The shared data folder: ``$DHSP_DATA`` when set, else ``<repository>/../shared/data``."""
    env = os.environ.get(DATA_ENV, "").strip()
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "shared" / "data"


def shared_file(name: str) -> Path | None:
    """The file of a shared mesh or scan, or None when it is not on this machine.

    Args:
        name: a key of :data:`SHARED_MESHES` or :data:`SHARED_SCANS`.

    Raises:
        ValueError: for an unknown name.
    """
    rel = SHARED_MESHES.get(name) or SHARED_SCANS.get(name)
    if rel is None:
        raise ValueError(f"unknown shared file {name!r}: choose from {', '.join([*SHARED_MESHES, *SHARED_SCANS])}")
    path = data_dir() / rel
    return path if path.exists() else None
