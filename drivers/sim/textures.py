"""Procedural textures and the colour functions that paint scene surfaces.

A colour function maps ray hits (map-frame points (N, 3) and unit normals (N, 3), metres)
to albedo RGB in [0, 1] (N, 3). Each one works in its object's local frame
(``T_object_map``) and samples a procedurally generated texture image (bilinear), so a
surface point has the same colour from every viewpoint: what coloured ICP needs.

Texture generators return float32 HxWx3 images in [0, 1]; they are deterministic for a
given ``np.random.Generator`` state. Only numpy; no open3d.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = [
    "ColorFn",
    "CylindricalMap",
    "Decal",
    "PlanarMap",
    "PlaneDecals",
    "TriplanarMap",
    "UniformColor",
    "checker_texture",
    "dots_texture",
    "label_texture",
    "lettering_texture",
    "noise_texture",
    "pegboard_panel_texture",
    "printed_sheet_texture",
    "rotate_points",
    "sample_bilinear",
    "stripes_texture",
    "value_noise",
    "wood_texture",
]


class ColorFn(Protocol):
    def __call__(self, points_map: np.ndarray, normals_map: np.ndarray) -> np.ndarray: ...


# ----------------------------------------------------------------------------- generators

def value_noise(h: int, w: int, cell_px: float, rng: np.random.Generator, octaves: int = 3) -> np.ndarray:
    """Smooth 2D value noise (h, w) in [0, 1]: random lattice values, smoothstep-interpolated."""
    out = np.zeros((h, w), dtype=np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        c = max(cell_px / (2 ** o), 1.0)
        gh, gw = int(np.ceil(h / c)) + 2, int(np.ceil(w / c)) + 2
        lattice = rng.random((gh, gw)).astype(np.float32)
        y = np.arange(h, dtype=np.float32) / c
        x = np.arange(w, dtype=np.float32) / c
        y0, x0 = np.floor(y).astype(int), np.floor(x).astype(int)
        fy, fx = y - y0, x - x0
        fy, fx = fy * fy * (3 - 2 * fy), fx * fx * (3 - 2 * fx)
        a = lattice[y0][:, x0]
        b = lattice[y0][:, x0 + 1]
        cc = lattice[y0 + 1][:, x0]
        d = lattice[y0 + 1][:, x0 + 1]
        top = a + (b - a) * fx[None, :]
        bot = cc + (d - cc) * fx[None, :]
        out += amp * (top + (bot - top) * fy[:, None])
        total += amp
        amp *= 0.5
    return out / total


def _mix(c0, c1, t: np.ndarray) -> np.ndarray:
    c0 = np.asarray(c0, dtype=np.float32)
    c1 = np.asarray(c1, dtype=np.float32)
    return c0 + (c1 - c0) * t[..., None]


def wood_texture(h: int, w: int, rng: np.random.Generator, light=(0.78, 0.60, 0.40), dark=(0.50, 0.33, 0.18)) -> np.ndarray:
    """Wood grain: rings along the image's x direction, warped by noise, plus fine streaks."""
    n = value_noise(h, w, 64, rng, octaves=3)
    streak = value_noise(h, w, 4, rng, octaves=1)
    yy = np.arange(h, dtype=np.float32)[:, None]
    rings = 0.5 + 0.5 * np.sin(2 * np.pi * (yy / 23.0 + 1.5 * n))
    t = np.clip(0.65 * rings ** 3 + 0.25 * streak + 0.1 * n, 0, 1)
    return _mix(light, dark, t)


def noise_texture(h: int, w: int, rng: np.random.Generator, base=(0.5, 0.5, 0.5), amp: float = 0.06,
                  cell_px: float = 40.0, seams_px: int = 0) -> np.ndarray:
    """A nearly uniform colour with faint blob noise (and optional faint tile seams every seams_px)."""
    n = value_noise(h, w, cell_px, rng, octaves=4) - 0.5
    img = np.asarray(base, dtype=np.float32)[None, None, :] + amp * n[..., None]
    if seams_px > 0:
        yy, xx = np.mgrid[0:h, 0:w]
        seam = ((yy % seams_px) < 2) | ((xx % seams_px) < 2)
        img[seam] *= 0.88
    return np.clip(img, 0, 1).astype(np.float32)


_GLYPHS: np.ndarray | None = None


