"""xatlas objects are destroyed late (dhsp_lite.prior2d.xatlas_handle): a lost stop signal in xatlas's
task scheduler can hang a destructor that runs right after ``generate()``."""

from __future__ import annotations

import time

import numpy as np
import trimesh

from dhsp_lite.prior2d import xatlas_handle
from dhsp_lite.prior2d.atlas import make_atlas


def test_an_atlas_object_outlives_its_block_and_is_destroyed_once_old_enough() -> None:
    xatlas_handle.release_retired(wait=True)  # start empty
    mesh = trimesh.creation.icosphere(subdivisions=1)
    with xatlas_handle.atlas_object() as atlas:
        atlas.add_mesh(mesh.vertices.astype(np.float32), mesh.faces.astype(np.uint32))
        atlas.generate()
        width = atlas.width
    assert width > 0
    kept = list(xatlas_handle._retired)
    assert len(kept) == 1 and kept[0][1] is atlas  # still alive after the block
    t = kept[0][0]
    assert xatlas_handle.release_retired(now=t + 0.5 * xatlas_handle.RELEASE_AFTER_S) == 0
    assert len(xatlas_handle._retired) == 1
    assert xatlas_handle.release_retired(now=t + xatlas_handle.RELEASE_AFTER_S) == 1
    assert not xatlas_handle._retired


def test_make_atlas_keeps_its_xatlas_objects_and_a_wait_releases_them_all() -> None:
    xatlas_handle.release_retired(wait=True)
    mesh = trimesh.creation.icosphere(subdivisions=2)
    atlas = make_atlas(mesh.vertices, mesh.faces, resolution=128, padding=2)
    assert atlas.uv.min() >= 0 and atlas.uv.max() <= 1
    n = len(xatlas_handle._retired)
    assert n >= 2  # the segmentation and at least one repack
    start = time.monotonic()
    assert xatlas_handle.release_retired(wait=True) == n
    assert time.monotonic() - start <= xatlas_handle.RELEASE_AFTER_S + 0.5
    assert not xatlas_handle._retired
