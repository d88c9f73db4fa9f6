"""Unlit albedo renders by CPU ray casting, and the texture metrics of ``docs/EVALUATION.md``.

One ray per pixel centre from a pinhole camera; the first hit's triangle and barycentric
coordinates give the colour: a bilinear texture lookup at the interpolated uv (project UV
convention: u right, v up, row 0 at v = 1), interpolated vertex colours, the face colour, or
gray for a mesh without colours. No lighting, no anti-aliasing. Ray casting uses Embree through
``embreex`` (trimesh's ``ray_pyembree``); without it trimesh's pure-numpy intersector is used,
about 100× slower, with a warning.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import trimesh
from tqdm.auto import tqdm

from dhsp_lite.evaluation.metrics import gt_normalization, mask_iou, psnr, ssim_map
from dhsp_lite.evaluation.niqe import niqe

GRAY = 0.5


@dataclass(frozen=True)
class Camera:
    """A pinhole camera with square pixels.

    Attributes:
        position: array (3,), the centre of projection.
        target: array (3,), the point the camera looks at (the image centre).
        up: array (3,), a direction that appears upward in the image (not parallel to the view).
        fov_deg: full vertical (= horizontal, images are square) field of view in degrees.
    """

    position: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov_deg: float

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return unit (forward, right, up) vectors of the image plane."""
        forward = np.asarray(self.target, float) - np.asarray(self.position, float)
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, np.asarray(self.up, float))
        norm = np.linalg.norm(right)
        if norm < 1e-9:
            raise ValueError("camera up vector is parallel to the viewing direction")
        right /= norm
        return forward, right, np.cross(right, forward)

    def rays(self, size: int) -> tuple[np.ndarray, np.ndarray]:
        """Rays through the pixel centres, row-major, row 0 at the top.

        Args:
            size: image side in pixels.

        Returns:
            origins (size², 3) and unit directions (size², 3).
        """
        forward, right, up = self.frame()
        half = np.tan(np.radians(self.fov_deg) / 2.0)
        c = (np.arange(size) + 0.5) / size * 2.0 - 1.0  # -1 .. 1 at pixel centres
        x = np.tile(c, size) * half  # column → right
        y = -np.repeat(c, size) * half  # row 0 → top
        d = forward[None, :] + x[:, None] * right[None, :] + y[:, None] * up[None, :]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = np.broadcast_to(np.asarray(self.position, float), d.shape).copy()
        return o, d


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def sphere_cameras(
    n_views: int = 16, distance: float = 2.0, fov_deg: float = 40.0, seed: int | None = None
) -> list[Camera]:
    """Cameras spread evenly on a sphere around the origin, all looking at it.

    Positions are a Fibonacci lattice (deterministic); with a ``seed`` the lattice is turned by a
    random rotation drawn from that seed. Up is +z, or +y for a view within ~6° of the poles.
    With the defaults a unit-frame object (longest side 1) of half-extent ≤ 0.68 fits in every
    view; a unit cube's corners (0.87 from the centre) can be cut off.

    Args:
        n_views: number of cameras (≥ 1).
        distance: distance of each camera from the origin.
        fov_deg: field of view in degrees, in (0, 180).
        seed: optional seed of a random rotation of the lattice.

    Returns:
        List of :class:`Camera`.
    """
    if n_views < 1:
        raise ValueError(f"n_views must be at least 1, got {n_views}")
    if not 0.0 < fov_deg < 180.0:
        raise ValueError(f"fov_deg must lie in (0, 180), got {fov_deg}")
    if distance <= 0.0:
        raise ValueError(f"distance must be positive, got {distance}")
    i = np.arange(n_views) + 0.5
    z = 1.0 - 2.0 * i / n_views
    phi = np.pi * (1.0 + 5.0**0.5) * i
    rad = np.sqrt(1.0 - z * z)
    dirs = np.stack([rad * np.cos(phi), rad * np.sin(phi), z], axis=1)
    if seed is not None:
        dirs = dirs @ _random_rotation(np.random.default_rng(seed)).T
    cams = []
    for d in dirs:
        up = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.995 else np.array([0.0, 1.0, 0.0])
        cams.append(Camera(position=d * distance, target=np.zeros(3), up=up, fov_deg=float(fov_deg)))
    return cams


# ----------------------------------------------------------------------------- shading


