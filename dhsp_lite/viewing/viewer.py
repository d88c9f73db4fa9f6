"""Interactive 3D views for notebooks (pythreejs 2.4 + ipywidgets 8, JupyterLab 4).

Three functions return a widget to display as the last expression of a cell:

- :func:`view_point_cloud`: colored points;
- :func:`view_mesh`: a mesh with its texture (uv + ``DataTexture``), vertex
  colors or plain shading, with check boxes for texture / vertex colors /
  wireframe / vertices as points;
- :func:`view_side_by_side`: two of those with one shared camera and orbit
  control, so both turn together.

In a notebook each view also leaves a static PNG of its start view in the cell's output
(:func:`static_picture`, the project's renderer), so executed copies converted to HTML show the
meshes where the interactive views stay blank. Building widgets needs no running kernel (they are just not displayed), so
the functions can be tested in plain Python. pythreejs quirks handled here:
arrays handed to ``BufferAttribute`` are plain float32 / uint32 NumPy arrays
(not trimesh's ``TrackedArray``), and the camera is oriented by its
``quaternion`` (setting ``rotation`` from Python does not update the view).
Texture images follow the project UV convention (row 0 at v = 1) and are
flipped to WebGL's bottom-up rows; the texture repeats outside [0, 1].
"""

from __future__ import annotations

import ipywidgets as widgets
import numpy as np
import pythreejs as p3
import trimesh

from dhsp_lite.io import PointCloud

DEFAULT_COLOR = (0.7, 0.7, 0.72)


def _f32(array: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(array), dtype=np.float32)


def _points_and_colors(
    points: np.ndarray | PointCloud | trimesh.Trimesh, colors: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray | None]:
    if isinstance(points, PointCloud):
        colors = points.colors if colors is None else colors
        points = points.points
    elif isinstance(points, trimesh.Trimesh):
        points = points.vertices
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise ValueError(f"points must have shape (N, 3) with N > 0, got {points.shape}")
    if colors is not None:
        colors = np.asarray(colors, dtype=np.float64)
        if colors.shape != points.shape:
            raise ValueError(f"colors must have the shape of points {points.shape}, got {colors.shape}")
        if colors.max(initial=0.0) > 1.0 + 1e-9:
            colors = colors / 255.0
    return points, colors


def _look_at_quaternion(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> tuple[float, ...]:
    """Quaternion (x, y, z, w) of a camera at ``eye`` looking at ``target`` (three.js: it looks down -z)."""
    from scipy.spatial.transform import Rotation

    z = eye - target
    z = z / np.linalg.norm(z)
    x = np.cross(up, z)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0]), z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return tuple(float(q) for q in Rotation.from_matrix(np.stack([x, y, z], axis=1)).as_quat())


