"""Procedural ground-truth meshes with UV-mapped procedural textures.

Every shape is built from parametric parts: a grid over (u, v) in [0, 1]²
whose grid coordinates are also the part's texture coordinates (mapped into
the part's tile of one texture atlas). Surfaces with poles (sphere-like parts
and surfaces of revolution) close each pole with a triangle fan; the u seam
(and the v seam of the torus) duplicates vertices, so a shape is watertight
once coincident vertices are merged (:func:`is_closed_surface`).

Composite shapes (``plane``, ``table``, ``mug``) are several closed parts that
overlap. Their faces hidden inside another part are removed, so that points
sampled from the surface are all visible ones; these shapes are therefore not
watertight (the outer surface is covered, the parts are not stitched).

All shapes are centred at the origin (bounding-box centre) with longest
bounding-box side 1, and have a few thousand faces.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import trimesh
from trimesh.visual import TextureVisuals
from trimesh.visual.material import SimpleMaterial

from data_gen import textures as tx

ATLAS_SIZE = 512

#: OBJ material colours: white diffuse/ambient so that viewers multiplying Kd by map_Kd show the texture as is.
WHITE_MATERIAL = {
    "diffuse": (255, 255, 255, 255),
    "ambient": (255, 255, 255, 255),
    "specular": (0, 0, 0, 255),
}

#: Names accepted by :func:`make_shape`.
SHAPES: tuple[str, ...] = ("sphere", "torus", "blob", "star", "plane", "table", "mug")

#: One line per shape: geometry and texture.
SHAPE_DESCRIPTIONS: dict[str, str] = {
    "sphere": "UV sphere; smooth hue/brightness gradient",
    "torus": "torus (genus 1); 16 x 8 checker",
    "blob": "bumpy non-convex radial surface; small coloured dots (32 x 16)",
    "star": "flattened five-armed star (concave); diagonal stripes",
    "plane": "aeroplane: fuselage + thin ellipsoid wings, stabiliser, fin; letters on the body",
    "table": "round thin table top + four thin legs; wood-like rings, gradient legs",
    "mug": "hollow mug (surface of revolution) + tube handle; letters around the body",
}

#: Shapes that are closed (watertight after merging seam vertices).
WATERTIGHT: frozenset[str] = frozenset({"sphere", "torus", "blob", "star"})


@dataclass
class _Part:
    """One closed parametric part.

    Attributes:
        vertices: (V, 3) positions.
        faces: (F, 3) vertex indices.
        uv: (V, 2) local texture coordinates in [0, 1].
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray

    def transformed(
        self, matrix: np.ndarray, offset: np.ndarray | tuple[float, ...] = (0.0, 0.0, 0.0)
    ) -> _Part:
        """Return the part mapped by ``x -> matrix @ x + offset``, faces flipped if the map mirrors."""
        matrix = np.asarray(matrix, dtype=np.float64)
        faces = self.faces if np.linalg.det(matrix) > 0 else self.faces[:, ::-1]
        return _Part(self.vertices @ matrix.T + np.asarray(offset, dtype=np.float64), faces.copy(), self.uv)


def _grid_part(xyz: np.ndarray, us: np.ndarray, vs: np.ndarray, poles: bool) -> _Part:
    """Triangulate a (u, v) grid of points, periodic in u.

    Args:
        xyz: (nv + 1, nu + 1, 3) positions at ``vs[i], us[j]``; column ``nu`` must
            repeat column 0 (the u seam). With ``poles``, rows 0 and ``nv`` are
            single points (only ``xyz[0, 0]`` and ``xyz[-1, 0]`` are used).
        us: (nu + 1,) increasing from 0 to 1.
        vs: (nv + 1,) increasing from 0 to 1.
        poles: close rows 0 and ``nv`` with triangle fans.

    Returns:
        The part; with u along the parallel direction and v "up", faces are
        counter-clockwise seen from the side ``du × dv`` points to.
    """
    nv1, nu1 = xyz.shape[:2]
    nu = nu1 - 1
    uu, vv = np.meshgrid(us, vs, indexing="xy")
    rows = np.arange(nv1)
    body = rows[1:-1] if poles else rows
    verts = [xyz[body].reshape(-1, 3)]
    uvs = [np.stack([uu[body].ravel(), vv[body].ravel()], axis=1)]

    def idx(i: np.ndarray, j: np.ndarray) -> np.ndarray:
        return (i - (1 if poles else 0)) * nu1 + j

    faces = []
    first, last = (1, nv1 - 2) if poles else (0, nv1 - 1)
    i, j = np.meshgrid(np.arange(first, last), np.arange(nu), indexing="ij")
    i, j = i.ravel(), j.ravel()
    a, b, c, d = idx(i, j), idx(i, j + 1), idx(i + 1, j + 1), idx(i + 1, j)
    faces += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
    if poles:
        n_body = len(verts[0])
        mid_u = 0.5 * (us[:-1] + us[1:])
        jj = np.arange(nu)
        bottom = n_body + jj
        top = n_body + nu + jj
        verts += [np.repeat(xyz[0, :1], nu, 0), np.repeat(xyz[-1, :1], nu, 0)]
        uvs += [np.stack([mid_u, np.full(nu, vs[0])], 1), np.stack([mid_u, np.full(nu, vs[-1])], 1)]
        faces.append(np.stack([bottom, idx(np.ones_like(jj), jj + 1), idx(np.ones_like(jj), jj)], 1))
        faces.append(
            np.stack([idx(np.full_like(jj, nv1 - 2), jj), idx(np.full_like(jj, nv1 - 2), jj + 1), top], 1)
        )
    part = _Part(np.concatenate(verts), np.concatenate(faces).astype(np.int64), np.concatenate(uvs))
    return _outward(part)


