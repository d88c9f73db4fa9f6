"""Procedural textures for the synthetic ground-truth meshes.

A texture here is a function ``f(u, v) -> rgb`` of local texture coordinates
(float arrays of any shape, in [0, 1] on the part it covers, defined beyond
that range too) returning float RGB in [0, 1] of shape ``u.shape + (3,)``.
:func:`render_tile` evaluates one at the pixel centres of a rectangle of the
atlas image, following the project UV convention: pixel (row i, col j) of an
(H, W) image has its centre at ``u = (j + 0.5) / W``, ``v = 1 - (i + 0.5) / H``.

The set spans smooth to high-frequency content: :func:`gradient`,
:func:`checker`, :func:`stripes`, :func:`dots`, and text drawn with PIL
(:func:`letters_tile`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from PIL import Image, ImageDraw, ImageFont

TextureFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _rgb(color: tuple[float, float, float], shape: tuple[int, ...]) -> np.ndarray:
    return np.broadcast_to(np.asarray(color, dtype=np.float64), shape + (3,))


def _mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    return a * (1.0 - t[..., None]) + b * t[..., None]


def gradient(
    c00: tuple[float, float, float],
    c10: tuple[float, float, float],
    c01: tuple[float, float, float],
    c11: tuple[float, float, float],
    periodic_u: bool = False,
) -> TextureFn:
    """Smooth bilinear blend of four corner colours.

    Args:
        c00: colour at (u, v) = (0, 0); ``c10`` at (1, 0), ``c01`` at (0, 1), ``c11`` at (1, 1).
        c10: see ``c00``.
        c01: see ``c00``.
        c11: see ``c00``.
        periodic_u: blend with ``(1 - cos 2πu) / 2`` instead of ``u`` so that the
            colours match across a u seam (u = 0 and u = 1 give the same colour).

    Returns:
        The texture function.
    """

    def f(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        tu = 0.5 - 0.5 * np.cos(2.0 * np.pi * u) if periodic_u else np.clip(u, 0.0, 1.0)
        tv = np.clip(v, 0.0, 1.0)
        shape = np.shape(u)
        bottom = _mix(_rgb(c00, shape), _rgb(c10, shape), tu)
        top = _mix(_rgb(c01, shape), _rgb(c11, shape), tu)
        return _mix(bottom, top, tv)

    return f


def hue_gradient(saturation: float = 0.7, value_lo: float = 0.35, value_hi: float = 0.95) -> TextureFn:
    """Hue around u (periodic), brightness rising with v: a smooth, seam-free texture."""

    def f(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        h = 2.0 * np.pi * u
        base = 0.5 + 0.5 * np.stack([np.cos(h), np.cos(h - 2.0944), np.cos(h + 2.0944)], axis=-1)
        val = value_lo + (value_hi - value_lo) * np.clip(v, 0.0, 1.0)
        return val[..., None] * ((1.0 - saturation) + saturation * base)

    return f


def checker(nu: int, nv: int, a: tuple[float, float, float], b: tuple[float, float, float]) -> TextureFn:
    """Checkerboard with ``nu`` × ``nv`` squares over the unit square (periodic when both are even)."""

    def f(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        odd = (np.floor(u * nu) + np.floor(v * nv)) % 2 == 1
        shape = np.shape(u)
        return np.where(odd[..., None], _rgb(b, shape), _rgb(a, shape))

    return f


def stripes(
    ku: int, kv: int, a: tuple[float, float, float], b: tuple[float, float, float], duty: float = 0.5
) -> TextureFn:
    """Hard-edged stripes ``floor(ku·u + kv·v)``: ``ku`` stripes across u, ``kv`` across v.

    Integer ``ku`` makes the pattern periodic in u (no visible seam on a surface
    of revolution). ``duty`` is the share of each period drawn in colour ``b``.
    """

    def f(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        phase = (ku * u + kv * v) % 1.0
        shape = np.shape(u)
        return np.where((phase < duty)[..., None], _rgb(b, shape), _rgb(a, shape))

    return f


def dots(
    nu: int,
    nv: int,
    radius: float,
    background: tuple[float, float, float],
    colors: tuple[tuple[float, float, float], ...],
) -> TextureFn:
    """Small round dots on a ``nu`` × ``nv`` grid of cells, cycling through ``colors``.

    Args:
        nu: cells across u.
        nv: cells across v.
        radius: dot radius as a fraction of a cell side (< 0.5).
        background: colour between the dots.
        colors: dot colours, cycled over the cells.

    Returns:
        The texture function (high frequency: a dot is a few pixels wide at 512²).
    """

    def f(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        cu, cv = u * nu, v * nv
        iu, iv = np.floor(cu), np.floor(cv)
        du, dv = cu - iu - 0.5, cv - iv - 0.5
        inside = du * du + dv * dv < radius * radius
        palette = np.asarray(colors, dtype=np.float64)
        pick = ((iu % nu) + 3 * (iv % nv)).astype(np.int64) % len(palette)
        out = np.array(_rgb(background, np.shape(u)))
        out[inside] = palette[pick[inside]]
        return out

    return f


def pixel_uv(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """uv at the pixel centres of an (H, W) image, project convention.

    Returns:
        ``(u, v)``, each of shape (H, W): ``u = (j + 0.5) / W``, ``v = 1 - (i + 0.5) / H``.
    """
    u = (np.arange(width) + 0.5) / width
    v = 1.0 - (np.arange(height) + 0.5) / height
    return np.meshgrid(u, v, indexing="xy")


def render_tile(atlas: np.ndarray, rect: tuple[float, float, float, float], fn: TextureFn) -> None:
    """Evaluate ``fn`` on the pixels of ``atlas`` whose centres fall in ``rect``, in place.

    The local coordinates passed to ``fn`` are ``(u - u0) / (u1 - u0)`` and
    ``(v - v0) / (v1 - v0)``, so the tile maps onto the unit square.

    Args:
        atlas: float image of shape (H, W, 3), row 0 at v = 1.
        rect: ``(u0, v0, u1, v1)`` in atlas uv.
        fn: the texture function.
    """
    h, w = atlas.shape[:2]
    u0, v0, u1, v1 = rect
    j0, j1 = round(u0 * w), round(u1 * w)
    i0, i1 = round((1.0 - v1) * h), round((1.0 - v0) * h)
    u, v = pixel_uv(h, w)
    u, v = u[i0:i1, j0:j1], v[i0:i1, j0:j1]
    atlas[i0:i1, j0:j1] = np.clip(fn((u - u0) / (u1 - u0), (v - v0) / (v1 - v0)), 0.0, 1.0)


def letters_tile(
    atlas: np.ndarray,
    rect: tuple[float, float, float, float],
    text: str,
    background: tuple[float, float, float],
    ink: tuple[float, float, float],
    rows: int = 3,
    rotate: bool = False,
) -> None:
    """Draw ``rows`` lines of ``text`` (PIL's default font) over the tile ``rect`` of ``atlas``, in place.

    Args:
        atlas: float image of shape (H, W, 3), row 0 at v = 1.
        rect: ``(u0, v0, u1, v1)`` in atlas uv.
        text: the text, repeated along each line to fill it.
        background: tile colour.
        ink: text colour.
        rows: number of text lines stacked along v.
        rotate: run the text along v instead of u (for long thin parts).
    """
    h, w = atlas.shape[:2]
    u0, v0, u1, v1 = rect
    j0, j1 = round(u0 * w), round(u1 * w)
    i0, i1 = round((1.0 - v1) * h), round((1.0 - v0) * h)
    tw, th = j1 - j0, i1 - i0
    if rotate:
        tw, th = th, tw
    bg = tuple(int(round(255 * c)) for c in background)
    fg = tuple(int(round(255 * c)) for c in ink)
    img = Image.new("RGB", (tw, th), bg)
    draw = ImageDraw.Draw(img)
    line_h = th / rows
    font = ImageFont.load_default(size=max(8, int(line_h * 0.7)))
    probe = draw.textlength(text + " ", font=font)
    repeat = max(1, int(np.ceil(tw / max(probe, 1.0))) + 1)
    line = (text + " ") * repeat
    for r in range(rows):
        draw.text(
            (2 + (r % 2) * probe / 3.0 - probe / 3.0, r * line_h + 0.12 * line_h), line, fill=fg, font=font
        )
    if rotate:
        img = img.transpose(Image.Transpose.ROTATE_90)
    atlas[i0:i1, j0:j1] = np.asarray(img, dtype=np.float64) / 255.0


def to_image(atlas: np.ndarray) -> Image.Image:
    """Convert a float (H, W, 3) atlas in [0, 1] to an 8-bit RGB PIL image."""
    return Image.fromarray(np.clip(np.round(atlas * 255.0), 0, 255).astype(np.uint8))