def bilinear_lookup(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear texture lookup in the project UV convention.

    Pixel (row i, col j) has its centre at u = (j + 0.5) / W, v = 1 - (i + 0.5) / H; lookups
    between the outermost pixel centres and the edge clamp to the edge pixels; uv outside
    [0, 1] wrap around (repeat).

    Args:
        image: array (H, W, C).
        uv: array (N, 2).

    Returns:
        float64 array (N, C).
    """
    img = np.asarray(image, dtype=np.float64)
    h, w = img.shape[:2]
    uv = np.asarray(uv, dtype=np.float64)
    outside = (uv < 0.0) | (uv > 1.0)
    uv = np.where(outside, uv - np.floor(uv), uv)
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    x0i = np.clip(x0.astype(np.int64), 0, w - 1)
    x1i = np.clip(x0.astype(np.int64) + 1, 0, w - 1)
    y0i = np.clip(y0.astype(np.int64), 0, h - 1)
    y1i = np.clip(y0.astype(np.int64) + 1, 0, h - 1)
    top = img[y0i, x0i] * (1.0 - fx) + img[y0i, x1i] * fx
    bottom = img[y1i, x0i] * (1.0 - fx) + img[y1i, x1i] * fx
    return top * (1.0 - fy) + bottom * fy


def _texture_image(visual: trimesh.visual.TextureVisuals) -> tuple[np.ndarray | None, np.ndarray]:
    """Return (texture (H, W, 3) in [0, 1] or None, base colour (3,) in [0, 1])."""
    mat = visual.material
    image = getattr(mat, "image", None)
    if image is None:
        image = getattr(mat, "baseColorTexture", None)
    base = np.full(3, GRAY)
    for attr in ("baseColorFactor", "main_color", "diffuse"):
        value = getattr(mat, attr, None)
        if value is not None:
            base = np.asarray(value, dtype=np.float64).ravel()[:3] / 255.0
            break
    if image is None:
        return None, base
    arr = np.asarray(image.convert("RGB"), dtype=np.float64) / 255.0
    return arr, base


def _shader(mesh: trimesh.Trimesh):
    """Return a function (face index (N,), barycentric (N, 3)) -> RGB (N, 3) in [0, 1]."""
    kind = mesh.visual.kind
    faces = np.asarray(mesh.faces)
    if kind == "texture" and getattr(mesh.visual, "uv", None) is not None and len(mesh.visual.uv):
        uv = np.asarray(mesh.visual.uv, dtype=np.float64)
        tex, base = _texture_image(mesh.visual)

        def shade(tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
            if tex is None:
                return np.broadcast_to(base, (len(tri), 3)).copy()
            hit_uv = np.einsum("nk,nkd->nd", bary, uv[faces[tri]])
            return bilinear_lookup(tex, hit_uv)

        return shade
    if kind == "vertex":
        vc = np.asarray(mesh.visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
        return lambda tri, bary: np.einsum("nk,nkd->nd", bary, vc[faces[tri]])
    if kind == "face":
        fc = np.asarray(mesh.visual.face_colors, dtype=np.float64)[:, :3] / 255.0
        return lambda tri, bary: fc[tri]
    return lambda tri, bary: np.full((len(tri), 3), GRAY)


def _intersector(mesh: trimesh.Trimesh):
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        return RayMeshIntersector(mesh)
    except (ImportError, ModuleNotFoundError, ValueError):
        warnings.warn(
            "embreex is not installed: falling back to trimesh's triangle intersector (about 100x slower)",
            stacklevel=3,
        )
        from trimesh.ray.ray_triangle import RayMeshIntersector

        return RayMeshIntersector(mesh)


def render_albedo(
    mesh: trimesh.Trimesh,
    cameras: list[Camera],
    size: int = 256,
    background: float = 0.0,
    progress: bool = False,
    lit: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Render unlit albedo images of a mesh, in the frame it is given in.

    Args:
        mesh: the mesh; colours from its texture (``visual.kind == "texture"``, bilinear lookup),
            vertex colours (interpolated), face colours, or gray.
        cameras: the views, e.g. from :func:`sphere_cameras`.
        size: image side in pixels.
        background: gray level of pixels that see no surface.
        progress: show a progress bar over the views.
        lit: multiply the albedo by a headlight's two-sided shading ``0.35 + 0.65 |n . d|`` (face
            normal ``n``, ray ``d``), for pictures; the metrics use the unlit albedo.

    Returns:
        images: float32 array (V, size, size, 3) in [0, 1].
        masks: bool array (V, size, size), True where a ray hit the surface.

    Raises:
        ValueError: empty mesh, no cameras, or size < 1.
    """
    if len(mesh.faces) == 0:
        raise ValueError("mesh has no faces to render")
    if not cameras:
        raise ValueError("no cameras given")
    if size < 1:
        raise ValueError(f"image size must be positive, got {size}")
    intersector = _intersector(mesh)
    shade = _shader(mesh)
    triangles = np.asarray(mesh.triangles, dtype=np.float64)
    images = np.full((len(cameras), size * size, 3), background, dtype=np.float32)
    masks = np.zeros((len(cameras), size * size), dtype=bool)
    for v, cam in enumerate(tqdm(cameras, desc="render", disable=not progress)):
        origins, dirs = cam.rays(size)
        tri, ray, loc = intersector.intersects_id(origins, dirs, multiple_hits=False, return_locations=True)
        if len(tri) == 0:
            continue
        bary = trimesh.triangles.points_to_barycentric(triangles[tri], loc)
        bary = np.clip(np.nan_to_num(bary), 0.0, 1.0)
        bary /= np.maximum(bary.sum(axis=1, keepdims=True), 1e-12)
        color = shade(tri, bary)
        if lit:
            normals = np.asarray(mesh.face_normals, dtype=np.float64)[tri]
            color = color * (0.35 + 0.65 * np.abs(np.einsum("nd,nd->n", normals, dirs[ray])))[:, None]
        images[v, ray] = np.clip(color, 0.0, 1.0)
        masks[v, ray] = True
    return images.reshape(len(cameras), size, size, 3), masks.reshape(len(cameras), size, size)


def camera_distance(mesh: trimesh.Trimesh, fov_deg: float = 40.0, default: float = 2.0) -> float:
    """Camera distance at which the whole mesh is in view from every direction around the origin.

    Returns ``default`` unless the mesh's bounding sphere about the origin (radius R) would be
    cut off, then ``1.05 R / sin(fov / 2)`` (a unit cube in the scoring frame: 2.66).
    """
    radius = float(np.linalg.norm(np.asarray(mesh.vertices), axis=1).max())
    return max(default, 1.05 * radius / np.sin(np.radians(fov_deg) / 2.0))


def texture_metrics(
    recon: trimesh.Trimesh,
    gt: trimesh.Trimesh,
    size: int = 256,
    n_views: int = 16,
    niqe_size: int | None = None,
    progress: bool = False,
) -> dict[str, float]:
    """Score a reconstruction's colours against the GT (``docs/EVALUATION.md``, *Texture*).

    Both meshes are moved into the GT's scoring frame, rendered from the same
    :func:`sphere_cameras` (``n_views``, 40° field of view, distance from :func:`camera_distance`:
    2.0 unless the GT would be cut off) at ``size``².

    Args:
        recon: the reconstruction, in the GT's coordinates.
        gt: the ground-truth mesh, with its colours.
        size: render side in pixels.
        n_views: number of views.
        niqe_size: render side for NIQE; None uses the ``size`` renders. NIQE works on 96-pixel
            patches, so a 256² render gives only 4 (2×2 after cropping) and the score swings
            widely from view to view (Spot: 77 ± 45 at 256², 28 ± 4 at 384², 26 ± 1 at 512²);
            pass 512 for a stable score.
        progress: show progress bars.

    Returns:
        dict with ``psnr`` (dB, from the MSE pooled over the pixels both renders cover in all
        views; inf if identical there), ``ssim`` (SSIM map averaged over the same pixels),
        ``iou`` (silhouette IoU over all views), ``niqe`` (mean over the recon renders) and
        ``niqe_gt`` (mean over the GT renders); NaN where undefined (no common pixels; NIQE with
        renders smaller than 192², or NIQE of an all-background view, which is skipped).
    """
    norm = gt_normalization(gt)
    gt_n = norm.apply_mesh(gt)
    recon_n = norm.apply_mesh(recon)
    cams = sphere_cameras(n_views, distance=camera_distance(gt_n))
    img_r, m_r = render_albedo(recon_n, cams, size, progress=progress)
    img_g, m_g = render_albedo(gt_n, cams, size, progress=progress)
    both = m_r & m_g
    out: dict[str, float] = {"iou": mask_iou(m_r, m_g)}
    if both.any():
        out["psnr"] = psnr(img_r, img_g, mask=both)
        smap = np.stack([ssim_map(a, b) for a, b in zip(img_r, img_g, strict=True)])
        out["ssim"] = float(smap[both].mean())
    else:
        out["psnr"] = out["ssim"] = float("nan")
    if niqe_size is not None and niqe_size != size:
        img_r, _ = render_albedo(recon_n, cams, niqe_size, progress=progress)
        img_g, _ = render_albedo(gt_n, cams, niqe_size, progress=progress)
    for key, imgs in (("niqe", img_r), ("niqe_gt", img_g)):
        if (niqe_size or size) < 192:
            out[key] = float("nan")
            continue
        scores = [niqe(im) for im in imgs]
        scores = [s for s in scores if np.isfinite(s)]
        out[key] = float(np.mean(scores)) if scores else float("nan")
    return out


# ----------------------------------------------------------------------------- surface colour error


def surface_colors(mesh: trimesh.Trimesh, face_index: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Colour of a mesh at surface points given by face and barycentric coordinates.

    The same lookup as the renders: bilinear texture read at the interpolated uv, interpolated
    vertex colours, the face colour, or gray.

    Args:
        mesh: the mesh.
        face_index: int array (N,), the face of each point.
        bary: float array (N, 3), barycentric coordinates in that face (corner order of ``mesh.faces``).

    Returns:
        float64 array (N, 3) in [0, 1].

    Raises:
        ValueError: mismatched shapes or a face index out of range.
    """
    face_index = np.asarray(face_index, dtype=np.int64)
    bary = np.asarray(bary, dtype=np.float64)
    if face_index.ndim != 1 or bary.shape != (len(face_index), 3):
        raise ValueError(f"face_index must be (N,) and bary (N, 3), got {face_index.shape}, {bary.shape}")
    if len(face_index) and (face_index.min() < 0 or face_index.max() >= len(mesh.faces)):
        raise ValueError("face_index refers to faces the mesh does not have")
    return np.clip(np.asarray(_shader(mesh)(face_index, bary), dtype=np.float64), 0.0, 1.0)


def sample_surface_points(
    mesh: trimesh.Trimesh, n: int, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points uniform by area on a mesh, with their faces and barycentric coordinates.

    Args:
        mesh: a mesh with at least one face of non-zero area.
        n: number of points (> 0).
        seed: seed of the ``numpy.random.Generator`` (the same seed gives the same points).

    Returns:
        points (n, 3), face_index (n,) int64, bary (n, 3).

    Raises:
        ValueError: ``n`` < 1 or a mesh without area.
    """
    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    tri = np.asarray(mesh.triangles, dtype=np.float64)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if len(tri) == 0 or not area.sum() > 0:
        raise ValueError("mesh has no surface area to sample")
    rng = np.random.default_rng(seed)
    face = rng.choice(len(tri), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    bary = np.stack([1.0 - s, s * (1.0 - r2), s * r2], axis=1)
    points = np.einsum("nk,nkd->nd", bary, tri[face])
    return points, face.astype(np.int64), bary


def color_error(
    recon: trimesh.Trimesh, gt: trimesh.Trimesh, n_samples: int = 50_000, seed: int = 0
) -> dict[str, float]:
    """Surface colour error of a reconstruction against the ground truth's colours.

    ``n_samples`` points are drawn uniformly by area on the reconstruction with their colour
    (:func:`surface_colors`: texture, vertex or face colours); each is matched with its closest
    point on the GT surface (point-cloud-utils), whose colour comes from the GT's texture. The
    errors are taken per colour channel, colours in [0, 1]. Distances do not enter, so no common
    frame is needed; a geometry error shows up as colours read at the wrong place.

    Args:
        recon: the reconstruction with colours, in the GT's coordinates.
        gt: the ground truth with its colours.
        n_samples: number of surface samples on the reconstruction.
        seed: sampling seed.

    Returns:
        dict with ``mae`` (mean absolute channel difference over samples and channels) and
        ``rmse`` (root mean squared channel difference).
    """
    import point_cloud_utils as pcu

    points, face, bary = sample_surface_points(recon, n_samples, seed)
    got = surface_colors(recon, face, bary)
    gv = np.ascontiguousarray(gt.vertices, dtype=np.float64)
    gf = np.ascontiguousarray(gt.faces, dtype=np.int64)
    _, gface, gbary = pcu.closest_points_on_mesh(np.ascontiguousarray(points), gv, gf)
    gbary = np.clip(np.nan_to_num(np.asarray(gbary, dtype=np.float64)), 0.0, 1.0)
    gbary /= np.maximum(gbary.sum(axis=1, keepdims=True), 1e-12)
    want = surface_colors(gt, np.asarray(gface, dtype=np.int64), gbary)
    diff = got - want
    return {"mae": float(np.mean(np.abs(diff))), "rmse": float(np.sqrt(np.mean(diff**2)))}