def _outward(part: _Part) -> _Part:
    """Flip the faces if the enclosed signed volume is negative."""
    tri = part.vertices[part.faces]
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    if volume < 0:
        part.faces = part.faces[:, ::-1].copy()
    return part


def _radial_part(radius_fn, nu: int, nv: int, scale: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> _Part:
    """Star-shaped surface ``r(θ, φ) · (sin θ cos φ, sin θ sin φ, -cos θ)`` scaled per axis.

    Args:
        radius_fn: ``r(theta, phi)`` on arrays; must not depend on ``phi`` at the poles.
        nu: segments around (φ = 2π u).
        nv: segments from the south pole (v = 0) to the north pole (v = 1, θ = π v).
        scale: per-axis scale applied after.
    """
    us = np.linspace(0.0, 1.0, nu + 1)
    vs = np.linspace(0.0, 1.0, nv + 1)
    uu, vv = np.meshgrid(us, vs, indexing="xy")
    theta, phi = np.pi * vv, 2.0 * np.pi * uu
    r = radius_fn(theta, phi)
    xyz = np.stack([r * np.sin(theta) * np.cos(phi), r * np.sin(theta) * np.sin(phi), -r * np.cos(theta)], -1)
    xyz[:, -1] = xyz[:, 0]
    xyz = xyz * np.asarray(scale)
    return _grid_part(xyz, us, vs, poles=True)


def _ellipsoid(axes: tuple[float, float, float], nu: int, nv: int) -> _Part:
    return _radial_part(lambda t, p: np.ones_like(t), nu, nv, axes)


def _revolve_part(profile: np.ndarray, nu: int, nv: int) -> _Part:
    """Surface of revolution about z of a profile ``(r, z)`` from axis to axis.

    The profile polyline keeps its corners as grid rows; the other rows are
    spread by arc length, and v is the arc-length fraction (undistorted texture
    along the profile).

    Args:
        profile: (K, 2) polyline of (r, z) with r = 0 at both ends.
        nu: segments around.
        nv: approximate number of segments along the profile.
    """
    profile = np.asarray(profile, dtype=np.float64)
    seg = np.linalg.norm(np.diff(profile, axis=0), axis=1)
    total = seg.sum()
    counts = np.maximum(1, np.round(seg / total * nv)).astype(int)
    ts = [np.zeros(1)]
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    for k, n in enumerate(counts):
        ts.append(cum[k] + seg[k] * np.arange(1, n + 1) / n)
    s = np.concatenate(ts)
    vs = s / total
    r = np.interp(s, cum, profile[:, 0])
    z = np.interp(s, cum, profile[:, 1])
    r[0] = r[-1] = 0.0
    us = np.linspace(0.0, 1.0, nu + 1)
    phi = 2.0 * np.pi * us
    xyz = np.stack(
        [r[:, None] * np.cos(phi)[None], r[:, None] * np.sin(phi)[None], np.repeat(z[:, None], nu + 1, 1)], -1
    )
    xyz[:, -1] = xyz[:, 0]
    return _grid_part(xyz, us, vs, poles=True)


def _tube_part(path: np.ndarray, radius: float, nu: int) -> _Part:
    """Closed tube of circular section along a polyline in the xz plane, flat end caps.

    Args:
        path: (K, 3) points with y = 0.
        radius: tube radius.
        nu: segments around the section.
    """
    path = np.asarray(path, dtype=np.float64)
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    binormal = np.array([0.0, 1.0, 0.0])
    normal = np.cross(binormal, tangent)
    us = np.linspace(0.0, 1.0, nu + 1)
    ang = 2.0 * np.pi * us
    ring = path[:, None] + radius * (
        np.cos(ang)[None, :, None] * normal[:, None] + np.sin(ang)[None, :, None] * binormal[None, None]
    )
    ring[:, -1] = ring[:, 0]
    xyz = np.concatenate([np.repeat(path[:1, None], nu + 1, 1), ring, np.repeat(path[-1:, None], nu + 1, 1)])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    inner = radius + arc
    s = np.concatenate([[0.0], inner, [inner[-1] + radius]])
    return _grid_part(xyz, us, s / s[-1], poles=True)


# ----------------------------------------------------------------------------- assembly


def _tile_uv(
    uv: np.ndarray, rect: tuple[float, float, float, float], inset_px: tuple[float, float]
) -> np.ndarray:
    u0, v0, u1, v1 = rect
    du, dv = inset_px[0] / ATLAS_SIZE, inset_px[1] / ATLAS_SIZE
    return np.stack(
        [u0 + du + uv[:, 0] * (u1 - u0 - 2 * du), v0 + dv + uv[:, 1] * (v1 - v0 - 2 * dv)], axis=1
    )


def _hidden_faces(parts: list[_Part]) -> list[np.ndarray]:
    """For each part, a boolean mask of faces whose three vertices lie inside another part."""
    solids = [trimesh.Trimesh(p.vertices, p.faces, process=True) for p in parts]
    masks = []
    for k, part in enumerate(parts):
        inside = np.zeros(len(part.vertices), dtype=bool)
        for m, solid in enumerate(solids):
            if m == k:
                continue
            lo, hi = solid.bounds
            cand = np.all((part.vertices >= lo) & (part.vertices <= hi), axis=1)
            if cand.any():
                hit = np.zeros(len(part.vertices), dtype=bool)
                hit[cand] = solid.contains(part.vertices[cand])
                inside |= hit
        masks.append(inside[part.faces].all(axis=1))
    return masks


def _assemble(
    name: str,
    parts: list[tuple[_Part, tuple[float, float, float, float], tuple[float, float]]],
    atlas: np.ndarray,
    trim_hidden: bool,
) -> trimesh.Trimesh:
    """Join parts into one textured mesh, normalised to a unit bounding box."""
    geo = [p for p, _, _ in parts]
    hidden = (
        _hidden_faces(geo) if (trim_hidden and len(geo) > 1) else [np.zeros(len(p.faces), bool) for p in geo]
    )
    verts, faces, uvs = [], [], []
    offset = 0
    for (part, rect, inset), drop in zip(parts, hidden, strict=True):
        keep_faces = part.faces[~drop]
        used = np.unique(keep_faces)
        remap = np.full(len(part.vertices), -1, dtype=np.int64)
        remap[used] = np.arange(len(used)) + offset
        verts.append(part.vertices[used])
        uvs.append(_tile_uv(part.uv[used], rect, inset))
        faces.append(remap[keep_faces])
        offset += len(used)
    vertices = np.concatenate(verts)
    lo, hi = vertices.min(0), vertices.max(0)
    vertices = (vertices - (lo + hi) / 2.0) / (hi - lo).max()
    material = SimpleMaterial(image=tx.to_image(atlas), name=name, **WHITE_MATERIAL)
    visual = TextureVisuals(uv=np.concatenate(uvs), material=material)
    mesh = trimesh.Trimesh(vertices, np.concatenate(faces), visual=visual, process=False)
    mesh.metadata["name"] = name
    return mesh


def _atlas() -> np.ndarray:
    return np.zeros((ATLAS_SIZE, ATLAS_SIZE, 3), dtype=np.float64)


FULL = (0.0, 0.0, 1.0, 1.0)


# ----------------------------------------------------------------------------- the shapes


def _sphere(trim_hidden: bool) -> trimesh.Trimesh:
    atlas = _atlas()
    tx.render_tile(atlas, FULL, tx.hue_gradient())
    part = _ellipsoid((1.0, 1.0, 1.0), 64, 32)
    return _assemble("sphere", [(part, FULL, (0.0, 1.0))], atlas, trim_hidden)


def _torus(trim_hidden: bool) -> trimesh.Trimesh:
    atlas = _atlas()
    tx.render_tile(atlas, FULL, tx.checker(16, 8, (0.95, 0.93, 0.85), (0.12, 0.25, 0.55)))
    nu, nv, big, small = 64, 32, 1.0, 0.4
    us, vs = np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1)
    uu, vv = np.meshgrid(us, vs, indexing="xy")
    phi, psi = 2 * np.pi * uu, 2 * np.pi * vv
    # v runs around the tube starting at the outer equator and going up: du x dv points outwards
    rad = big + small * np.cos(psi)
    xyz = np.stack([rad * np.cos(phi), rad * np.sin(phi), small * np.sin(psi)], -1)
    xyz[:, -1] = xyz[:, 0]
    xyz[-1] = xyz[0]
    part = _grid_part(xyz, us, vs, poles=False)
    return _assemble("torus", [(part, FULL, (0.0, 0.0))], atlas, trim_hidden)