def _glyph_bank(rng_seed: int = 1234, n: int = 40) -> np.ndarray:
    """(n, 7, 5) bool pseudo-letters: random strokes on a 5x7 grid (fixed seed)."""
    global _GLYPHS
    if _GLYPHS is None:
        r = np.random.default_rng(rng_seed)
        bank = np.zeros((n, 7, 5), dtype=bool)
        for i in range(n):
            g = bank[i]
            for _ in range(r.integers(2, 5)):
                kind = r.integers(0, 3)
                if kind == 0:   # vertical stroke
                    c = r.integers(0, 5)
                    a, b = sorted(r.integers(0, 7, 2))
                    g[a:b + 1, c] = True
                elif kind == 1:  # horizontal stroke
                    rr = r.integers(0, 7)
                    a, b = sorted(r.integers(0, 5, 2))
                    g[rr, a:b + 1] = True
                else:            # diagonal
                    s = r.integers(0, 3)
                    for k in range(5):
                        if 0 <= s + k < 7:
                            g[s + k, k if r.random() < 0.5 else 4 - k] = True
            if g.sum() < 6:
                g[:, 0] = True
        _GLYPHS = bank
    return _GLYPHS


def lettering_texture(h: int, w: int, rng: np.random.Generator, bg=(0.95, 0.95, 0.92), ink=(0.08, 0.08, 0.1),
                      glyph_px: int = 3, margin_px: int = 6) -> np.ndarray:
    """Rows of pseudo-letters (words separated by spaces) in ``ink`` on ``bg``."""
    bank = _glyph_bank()
    img = np.empty((h, w, 3), dtype=np.float32)
    img[:] = np.asarray(bg, dtype=np.float32)
    gh, gw = 7 * glyph_px, 5 * glyph_px
    line_h = gh + 3 * glyph_px
    y = margin_px
    while y + gh <= h - margin_px:
        x = margin_px
        while x + gw <= w - margin_px:
            if rng.random() < 0.18:          # a space
                x += gw
                continue
            g = np.kron(bank[rng.integers(0, len(bank))], np.ones((glyph_px, glyph_px), dtype=bool))
            img[y:y + gh, x:x + gw][g] = np.asarray(ink, dtype=np.float32)
            x += gw + glyph_px
        y += line_h
    return img