def _start_view(bounds: np.ndarray, up: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Eye, target, unit up and radius of the view every viewer starts from (front-right-above)."""
    bounds = np.asarray(bounds, dtype=np.float64)
    centre = bounds.mean(axis=0)
    radius = max(float(np.linalg.norm(bounds[1] - bounds[0])) / 2.0, 1e-6)
    up_v = np.asarray(up, dtype=np.float64)
    up_v = up_v / np.linalg.norm(up_v)
    side = np.array([1.0, -1.0, 0.0]) if abs(up_v[2]) > 0.5 else np.array([1.0, 0.0, 1.0])
    direction = side / np.linalg.norm(side) + 0.6 * up_v
    direction = direction / np.linalg.norm(direction)
    return centre + direction * radius * 2.6, centre, up_v, radius


def make_camera(
    bounds: np.ndarray, width: int, height: int, up: tuple[float, float, float] = (0.0, 0.0, 1.0)
) -> tuple[p3.PerspectiveCamera, p3.OrbitControls]:
    """A perspective camera framing ``bounds`` (2, 3) from the front-right-above, and its orbit control."""
    eye, centre, up_v, radius = _start_view(bounds, up)
    camera = p3.PerspectiveCamera(
        position=tuple(float(c) for c in eye),
        up=tuple(float(c) for c in up_v),
        quaternion=_look_at_quaternion(eye, centre, up_v),
        fov=40,
        aspect=width / height,
        near=radius * 0.01,
        far=radius * 100.0,
    )
    controls = p3.OrbitControls(controlling=camera, target=tuple(float(c) for c in centre))
    return camera, controls


def _lights(bounds: np.ndarray) -> list:
    centre = np.asarray(bounds).mean(axis=0)
    size = float(np.linalg.norm(np.ptp(bounds, axis=0))) or 1.0
    pos = tuple(float(c) for c in centre + size * np.array([2.0, -3.0, 4.0]))
    pos2 = tuple(float(c) for c in centre + size * np.array([-3.0, 2.0, -1.0]))
    return [
        p3.AmbientLight(color="#ffffff", intensity=0.55),
        p3.DirectionalLight(color="#ffffff", position=pos, intensity=0.6),
        p3.DirectionalLight(color="#ffffff", position=pos2, intensity=0.25),
    ]


def point_cloud_object(
    points: np.ndarray | PointCloud, colors: np.ndarray | None = None, point_size: float | None = None
) -> p3.Points:
    """A pythreejs ``Points`` object: float32 ``position`` (N, 3) and ``color`` (N, 3) attributes.

    Args:
        points: (N, 3) array or a :class:`~dhsp_lite.io.PointCloud` (its colors are used).
        colors: (N, 3) RGB in [0, 1] (or 0..255); None: the cloud's colors, else grey.
        point_size: point size in scene units; None: ``1.5 · extent / sqrt(N)``.

    Returns:
        The object.
    """
    points, colors = _points_and_colors(points, colors)
    if colors is None:
        colors = np.broadcast_to(np.asarray(DEFAULT_COLOR), points.shape)
    if point_size is None:
        extent = float(np.ptp(points, axis=0).max()) or 1.0
        point_size = 1.5 * extent / np.sqrt(len(points))
    geometry = p3.BufferGeometry(
        attributes={
            "position": p3.BufferAttribute(_f32(points), normalized=False),
            "color": p3.BufferAttribute(_f32(colors), normalized=False),
        }
    )
    material = p3.PointsMaterial(vertexColors="VertexColors", size=float(point_size), sizeAttenuation=True)
    return p3.Points(geometry=geometry, material=material)


def texture_object(image) -> p3.DataTexture:
    """A ``DataTexture`` from a PIL image: uint8 RGBA rows flipped to WebGL's bottom-up order, repeating."""
    rgba = np.asarray(image.convert("RGBA"), dtype=np.uint8)
    return p3.DataTexture(
        data=np.ascontiguousarray(rgba[::-1]),
        format="RGBAFormat",
        type="UnsignedByteType",
        wrapS="RepeatWrapping",
        wrapT="RepeatWrapping",
        magFilter="LinearFilter",
        minFilter="LinearFilter",
    )


def _mesh_image(mesh: trimesh.Trimesh):
    if mesh.visual.kind != "texture" or getattr(mesh.visual, "uv", None) is None:
        return None
    material = mesh.visual.material
    if isinstance(material, trimesh.visual.material.PBRMaterial):
        return material.baseColorTexture
    return getattr(material, "image", None)


def mesh_object(mesh: trimesh.Trimesh, wireframe: bool = False) -> tuple[p3.Mesh, p3.DataTexture | None]:
    """A pythreejs ``Mesh`` of a trimesh mesh, textured when it can be.

    Attributes written: ``position`` and ``normal`` (V, 3) float32, ``index``
    (3F,) uint32, plus ``uv`` (V, 2) float32 for a texture or ``color`` (V, 3)
    float32 for vertex colors.

    Args:
        mesh: the mesh.
        wireframe: start in wireframe mode.

    Returns:
        ``(mesh object, texture or None)``.
    """
    if len(mesh.faces) == 0:
        raise ValueError("mesh has no faces to show")
    attributes = {
        "position": p3.BufferAttribute(_f32(mesh.vertices), normalized=False),
        "normal": p3.BufferAttribute(_f32(mesh.vertex_normals), normalized=False),
    }
    image = _mesh_image(mesh)
    texture = None
    kind = mesh.visual.kind
    if image is not None and len(mesh.visual.uv) == len(mesh.vertices):
        attributes["uv"] = p3.BufferAttribute(_f32(mesh.visual.uv), normalized=False)
        texture = texture_object(image)
    elif kind == "vertex":
        colors = np.asarray(mesh.visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
        attributes["color"] = p3.BufferAttribute(_f32(colors), normalized=False)
    geometry = p3.BufferGeometry(
        attributes=attributes,
        index=p3.BufferAttribute(
            np.ascontiguousarray(np.asarray(mesh.faces).ravel(), dtype=np.uint32), normalized=False
        ),
    )
    material = p3.MeshLambertMaterial(
        color="#ffffff" if (texture is not None or "color" in attributes) else "#b8bcc8",
        map=texture,
        vertexColors="VertexColors" if "color" in attributes else "NoColors",
        side="DoubleSide",
        wireframe=bool(wireframe),
    )
    return p3.Mesh(geometry=geometry, material=material), texture


def _mesh_toggles(obj: p3.Mesh, texture: p3.DataTexture | None, points: p3.Points) -> list[widgets.Widget]:
    material = obj.material
    boxes: list[widgets.Widget] = []
    if texture is not None:
        tex_box = widgets.Checkbox(value=True, description="texture", indent=False)

        def _on_texture(change: dict) -> None:
            material.map = texture if change["new"] else None
            material.needsUpdate = True

        tex_box.observe(_on_texture, names="value")
        boxes.append(tex_box)
    if "color" in obj.geometry.attributes:
        vc_box = widgets.Checkbox(value=True, description="vertex colors", indent=False)

        def _on_vc(change: dict) -> None:
            material.vertexColors = "VertexColors" if change["new"] else "NoColors"
            material.needsUpdate = True

        vc_box.observe(_on_vc, names="value")
        boxes.append(vc_box)
    wire_box = widgets.Checkbox(value=material.wireframe, description="wireframe", indent=False)
    widgets.jslink((wire_box, "value"), (material, "wireframe"))
    surf_box = widgets.Checkbox(value=True, description="surface", indent=False)
    widgets.jslink((surf_box, "value"), (obj, "visible"))
    pts_box = widgets.Checkbox(value=False, description="vertices", indent=False)
    # pythreejs 2.4 ignores Object3D.visible=False when a saved view is restored; the material's flag works
    widgets.jslink((pts_box, "value"), (points.material, "visible"))
    return boxes + [wire_box, surf_box, pts_box]


def _scene_item(
    item, point_size: float | None, wireframe: bool
) -> tuple[list, list[widgets.Widget], np.ndarray]:
    """Objects, toggles and bounds for a mesh, a point cloud or an (N, 3) array."""
    if isinstance(item, trimesh.Trimesh) and len(item.faces) > 0:
        obj, texture = mesh_object(item, wireframe=wireframe)
        verts = point_cloud_object(item.vertices, None, point_size)
        verts.material.visible = False
        return [obj, verts], _mesh_toggles(obj, texture, verts), np.asarray(item.bounds)
    pts = point_cloud_object(item, None, point_size)
    array = np.asarray(pts.geometry.attributes["position"].array, dtype=np.float64)
    return [pts], [], np.stack([array.min(0), array.max(0)])


def _renderer(children: list, camera: p3.Camera, controls: p3.OrbitControls, bounds, width: int, height: int):
    scene = p3.Scene(children=[*children, *_lights(bounds)], background="#f4f4f6")
    return p3.Renderer(scene=scene, camera=camera, controls=[controls], width=int(width), height=int(height))


def static_picture(
    items: list,
    titles: tuple[str, ...] | None = None,
    size: int = 320,
    up: tuple[float, float, float] = (0.0, 0.0, 1.0),
) -> bytes:
    """A PNG of what the interactive views show at start: each item from the viewers' start camera.

    Meshes are ray-cast by the project's renderer (:func:`dhsp_lite.evaluation.render.render_albedo`, with
    their texture or colours and a headlight); point clouds are splatted from the same direction
    (:func:`dhsp_lite.viewing.plotting.splat`). For executed notebooks and viewers without JavaScript, where a
    pythreejs view is a blank output.

    Args:
        items: meshes, point clouds or (N, 3) arrays, drawn side by side.
        titles: one caption per item (None: none).
        size: pixels of each picture's side.
        up: the scene's up axis.

    Returns:
        The PNG file's bytes.

    Raises:
        ValueError: no items, or titles of another length.
    """
    import io as _io

    from matplotlib.figure import Figure

    from dhsp_lite.evaluation.render import Camera, render_albedo
    from dhsp_lite.viewing.plotting import splat, view_angles

    if not items:
        raise ValueError("static_picture needs at least one item")
    titles = tuple(titles) if titles is not None else ("",) * len(items)
    if len(titles) != len(items):
        raise ValueError(f"{len(items)} items but {len(titles)} titles")
    eye, centre, up_v, _ = _start_view(_union_bounds([_scene_bounds(item) for item in items]), up)
    # a bare Figure, not pyplot: drawing here must not switch the notebook's backend or keep a figure
    fig = Figure(figsize=(len(items) * size / 100.0, size / 100.0 + 0.3), dpi=100)
    axes = fig.subplots(1, len(items), squeeze=False)
    for ax, item, title in zip(axes[0], items, titles, strict=True):
        if isinstance(item, trimesh.Trimesh) and len(item.faces) > 0:
            image, _ = render_albedo(item, [Camera(eye, centre, up_v, 40.0)], size=size, background=0.96, lit=True)
            ax.imshow(image[0], interpolation="nearest")
        else:
            cloud = item if isinstance(item, PointCloud) else PointCloud(np.asarray(item, dtype=np.float64))
            elev, azim = view_angles(eye - centre)
            ax.set_facecolor((0.96, 0.96, 0.96))
            splat(ax, cloud, elev=elev, azim=azim)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.tight_layout(pad=0.3)
    buffer = _io.BytesIO()
    fig.savefig(buffer, format="png")
    return buffer.getvalue()


def _scene_bounds(item) -> np.ndarray:
    points = item.vertices if isinstance(item, trimesh.Trimesh) else (
        item.points if isinstance(item, PointCloud) else np.asarray(item, dtype=np.float64))
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return np.stack([points.min(axis=0), points.max(axis=0)])


def _union_bounds(bounds: list[np.ndarray]) -> np.ndarray:
    """The (2, 3) box around several (2, 3) boxes."""
    return np.stack([np.min([b[0] for b in bounds], axis=0), np.max([b[1] for b in bounds], axis=0)])


def _show_picture(items: list, titles: tuple[str, ...] | None, size: int, up: tuple[float, float, float]) -> None:
    """Display :func:`static_picture` in the running notebook's cell output (nothing outside IPython)."""
    try:
        from IPython import get_ipython
        from IPython.display import Image, display
    except ImportError:  # pragma: no cover - IPython comes with ipywidgets
        return
    if get_ipython() is None:
        return
    display(Image(data=static_picture(items, titles, size, up), format="png"))


def view_point_cloud(
    points: np.ndarray | PointCloud,
    colors: np.ndarray | None = None,
    point_size: float | None = None,
    width: int = 480,
    height: int = 360,
    up: tuple[float, float, float] = (0.0, 0.0, 1.0),
    picture: bool = True,
) -> widgets.VBox:
    """Interactive view of a colored point cloud (drag to orbit, wheel to zoom).

    Args:
        points: (N, 3) array or a :class:`~dhsp_lite.io.PointCloud`.
        colors: (N, 3) RGB in [0, 1]; None uses the cloud's colors (grey without).
        point_size: point size in scene units (None: from the extent and N).
        width: pixels.
        height: pixels.
        up: the scene's up axis.
        picture: in a notebook, also put a static picture (:func:`static_picture`) in the cell's
            output, which stays visible where the interactive view cannot be drawn.

    Returns:
        A ``VBox`` holding a point-size slider and the ``Renderer``.
    """
    pts = point_cloud_object(points, colors, point_size)
    if picture:
        xyz = points.points if isinstance(points, PointCloud) else np.asarray(points, dtype=np.float64)
        rgb = colors if colors is not None else getattr(points, "colors", None)
        _show_picture([PointCloud(xyz, None if rgb is None else np.asarray(rgb, dtype=np.float64))], None,
                      min(width, height), up)
    array = np.asarray(pts.geometry.attributes["position"].array, dtype=np.float64)
    bounds = np.stack([array.min(0), array.max(0)])
    camera, controls = make_camera(bounds, width, height, up)
    renderer = _renderer([pts], camera, controls, bounds, width, height)
    size = pts.material.size
    slider = widgets.FloatLogSlider(
        value=size, base=10, min=np.log10(size) - 1, max=np.log10(size) + 1, description="point size"
    )
    widgets.jslink((slider, "value"), (pts.material, "size"))
    return widgets.VBox([slider, renderer])


def view_mesh(
    mesh: trimesh.Trimesh,
    width: int = 480,
    height: int = 360,
    wireframe: bool = False,
    up: tuple[float, float, float] = (0.0, 0.0, 1.0),
    picture: bool = True,
) -> widgets.VBox:
    """Interactive view of a mesh: its texture, vertex colors or plain shading.

    Args:
        mesh: the mesh.
        width: pixels.
        height: pixels.
        wireframe: start in wireframe mode.
        up: the scene's up axis.
        picture: in a notebook, also put a static picture (:func:`static_picture`) in the cell's output.

    Returns:
        A ``VBox`` with check boxes (texture / vertex colors / wireframe /
        surface / vertices, as they apply) above the ``Renderer``.
    """
    if picture:
        _show_picture([mesh], None, min(width, height), up)
    children, toggles, bounds = _scene_item(mesh, None, wireframe)
    camera, controls = make_camera(bounds, width, height, up)
    return widgets.VBox([widgets.HBox(toggles), _renderer(children, camera, controls, bounds, width, height)])


def view_side_by_side(
    left: trimesh.Trimesh | PointCloud | np.ndarray,
    right: trimesh.Trimesh | PointCloud | np.ndarray,
    width: int = 400,
    height: int = 320,
    titles: tuple[str, str] = ("", ""),
    point_size: float | None = None,
    wireframe: bool = False,
    up: tuple[float, float, float] = (0.0, 0.0, 1.0),
    picture: bool = True,
) -> widgets.HBox:
    """Two views that share one camera and one orbit control: they turn and zoom together.

    Args:
        left: a mesh, a point cloud or an (N, 3) array.
        right: the same kinds.
        width: pixels of each view.
        height: pixels of each view.
        titles: captions above the views.
        point_size: for point clouds (None: from the extent and N).
        wireframe: meshes start in wireframe mode.
        up: the scene's up axis.
        picture: in a notebook, also put a static picture of both (:func:`static_picture`) in the
            cell's output.

    Returns:
        An ``HBox`` of two ``VBox`` (caption, toggles, ``Renderer``).
    """
    if picture:
        _show_picture([left, right], titles, min(width, height), up)
    items = [_scene_item(item, point_size, wireframe) for item in (left, right)]
    bounds = _union_bounds([b for _, _, b in items])
    camera, controls = make_camera(bounds, width, height, up)
    columns = []
    for (children, toggles, _), title in zip(items, titles, strict=True):
        renderer = _renderer(children, camera, controls, bounds, width, height)
        columns.append(widgets.VBox([widgets.HTML(f"<b>{title}</b>"), widgets.HBox(toggles), renderer]))
    return widgets.HBox(columns)
