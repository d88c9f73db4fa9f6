"""The pythreejs views build widgets with the right attributes (no kernel or browser needed)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

pytest.importorskip("pythreejs")

import pythreejs as p3  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from data_gen import make_shape, sample_colored_points  # noqa: E402
from dhsp_lite.viewing.viewer import make_camera, view_mesh, view_point_cloud, view_side_by_side  # noqa: E402


def _renderer(box) -> p3.Renderer:
    return next(c for c in box.children if isinstance(c, p3.Renderer))


def test_point_cloud_view_attributes() -> None:
    pc = sample_colored_points(make_shape("torus"), 1000, seed=0)
    view = view_point_cloud(pc)
    points = _renderer(view).scene.children[0]
    assert isinstance(points, p3.Points)
    pos, col = points.geometry.attributes["position"].array, points.geometry.attributes["color"].array
    assert pos.dtype == np.float32 and pos.shape == (1000, 3)
    assert col.dtype == np.float32 and col.shape == (1000, 3)
    np.testing.assert_allclose(col, pc.colors, atol=1e-6)
    assert points.material.vertexColors == "VertexColors"
    grey = _renderer(view_point_cloud(pc.points)).scene.children[0]
    assert np.ptp(grey.geometry.attributes["color"].array, axis=0).max() == 0.0  # uncoloured: one grey
    with pytest.raises(ValueError, match="shape"):
        view_point_cloud(np.zeros((5, 2)))


def test_textured_mesh_view_attributes() -> None:
    mesh = make_shape("mug")
    view = view_mesh(mesh)
    obj = _renderer(view).scene.children[0]
    attrs = obj.geometry.attributes
    assert attrs["position"].array.dtype == np.float32 and attrs["position"].array.shape == (
        len(mesh.vertices),
        3,
    )
    assert attrs["normal"].array.shape == (len(mesh.vertices), 3)
    assert attrs["uv"].array.dtype == np.float32 and attrs["uv"].array.shape == (len(mesh.vertices), 2)
    index = obj.geometry.index.array
    assert index.dtype == np.uint32 and index.shape == (3 * len(mesh.faces),)
    texture = obj.material.map
    image = np.asarray(mesh.visual.material.image.convert("RGBA"))
    # WebGL rows run bottom-up: the DataTexture's first row is the image's last (v = 0)
    np.testing.assert_array_equal(texture.data[0], image[-1])
    assert texture.data.dtype == np.uint8 and texture.wrapS == "RepeatWrapping"
    toggles = {c.description: c for c in view.children[0].children}
    assert set(toggles) == {"texture", "wireframe", "surface", "vertices"}
    toggles["texture"].value = False
    assert obj.material.map is None
    toggles["texture"].value = True
    assert obj.material.map is texture


def test_vertex_colored_and_plain_mesh_views() -> None:
    mesh = trimesh.creation.icosphere(subdivisions=1)
    plain = _renderer(view_mesh(mesh, wireframe=True)).scene.children[0]
    assert set(plain.geometry.attributes) == {"position", "normal"} and plain.material.wireframe
    mesh.visual.vertex_colors = np.tile([255, 0, 0, 255], (len(mesh.vertices), 1)).astype(np.uint8)
    colored = _renderer(view_mesh(mesh)).scene.children[0]
    np.testing.assert_allclose(
        colored.geometry.attributes["color"].array, np.tile([1.0, 0, 0], (len(mesh.vertices), 1))
    )
    assert colored.material.vertexColors == "VertexColors"


def test_side_by_side_shares_camera_and_controls() -> None:
    mesh = make_shape("sphere")
    view = view_side_by_side(mesh, sample_colored_points(mesh, 500, seed=0), titles=("mesh", "points"))
    left, right = (_renderer(col) for col in view.children)
    assert left.camera is right.camera
    assert left.controls[0] is right.controls[0]
    assert left.scene is not right.scene


def test_camera_looks_at_the_centre() -> None:
    bounds = np.array([[-1.0, -2.0, 0.0], [3.0, 2.0, 1.0]])
    camera, controls = make_camera(bounds, 400, 300)
    forward = Rotation.from_quat(camera.quaternion).apply([0.0, 0.0, -1.0])
    to_centre = bounds.mean(0) - np.asarray(camera.position)
    np.testing.assert_allclose(forward, to_centre / np.linalg.norm(to_centre), atol=1e-9)
    np.testing.assert_allclose(controls.target, bounds.mean(0))


def test_static_picture_shows_the_mesh_in_its_colours_and_the_points() -> None:
    import io

    from PIL import Image

    from dhsp_lite.viewing.viewer import static_picture

    mesh = make_shape("blob")
    pc = sample_colored_points(mesh, 2000, seed=0)
    png = static_picture([mesh, pc], ("mesh", "points"), size=200)
    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64) / 255.0
    assert image.shape[1] == 400 and image.shape[0] >= 200
    left, right = image[:, :200], image[:, 200:]
    for half in (left, right):  # each half draws something that is not the background
        assert (np.abs(half - half[2, 2]).sum(axis=2) > 0.2).mean() > 0.05
    hue = left.max(axis=2) - left.min(axis=2)
    assert (hue > 0.3).mean() > 0.01  # the texture's coloured dots, not a grey silhouette
    with pytest.raises(ValueError, match="titles"):
        static_picture([mesh], ("a", "b"))
    # it leaves the caller's plotting alone: a notebook's backend and its open figures
    import matplotlib.pyplot as plt

    previous = plt.get_backend()
    plt.switch_backend("svg")
    try:
        open_figures = plt.get_fignums()
        static_picture([mesh], size=64)
        assert plt.get_backend() == "svg" and plt.get_fignums() == open_figures
    finally:
        plt.switch_backend(previous)
    with pytest.raises(ValueError, match="at least one"):
        static_picture([])


def test_views_leave_a_picture_in_a_notebook_and_none_outside(monkeypatch) -> None:
    import IPython
    import IPython.display

    shown = []
    mesh = make_shape("sphere")
    view_mesh(mesh)
    assert shown == []  # plain Python: no kernel, nothing displayed
    monkeypatch.setattr(IPython, "get_ipython", lambda: object())
    monkeypatch.setattr(IPython.display, "display", lambda obj: shown.append(obj))
    view_mesh(mesh)
    view_side_by_side(mesh, mesh.vertices)
    view_point_cloud(mesh.vertices, picture=False)
    assert len(shown) == 2 and all(isinstance(s, IPython.display.Image) for s in shown)
    assert all(s.data[:8] == b"\x89PNG\r\n\x1a\n" for s in shown)