def stripes_texture(h: int, w: int, c0, c1, period_px: float, angle_deg: float = 45.0) -> np.ndarray:
    """Two-colour stripes at an angle (hazard tape)."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    a = np.radians(angle_deg)
    s = (xx * np.cos(a) + yy * np.sin(a)) / period_px
    t = (np.floor(s) % 2).astype(np.float32)
    return _mix(c0, c1, t)


def checker_texture(h: int, w: int, colors: list, cell_px: int) -> np.ndarray:
    """A checkerboard cycling through ``colors``."""
    yy, xx = np.mgrid[0:h, 0:w]
    idx = ((yy // cell_px) + 2 * (xx // cell_px)) % len(colors)
    return np.asarray(colors, dtype=np.float32)[idx]


def dots_texture(h: int, w: int, bg, dot, spacing_px: int, radius_px: float, rng: np.random.Generator | None = None,
                 jitter_px: float = 0.0) -> np.ndarray:
    """Dots on a grid (pegboard holes, polka dots); optional random jitter of each dot."""
    img = np.empty((h, w, 3), dtype=np.float32)
    img[:] = np.asarray(bg, dtype=np.float32)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    cy = (yy // spacing_px) * spacing_px + spacing_px / 2
    cx = (xx // spacing_px) * spacing_px + spacing_px / 2
    if rng is not None and jitter_px > 0:
        gy, gx = h // spacing_px + 1, w // spacing_px + 1
        jy = rng.uniform(-jitter_px, jitter_px, (gy, gx)).astype(np.float32)
        jx = rng.uniform(-jitter_px, jitter_px, (gy, gx)).astype(np.float32)
        iy, ix = (yy // spacing_px).astype(int), (xx // spacing_px).astype(int)
        cy = cy + jy[iy, ix]
        cx = cx + jx[iy, ix]
    inside = (yy - cy) ** 2 + (xx - cx) ** 2 <= radius_px ** 2
    img[inside] = np.asarray(dot, dtype=np.float32)
    return img


def _paste(img: np.ndarray, patch: np.ndarray, y: int, x: int) -> None:
    h = min(patch.shape[0], img.shape[0] - y)
    w = min(patch.shape[1], img.shape[1] - x)
    img[y:y + h, x:x + w] = patch[:h, :w]


def _blobs(h: int, w: int, rng: np.random.Generator, n: int) -> np.ndarray:
    """Colourful soft-edged ellipses on white (a poster / logo)."""
    img = np.ones((h, w, 3), dtype=np.float32)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    for _ in range(n):
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        ry, rx = rng.uniform(0.05, 0.25) * h, rng.uniform(0.05, 0.25) * w
        col = rng.uniform(0.05, 0.95, 3).astype(np.float32)
        m = ((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 <= 1.0
        img[m] = col
    return img


def pegboard_panel_texture(h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """The back panel: tan pegboard with dark holes, faint noise, posters and a lettered sign.

    Image x runs along the panel's width, image y down from its top edge; 2 mm per pixel
    is intended (a 1.6 x 1.0 m panel -> 500 x 800 px).
    """
    img = dots_texture(h, w, bg=(0.80, 0.68, 0.50), dot=(0.22, 0.17, 0.12), spacing_px=13, radius_px=2.6)
    img *= (0.92 + 0.16 * value_noise(h, w, 50, rng, octaves=3))[..., None]
    # Upper part (seen from further back): two posters and a sign.
    _paste(img, _blobs(150, 110, rng, 14), 40, 60)
    _paste(img, lettering_texture(60, 110, rng, bg=(1.0, 1.0, 0.85), ink=(0.1, 0.1, 0.4), glyph_px=2), 195, 60)
    _paste(img, _blobs(120, 160, rng, 10), 60, 300)
    _paste(img, lettering_texture(40, 300, rng, bg=(0.1, 0.3, 0.6), ink=(1.0, 1.0, 1.0), glyph_px=4), 250, 250)
    # Lower part (rows 330-500 = 0.84-0.50 m above the floor; what the sampling pose sees).
    _paste(img, _blobs(100, 110, rng, 12), 315, 150)
    _paste(img, lettering_texture(55, 110, rng, bg=(1.0, 1.0, 0.85), ink=(0.1, 0.1, 0.4), glyph_px=2), 420, 150)
    _paste(img, _blobs(110, 150, rng, 12), 330, 300)
    _paste(img, checker_texture(100, 120, [(0.9, 0.1, 0.1), (0.1, 0.6, 0.2), (0.1, 0.2, 0.8), (0.95, 0.85, 0.1),
                                           (0.95, 0.95, 0.95), (0.1, 0.1, 0.1)], 20), 320, 500)
    _paste(img, lettering_texture(60, 220, rng, bg=(0.96, 0.96, 0.96), ink=(0.7, 0.05, 0.05), glyph_px=3), 435, 470)
    _paste(img, _blobs(140, 100, rng, 14), 330, 660)
    _paste(img, _blobs(90, 90, rng, 9), 400, 40)
    return np.clip(img, 0, 1).astype(np.float32)


def label_texture(h: int, w: int, rng: np.random.Generator, body=(0.15, 0.35, 0.75)) -> np.ndarray:
    """A container body colour with a white label band (lettering + logo blobs) around its middle."""
    img = noise_texture(h, w, rng, base=body, amp=0.08, cell_px=30)
    band_y0, band_y1 = int(0.35 * h), int(0.7 * h)
    lab = lettering_texture(band_y1 - band_y0, w, rng, bg=(0.97, 0.97, 0.95), ink=(0.05, 0.05, 0.05), glyph_px=3)
    img[band_y0:band_y1] = lab
    for k in range(4):
        logo = _blobs(band_y1 - band_y0 - 8, 40, rng, 6)
        _paste(img, logo, band_y0 + 4, int((k + 0.1) * w / 4))
    return img


# ----------------------------------------------------------------------------- sampling

def sample_bilinear(tex: np.ndarray, u: np.ndarray, v: np.ndarray, wrap: bool = True) -> np.ndarray:
    """Sample an HxWx3 texture at float pixel coordinates (u along x/columns, v along y/rows)."""
    H, W = tex.shape[:2]
    u = u.astype(np.float32) - 0.5
    v = v.astype(np.float32) - 0.5
    u0 = np.floor(u)
    v0 = np.floor(v)
    fu = (u - u0)[:, None]
    fv = (v - v0)[:, None]
    u0 = u0.astype(np.int64)
    v0 = v0.astype(np.int64)
    if wrap:
        x0, x1 = u0 % W, (u0 + 1) % W
        y0, y1 = (v0 % H) * W, ((v0 + 1) % H) * W
    else:
        x0, x1 = np.clip(u0, 0, W - 1), np.clip(u0 + 1, 0, W - 1)
        y0, y1 = np.clip(v0, 0, H - 1) * W, np.clip(v0 + 1, 0, H - 1) * W
    flat = tex.reshape(-1, tex.shape[2])
    a = np.take(flat, y0 + x0, axis=0)
    b = np.take(flat, y0 + x1, axis=0)
    c = np.take(flat, y1 + x0, axis=0)
    d = np.take(flat, y1 + x1, axis=0)
    top = a + (b - a) * fu
    bot = c + (d - c) * fu
    return top + (bot - top) * fv


def rotate_points(R: np.ndarray, p: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
    """``p @ R.T + t`` for (N, 3) float32 points, column by column.

    Avoids BLAS for a 3-wide product: OpenBLAS thread wake-ups cost milliseconds per
    call on a busy 2-core machine, this costs ~1 ns per point.
    """
    R = np.asarray(R, dtype=np.float32)
    out = np.empty((p.shape[0], 3), dtype=np.float32)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    for i in range(3):
        col = out[:, i]
        np.multiply(x, R[i, 0], out=col)
        col += y * R[i, 1]
        col += z * R[i, 2]
        if t is not None:
            col += np.float32(t[i])
    return out


def _to_local(T_object_map: np.ndarray, p: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    R = T_object_map[:3, :3]
    return rotate_points(R, p, T_object_map[:3, 3]), rotate_points(R, n)


@dataclass
class PlanarMap:
    """Project local coordinates ``axes`` (u, v) onto a texture: pixel = (local - origin) / texel_m."""

    T_object_map: np.ndarray
    texture: np.ndarray
    texel_m: float
    axes: tuple[int, int] = (0, 1)
    origin: tuple[float, float] = (0.0, 0.0)
    flip_v: bool = False
    wrap: bool = True

    def __call__(self, points_map: np.ndarray, normals_map: np.ndarray) -> np.ndarray:
        p, _ = _to_local(self.T_object_map, points_map, normals_map)
        u = (p[:, self.axes[0]] - self.origin[0]) / self.texel_m
        v = (p[:, self.axes[1]] - self.origin[1]) / self.texel_m
        if self.flip_v:
            v = -v
        return sample_bilinear(self.texture, u, v, wrap=self.wrap)


@dataclass
class TriplanarMap:
    """Box-like objects: each hit is projected along its dominant local normal axis (tiled texture)."""

    T_object_map: np.ndarray
    texture: np.ndarray
    texel_m: float

    def __call__(self, points_map: np.ndarray, normals_map: np.ndarray) -> np.ndarray:
        p, n = _to_local(self.T_object_map, points_map, normals_map)
        dom = np.argmax(np.abs(n), axis=1)
        out = np.empty_like(p)
        for axis, (a, b) in ((0, (1, 2)), (1, (0, 2)), (2, (0, 1))):
            m = dom == axis
            if np.any(m):
                # offset each face so that opposite/adjacent faces do not look the same
                out[m] = sample_bilinear(self.texture, p[m, a] / self.texel_m + 97.0 * axis,
                                         -p[m, b] / self.texel_m + 61.0 * axis)
        return out


@dataclass
class CylindricalMap:
    """Cylinders with local z as the axis: side u = angle * radius, v = down from the top (z_top - z);
    caps (|n_z| > 0.7) sample ``cap_texture`` (or the side texture) planar in local x, y."""

    T_object_map: np.ndarray
    radius: float
    z_top: float
    texture: np.ndarray
    texel_m: float
    cap_texture: np.ndarray | None = None

    def __call__(self, points_map: np.ndarray, normals_map: np.ndarray) -> np.ndarray:
        p, n = _to_local(self.T_object_map, points_map, normals_map)
        cap = np.abs(n[:, 2]) > 0.7
        out = np.empty_like(p)
        side = ~cap
        if np.any(side):
            ang = np.arctan2(p[side, 1], p[side, 0])
            u = (ang + np.pi) * self.radius / self.texel_m
            v = (self.z_top - p[side, 2]) / self.texel_m
            out[side] = sample_bilinear(self.texture, u, v, wrap=True)
        if np.any(cap):
            tex = self.cap_texture if self.cap_texture is not None else self.texture
            out[cap] = sample_bilinear(tex, p[cap, 0] / self.texel_m, p[cap, 1] / self.texel_m, wrap=True)
        return out


def printed_sheet_texture(h: int, w: int, rng: np.random.Generator, kind: int = 0) -> np.ndarray:
    """A richly printed sheet of paper (white margin; posters, lettering, checkers, colour noise).

    ``kind`` 0, 1, 2 give three different layouts (the ablation scenes' "three printed sheets").
    """
    img = np.ones((h, w, 3), dtype=np.float32) * np.float32(0.97)
    m = max(2, int(0.04 * min(h, w)))
    ih, iw = h - 2 * m, w - 2 * m
    if kind == 0:
        _paste(img, _blobs(ih * 2 // 3, iw, rng, 18), m, m)
        _paste(img, lettering_texture(ih - ih * 2 // 3, iw, rng, glyph_px=3), m + ih * 2 // 3, m)
    elif kind == 1:
        _paste(img, checker_texture(ih // 2, iw, [(0.9, 0.1, 0.1), (0.1, 0.6, 0.2), (0.1, 0.2, 0.8),
                                                 (0.95, 0.85, 0.1), (0.1, 0.1, 0.1)], max(4, iw // 12)), m, m)
        _paste(img, lettering_texture(ih - ih // 2, iw, rng, bg=(0.1, 0.3, 0.6), ink=(1.0, 1.0, 0.9), glyph_px=4),
               m + ih // 2, m)
    else:
        n = np.stack([value_noise(ih, iw, max(8.0, iw / 10), rng, octaves=4) for _ in range(3)], axis=-1)
        _paste(img, np.clip(0.1 + 0.9 * n, 0, 1), m, m)
        _paste(img, _blobs(ih // 3, iw // 2, rng, 10), m + ih // 3, m + iw // 4)
    return np.clip(img, 0, 1).astype(np.float32)


@dataclass
class UniformColor:
    """One pure colour everywhere."""

    rgb: tuple[float, float, float]

    def __call__(self, points_map: np.ndarray, normals_map: np.ndarray) -> np.ndarray:
        out = np.empty((points_map.shape[0], 3), dtype=np.float32)
        out[:] = np.asarray(self.rgb, dtype=np.float32)
        return out


@dataclass
class Decal:
    """A printed sheet on a plane: centre (m) and yaw (deg) in the plane's local x, y; size (m)."""

    center: tuple[float, float]
    yaw_deg: float
    size: tuple[float, float]
    texture: np.ndarray


@dataclass
class PlaneDecals:
    """A plane of one colour with exact dots and printed sheets, in its local x, y (z = normal).

    Dots ``(x, y, radius, rgb)`` are evaluated exactly per hit (a sharp edge at any distance);
    sheets sample their texture bilinearly (texel = size / texture pixels).
    """

    T_object_map: np.ndarray
    base_rgb: tuple[float, float, float]
    dots: list[tuple[float, float, float, tuple[float, float, float]]]
    decals: list[Decal]

    def __call__(self, points_map: np.ndarray, normals_map: np.ndarray) -> np.ndarray:
        p, _ = _to_local(self.T_object_map, points_map, normals_map)
        out = np.empty((p.shape[0], 3), dtype=np.float32)
        out[:] = np.asarray(self.base_rgb, dtype=np.float32)
        x, y = p[:, 0], p[:, 1]
        for d in self.decals:
            c, s = np.cos(np.radians(d.yaw_deg)), np.sin(np.radians(d.yaw_deg))
            lx = (x - d.center[0]) * c + (y - d.center[1]) * s
            ly = -(x - d.center[0]) * s + (y - d.center[1]) * c
            inside = (np.abs(lx) <= d.size[0] / 2) & (np.abs(ly) <= d.size[1] / 2)
            if np.any(inside):
                th, tw = d.texture.shape[:2]
                u = (lx[inside] + d.size[0] / 2) / d.size[0] * tw
                v = (ly[inside] + d.size[1] / 2) / d.size[1] * th
                out[inside] = sample_bilinear(d.texture, u, v, wrap=False)
        for cx, cy, r, rgb in self.dots:
            inside = (x - cx) ** 2 + (y - cy) ** 2 <= r * r
            out[inside] = np.asarray(rgb, dtype=np.float32)
        return out
