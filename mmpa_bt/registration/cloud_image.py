"""A coloured cloud seen as an RGB-D image: the ORB image stage for inputs that are clouds.

:func:`render_cloud` projects a coloured cloud given in its camera optical frame (x right,
y down, z forward, metres) into a virtual pinhole camera at the cloud's origin and returns an
:class:`~mmpa_bt.rgbd.RGBDFrame` (uint8 RGB, float32 depth in metres, 0 = empty) that
:mod:`mmpa_bt.registration.image` reads like a captured frame.

- Intrinsics (:func:`virtual_intrinsics`): square pixels, focal length and principal point
  chosen so that the robust (1st-99th percentile) angular extent of the cloud (``x/z``,
  ``y/z``) fills the image; or given, so that a source is rendered at the scale of its
  reference (ORB matches best at equal scale).
- Splats (:func:`splat_sides`): each point covers a square of pixels whose side follows the
  local point spacing in the image (from the point count of its 8 x 8 px cell), so a
  full-resolution cloud stays 1 px per point and a voxel-downsampled one (3 mm at 0.5 m: about
  3 px apart) is covered; two passes of :func:`fill_holes` close the gaps an irregular voxel
  grid leaves.
- Z-buffer: the nearest point wins each pixel: a float64 key packs the quantised depth with the
  point number, ``np.minimum.at`` puts the points of one splat side at their centre pixels and
  a min-filter (``cv2.erode``) of that side spreads them; points with ``z <= 0`` or non-finite
  are ignored, and so are points outside the image.
- Empty pixels keep depth 0 and get a smooth extension of the seen colours
  (:func:`extend_colours`): a black background would put strong ORB corners all along the
  border of the seen region (and crowd out the scene's own under the feature cap).

Vectorised (numpy, OpenCV filters): about 30-45 ms for 300k points on one loaded core.
"""

from __future__ import annotations

import numpy as np

from mmpa_bt.rgbd import Intrinsics, RGBDFrame

__all__ = ["virtual_intrinsics", "splat_sides", "fill_holes", "extend_colours", "render_cloud", "MIN_RENDER_POINTS"]

#: fewer visible points than this give no image (nothing ORB could match)
MIN_RENDER_POINTS = 100
_CELL_PX = 8                    # grid cell (px) of the local spacing estimate
_MAX_SIDE_PX = 9                # splats are never larger (px)
_SIDE_FACTOR = 1.8              # splat side / estimated spacing (voxel grids are irregular) ...
_SIDE_SLACK = 0.8 + 1e-9        # ... minus this: a full-resolution cloud (1 px apart) stays 1 px
_FILL_PASSES = 2                # hole-filling passes after splatting
_DEPTH_QUANTUM_M = 1e-5         # depth resolution of the z-buffer (m)
_EMPTY = np.inf                 # z-buffer key of an empty pixel
_EXTEND_KERNELS_PX = (3, 9, 33)     # box filters (quarter resolution) that colour the empty pixels


def _columns(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, z, front): contiguous coordinate columns and the mask of finite points with ``z > 0``."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    x, y, z = (np.ascontiguousarray(pts[:, i]) for i in range(3))
    with np.errstate(invalid="ignore"):
        front = np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & (z > 0)
    return x, y, z, front