def _blob(trim_hidden: bool) -> trimesh.Trimesh:
    atlas = _atlas()
    palette = ((0.9, 0.15, 0.15), (0.1, 0.55, 0.2), (0.15, 0.2, 0.85), (0.95, 0.8, 0.1))
    tx.render_tile(atlas, FULL, tx.dots(32, 16, 0.32, (0.96, 0.94, 0.9), palette))

    def radius(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
        return (
            1.0
            + 0.22 * np.sin(3 * theta) * np.cos(4 * phi + theta)
            + 0.15 * np.sin(theta) ** 2 * np.cos(2 * phi)
            + 0.1 * np.cos(2 * theta)
        )

    part = _radial_part(radius, 72, 36, (1.0, 0.9, 0.8))
    return _assemble("blob", [(part, FULL, (0.0, 1.0))], atlas, trim_hidden)


def _star(trim_hidden: bool) -> trimesh.Trimesh:
    atlas = _atlas()
    tx.render_tile(atlas, FULL, tx.stripes(10, 6, (0.98, 0.85, 0.2), (0.75, 0.1, 0.3), duty=0.4))

    def radius(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
        arms = ((1.0 + np.cos(5 * phi)) / 2.0) ** 2
        return 0.42 + 0.58 * arms * np.sin(theta) ** 1.5

    part = _radial_part(radius, 120, 30, (1.0, 1.0, 0.4))
    return _assemble("star", [(part, FULL, (0.0, 1.0))], atlas, trim_hidden)


_Z_TO_X = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # (x, y, z) -> (z, x, y): axis z -> x
_Z_TO_Y = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # (x, y, z) -> (y, z, x): axis z -> y


def _plane(trim_hidden: bool) -> trimesh.Trimesh:
    atlas = _atlas()
    body_rect, wing_rect = (0.0, 0.0, 0.5, 1.0), (0.5, 0.5, 1.0, 1.0)
    stab_rect, fin_rect = (0.5, 0.0, 0.75, 0.5), (0.75, 0.0, 1.0, 0.5)
    tx.letters_tile(atlas, body_rect, "DHSP", (0.92, 0.92, 0.95), (0.1, 0.1, 0.45), rows=4, rotate=True)
    tx.render_tile(atlas, wing_rect, tx.stripes(0, 9, (0.8, 0.82, 0.86), (0.85, 0.2, 0.15), duty=0.35))
    tx.render_tile(atlas, stab_rect, tx.checker(6, 6, (0.95, 0.95, 0.95), (0.1, 0.1, 0.1)))
    tx.render_tile(
        atlas, fin_rect, tx.gradient((0.1, 0.2, 0.7), (0.1, 0.2, 0.7), (0.9, 0.3, 0.1), (0.9, 0.3, 0.1))
    )

    t = np.linspace(0.0, 1.0, 60)
    profile = np.stack([0.07 * np.sin(np.pi * t) ** 0.45 * (1.0 - 0.4 * t), t - 0.5], 1)
    body = _revolve_part(profile, 40, 48).transformed(_Z_TO_X)
    wing = _ellipsoid((0.015, 0.11, 0.5), 32, 48).transformed(_Z_TO_Y, (-0.02, 0.0, -0.015))
    stab = _ellipsoid((0.008, 0.05, 0.17), 24, 12).transformed(_Z_TO_Y, (0.42, 0.0, 0.0))
    fin = _ellipsoid((0.065, 0.007, 0.12), 24, 12).transformed(np.eye(3), (0.43, 0.0, 0.08))
    parts = [
        (body, body_rect, (2.0, 2.0)),
        (wing, wing_rect, (2.0, 2.0)),
        (stab, stab_rect, (2.0, 2.0)),
        (fin, fin_rect, (2.0, 2.0)),
    ]
    return _assemble("plane", parts, atlas, trim_hidden)


def _table(trim_hidden: bool) -> trimesh.Trimesh:
    atlas = _atlas()
    top_rect, leg_rect = (0.0, 0.0, 0.75, 1.0), (0.75, 0.0, 1.0, 1.0)
    tx.render_tile(atlas, top_rect, tx.stripes(0, 14, (0.72, 0.5, 0.3), (0.55, 0.35, 0.18), duty=0.45))
    tx.render_tile(
        atlas, leg_rect, tx.gradient((0.2, 0.15, 0.1), (0.2, 0.15, 0.1), (0.6, 0.45, 0.3), (0.6, 0.45, 0.3))
    )
    radius, thick, leg_r, height = 0.5, 0.04, 0.035, 0.75
    top = _revolve_part(np.array([[0.0, 0.0], [radius, 0.0], [radius, thick], [0.0, thick]]), 64, 24)
    parts = [(top, top_rect, (2.0, 2.0))]
    leg_profile = np.array([[0.0, -height], [leg_r, -height], [leg_r, 0.02], [0.0, 0.02]])
    for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
        leg = _revolve_part(leg_profile, 16, 16).transformed(np.eye(3), (0.3 * sx, 0.3 * sy, 0.0))
        parts.append((leg, leg_rect, (2.0, 2.0)))
    return _assemble("table", parts, atlas, trim_hidden)


def _mug(trim_hidden: bool) -> trimesh.Trimesh:
    atlas = _atlas()
    body_rect, handle_rect = (0.0, 0.0, 1.0, 0.75), (0.0, 0.75, 1.0, 1.0)
    tx.letters_tile(atlas, body_rect, "dhsp-lite", (0.97, 0.96, 0.92), (0.55, 0.05, 0.1), rows=5)
    tx.render_tile(
        atlas, handle_rect, tx.gradient((0.1, 0.4, 0.5), (0.9, 0.7, 0.2), (0.1, 0.4, 0.5), (0.9, 0.7, 0.2))
    )
    r_out, wall, height, floor = 0.35, 0.07, 0.9, 0.08
    profile = np.array(
        [
            [0.0, 0.0],
            [r_out, 0.0],
            [r_out, height],
            [r_out - wall, height],
            [r_out - wall, floor],
            [0.0, floor],
        ]
    )
    body = _revolve_part(profile, 72, 30)
    centre, big, tube = np.array([r_out, 0.0, 0.45]), 0.22, 0.045
    ang = np.linspace(-np.pi / 2, np.pi / 2, 33)
    arc = centre + big * np.stack([np.cos(ang), np.zeros_like(ang), np.sin(ang)], 1)
    lead_in = np.array([[r_out - 0.05, 0.0, arc[0, 2]], [r_out - 0.02, 0.0, arc[0, 2]]])
    lead_out = np.array([[r_out - 0.02, 0.0, arc[-1, 2]], [r_out - 0.05, 0.0, arc[-1, 2]]])
    handle = _tube_part(np.concatenate([lead_in, arc, lead_out]), tube, 16)
    parts = [(body, body_rect, (2.0, 2.0)), (handle, handle_rect, (2.0, 2.0))]
    return _assemble("mug", parts, atlas, trim_hidden)


_BUILDERS = {
    "sphere": _sphere,
    "torus": _torus,
    "blob": _blob,
    "star": _star,
    "plane": _plane,
    "table": _table,
    "mug": _mug,
}


@functools.lru_cache(maxsize=32)
def _cached(name: str, trim_hidden: bool) -> trimesh.Trimesh:
    return _BUILDERS[name](trim_hidden)


def make_shape(name: str, trim_hidden: bool = True) -> trimesh.Trimesh:
    """Build a procedural ground-truth mesh with its texture.

    Args:
        name: one of :data:`SHAPES`.
        trim_hidden: for composite shapes, drop the faces that lie inside
            another part (so every surface point is visible from outside).
            With False, the overlapping parts stay closed.

    Returns:
        A textured mesh (``visual.kind == "texture"``, a 512² RGB atlas),
        bounding-box centre at the origin, longest side 1; a fresh copy on each call.

    Raises:
        ValueError: if ``name`` is not a known shape.
    """
    if name not in _BUILDERS:
        raise ValueError(f"unknown shape {name!r}: choose one of {', '.join(SHAPES)}")
    return _cached(name, bool(trim_hidden)).copy()


def is_closed_surface(mesh: trimesh.Trimesh) -> bool:
    """Whether ``mesh`` is watertight and consistently wound once coincident vertices are merged.

    Texture seams duplicate vertices, which makes trimesh's ``is_watertight``
    false on any UV-mapped closed surface; this merges by position first.
    """
    merged = trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), process=True)
    return bool(merged.is_watertight and merged.is_winding_consistent and merged.volume > 0)