def virtual_intrinsics(points: np.ndarray, width: int = 640, height: int = 480,
                       percentile: float = 1.0) -> Intrinsics | None:
    """Square-pixel intrinsics whose ``width x height`` image holds the ``[percentile, 100 - percentile]``
    range of the cloud's ``x/z`` and ``y/z`` (camera frame), centred; None without a point in front
    (``z > 0``). The percentiles are taken over an even sample of at most about 50k points."""
    x, y, z, front = _columns(points)
    idx = np.flatnonzero(front)
    if len(idx) == 0:
        return None
    idx = idx[::max(1, len(idx) // 50_000)]
    a, b = x[idx] / z[idx], y[idx] / z[idx]
    a_lo, a_hi = np.percentile(a, [percentile, 100.0 - percentile])
    b_lo, b_hi = np.percentile(b, [percentile, 100.0 - percentile])
    f = 1.0 / max(float(a_hi - a_lo) / (width - 1), float(b_hi - b_lo) / (height - 1), 1e-9)
    cx = (width - 1) / 2.0 - f * float(a_hi + a_lo) / 2.0
    cy = (height - 1) / 2.0 - f * float(b_hi + b_lo) / 2.0
    return Intrinsics(fx=f, fy=f, cx=cx, cy=cy, width=int(width), height=int(height))


def splat_sides(ui: np.ndarray, vi: np.ndarray, width: int, height: int) -> np.ndarray:
    """Splat side (px, 1 to 9) of each projected point (pixel ``ui``, ``vi``) from the local density:
    ``n`` points spread over an ``8 x 8`` px cell are ``8 / sqrt(n)`` px apart, ``n`` the largest count
    of the cell and its 8 neighbours (a cell on the cloud's border is only partly covered); side
    ``ceil(1.8 * spacing - 0.8)``."""
    cw, ch = -(-width // _CELL_PX), -(-height // _CELL_PX)
    cell = (vi // _CELL_PX) * cw + ui // _CELL_PX
    counts = np.bincount(cell, minlength=cw * ch).reshape(ch, cw)
    padded = np.pad(counts, 1)
    dense = np.max([padded[1 + dv:1 + dv + ch, 1 + du:1 + du + cw] for dv in (-1, 0, 1) for du in (-1, 0, 1)],
                   axis=0).ravel()
    with np.errstate(divide="ignore"):
        spacing = _CELL_PX / np.sqrt(dense.astype(np.float64))
    side_of_cell = np.clip(np.ceil(_SIDE_FACTOR * spacing - _SIDE_SLACK), 1, _MAX_SIDE_PX).astype(np.int64)
    return side_of_cell[cell]


def fill_holes(keys: np.ndarray, passes: int = _FILL_PASSES, min_neighbours: int = 5) -> np.ndarray:
    """A z-buffer (float64 keys, ``inf`` = empty, HxW) whose empty pixels with at least
    ``min_neighbours`` filled of their 8 take the nearest (smallest key) of them, ``passes`` times:
    the gaps between splats close, a pixel beside a straight border (3 filled neighbours) stays empty."""
    import cv2

    out = np.ascontiguousarray(keys, dtype=np.float64).copy()
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(passes):
        empty = np.isinf(out)
        if not empty.any():
            break
        filled = cv2.boxFilter((~empty).astype(np.uint8), -1, (3, 3), normalize=False,
                               borderType=cv2.BORDER_CONSTANT)
        nearest = cv2.erode(out, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=_EMPTY)
        fill = empty & (filled >= min_neighbours)
        out[fill] = nearest[fill]
    return out


def extend_colours(color: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """``color`` (HxWx3 uint8) with the pixels not ``seen`` (HxW bool) coloured by a smooth extension of
    the seen ones (normalised box filters of about 12, 36 and 132 px on a quarter-resolution copy,
    then the mean colour): the border of the seen region makes no image corners, as the border of a
    capture's valid depth does not."""
    import cv2

    if seen.all() or not seen.any():
        return color
    H, W = seen.shape
    h, w = max(1, H // 4), max(1, W // 4)
    weight = cv2.resize(seen.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    src = cv2.resize((color * seen[..., None]).astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
    small = np.zeros((h, w, 3), np.float32)
    todo = np.ones((h, w), bool)
    for k in _EXTEND_KERNELS_PX:
        den = cv2.blur(weight, (k, k), borderType=cv2.BORDER_CONSTANT)
        take = todo & (den > 1e-3)
        if take.any():
            small[take] = cv2.blur(src, (k, k), borderType=cv2.BORDER_CONSTANT)[take] / den[take][:, None]
            todo &= ~take
    small[todo] = src.reshape(-1, 3).sum(axis=0) / max(float(weight.sum()), 1e-6)      # the mean seen colour
    up = np.clip(np.rint(cv2.resize(small, (W, H), interpolation=cv2.INTER_LINEAR)), 0, 255).astype(np.uint8)
    return np.where(seen[..., None], color, up)


def render_cloud(points: np.ndarray, colors: np.ndarray | None, intrinsics: Intrinsics | None = None, *,
                 width: int = 640, height: int = 480, min_points: int = MIN_RENDER_POINTS) -> RGBDFrame | None:
    """The RGB-D image of a coloured cloud (camera optical frame, m; colours RGB in [0, 1]) seen from
    its origin with ``intrinsics`` (default: :func:`virtual_intrinsics` of the cloud, ``width x height``).

    None when the cloud has no colours or fewer than ``min_points`` points project into the image.
    The frame's ``meta["rendered"]`` is True; its ``intrinsics`` are the virtual ones."""
    import cv2

    if colors is None:
        return None
    cols = np.asarray(colors).reshape(-1, 3)
    x, y, z, front = _columns(points)
    if len(cols) != len(z) or int(np.count_nonzero(front)) < min_points:
        return None
    K = intrinsics if intrinsics is not None else virtual_intrinsics(points, width, height)
    if K is None:
        return None
    W, H = int(K.width), int(K.height)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.rint(x / z * K.fx + K.cx)
        v = np.rint(y / z * K.fy + K.cy)
        idx = np.flatnonzero(front & (u >= 0) & (u < W) & (v >= 0) & (v < H))
    if len(idx) < min_points:
        return None
    ui, vi, zi = u[idx].astype(np.int64), v[idx].astype(np.int64), z[idx]
    side = splat_sides(ui, vi, W, H)

    # key = quantised depth * 2^bits + point number (exact in float64: < 2^53); the points of one splat
    # side s go to their centre pixels (nearest first), then an s x s min-filter spreads them
    bits = max(1, int(len(idx) - 1).bit_length())
    zq = np.minimum(np.rint(zi / _DEPTH_QUANTUM_M), float(2 ** (53 - bits) - 1))
    key = zq * float(2 ** bits) + np.arange(len(idx), dtype=np.float64)
    centre = vi * W + ui
    sizes = np.flatnonzero(np.bincount(side))
    best = None
    for s in sizes.tolist():
        sel = np.flatnonzero(side == s) if len(sizes) > 1 else slice(None)
        buf = np.full(H * W, _EMPTY)
        np.minimum.at(buf, centre[sel], key[sel])
        buf = buf.reshape(H, W)
        if s > 1:       # covers centre + [-(s - 1) // 2, s // 2] in u and v
            buf = cv2.erode(buf, np.ones((s, s), np.uint8), anchor=(s // 2, s // 2),
                            borderType=cv2.BORDER_CONSTANT, borderValue=_EMPTY)
        best = buf if best is None else np.minimum(best, buf)
    best = fill_holes(best).ravel()

    hit = np.flatnonzero(np.isfinite(best))
    winner = best[hit].astype(np.int64) & ((1 << bits) - 1)
    depth = np.zeros(H * W, dtype=np.float32)
    depth[hit] = zi[winner]
    rows = idx[winner]
    planes = np.zeros((3, H * W), dtype=np.uint8)        # one channel at a time: 1-D gathers are fast
    for ch in range(3):
        c = np.nan_to_num(np.asarray(cols[rows, ch], dtype=np.float64))
        planes[ch, hit] = np.clip(np.rint(c * 255.0), 0, 255).astype(np.uint8)
    color = np.ascontiguousarray(planes.T).reshape(H, W, 3)
    depth = depth.reshape(H, W)
    return RGBDFrame(color=extend_colours(color, depth > 0), depth=depth, intrinsics=K, meta={"rendered": True})
