"""The colour image aligned to the depth image of one RGB-D capture.

A capture's colour and depth come from two sensors. When they are not exposed at the same
instant (Kinect v1 and the TUM sequences: about 16 ms apart; a camera without hardware sync)
or their factory extrinsic is slightly off, the colour image is displaced against the depth
it is registered to: on a camera turning at 30-50 deg/s that is 5-15 px, 3-5 cm at 2.8 m.
Every colour cue of the registration (coloured ICP, the ORB image stage lifted by depth, the
colour checks of the verdict) then disagrees with the geometry by that much, and the disagreement
looks like pose uncertainty.

The displacement is measured inside the one capture: the depth discontinuities (object outlines)
must coincide with intensity edges. :func:`estimate_color_shift` correlates the two edge maps
(normalised cross-correlation, ``cv2.matchTemplate``) over shifts of up to
``color_alignment_max_px`` pixels and refines the peak to a sub-pixel shift ``(du, dv)``: the
colour pixel ``(u + du, v + dv)`` shows what the depth pixel ``(u, v)`` measured. It is applied
only when the data can tell: the peak correlation is at least ``color_alignment_min_correlation``,
it lies inside the search window, and no other shift correlates nearly as well (the best other
local maximum stands at most ``color_alignment_max_ambiguity`` as high above the surface's median,
a ratio test as for image matches); a scene without outlines that colour follows (plain walls,
fur) keeps its colours. A rigid pure shift models a turning camera well (rotation moves every
pixel alike; translation adds parallax of about 1 px at 2.8 m).

Inputs: an :class:`~mmpa_bt.rgbd.RGBDFrame` (:func:`align_frame`), or a coloured cloud in its camera
optical frame (metres), measured on its rendering from the origin (:func:`align_cloud_colors`),
so that a cloud and a frame of one capture are corrected alike. Pixels: u right, v down.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from mmpa_bt.registration.cloud_image import render_cloud, virtual_intrinsics
from mmpa_bt.registration.config import RegistrationConfig
from mmpa_bt.rgbd import RGBDFrame

__all__ = ["ColorAlignment", "estimate_color_shift", "align_frame", "align_cloud_colors", "aligned_input", "NOT_MEASURED"]

_BLUR_PX = 1.5                  # Gaussian sigma of both edge maps (px): the peak stays smooth at sub-pixel shifts
_DEPTH_EDGE_CLIP_PERCENTILE = 99.0
_MIN_APPLIED_PX = 0.5           # shifts below this are not worth resampling the colours
_SEPARATE_PX = 3.0              # another local maximum at least this far from the peak competes with it


@dataclass(frozen=True)
class ColorAlignment:
    """Outcome of :func:`estimate_color_shift`.

    ``shift_px`` (du, dv): the colour pixel ``(u + du, v + dv)`` shows what depth pixel ``(u, v)``
    measured; ``applied``: the colours were moved by it; ``correlation`` the edge maps' correlation
    at the shift, ``zero_correlation`` at no shift; ``reason`` why it was (not) applied."""

    shift_px: tuple[float, float]
    applied: bool
    correlation: float
    zero_correlation: float
    reason: str

    def to_dict(self) -> dict[str, object]:
        return {"shift_px": [float(self.shift_px[0]), float(self.shift_px[1])], "applied": self.applied,
                "correlation": float(self.correlation), "zero_correlation": float(self.zero_correlation),
                "reason": self.reason}


#: the alignment of an input that has no colour image to measure (colourless, or alignment off)
NOT_MEASURED = ColorAlignment((0.0, 0.0), False, 0.0, 0.0, "not measured")


def _edge_maps(color_rgb: np.ndarray, depth_m: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(depth edges, colour edges) as float32 images, or None without enough valid depth.

    Only pixels with a depth reading take part: elsewhere both maps hold their own mean, which adds
    nothing to a normalised correlation. So holes in the depth (and a cloud's rendering, whose
    empty pixels have made-up colours) do not count, and a frame and its cloud read alike."""
    import cv2

    depth = np.asarray(depth_m, dtype=np.float32)
    valid = np.isfinite(depth) & (depth > 0)
    inner = cv2.erode(valid.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    if np.count_nonzero(inner) < 0.05 * inner.size:
        return None
    log_depth = np.where(valid, np.log(np.maximum(depth, 1e-3)), 0.0).astype(np.float32)
    depth_edges = np.hypot(cv2.Sobel(log_depth, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(log_depth, cv2.CV_32F, 0, 1, ksize=3))
    depth_edges = np.minimum(depth_edges, np.percentile(depth_edges[inner], _DEPTH_EDGE_CLIP_PERCENTILE))
    grey = cv2.cvtColor(np.ascontiguousarray(color_rgb, dtype=np.uint8), cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    color_edges = np.hypot(cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3))
    out = []
    for edges, seen in ((depth_edges, inner), (color_edges, valid)):
        blurred = cv2.GaussianBlur(np.ascontiguousarray(edges, dtype=np.float32), (0, 0), _BLUR_PX)
        out.append(np.where(seen, blurred, float(blurred[seen].mean())).astype(np.float32))
    return out[0], out[1]


def _ambiguity(scores: np.ndarray, iy: int, ix: int) -> float:
    """Height of the best other local maximum (at least ``_SEPARATE_PX`` from the peak at ``iy, ix``)
    above the surface's median, as a fraction of the peak's: 0 one clear peak, 1 a tie."""
    import cv2

    base = float(np.median(scores))
    local = scores >= cv2.dilate(scores, np.ones((5, 5), np.uint8))
    yy, xx = np.nonzero(local)
    far = np.hypot(yy - iy, xx - ix) >= _SEPARATE_PX
    if not np.any(far):
        return 0.0
    return float(max(0.0, float(scores[yy[far], xx[far]].max()) - base) / max(float(scores[iy, ix]) - base, 1e-9))


def _subpixel(left: float, centre: float, right: float) -> float:
    """Offset (-0.5..0.5) of a parabola's vertex through three samples at -1, 0, 1."""
    den = left - 2.0 * centre + right
    return 0.0 if den >= 0 else float(np.clip(0.5 * (left - right) / den, -0.5, 0.5))


def estimate_color_shift(color_rgb: np.ndarray, depth_m: np.ndarray, cfg: RegistrationConfig) -> ColorAlignment:
    """The shift of ``color_rgb`` (uint8 H x W x 3) against ``depth_m`` (H x W, metres, 0 = none) of
    one capture (see the module docstring); ``applied`` tells whether it should be corrected."""
    import cv2

    R = int(cfg.color_alignment_max_px)
    maps = _edge_maps(color_rgb, depth_m)
    H, W = np.shape(depth_m)[:2]
    if maps is None or H <= 4 * R or W <= 4 * R:
        return ColorAlignment((0.0, 0.0), False, 0.0, 0.0, "too little valid depth to measure")
    depth_edges, color_edges = maps
    template = np.ascontiguousarray(depth_edges[R:H - R, R:W - R])
    if float(template.std()) < 1e-9 or float(color_edges.std()) < 1e-9:
        return ColorAlignment((0.0, 0.0), False, 0.0, 0.0, "no edges to measure")
    scores = cv2.matchTemplate(color_edges, template, cv2.TM_CCOEFF_NORMED)       # (2R+1, 2R+1), index = shift + R
    scores = np.nan_to_num(scores, nan=-1.0)
    iy, ix = np.unravel_index(int(np.argmax(scores)), scores.shape)
    peak, zero = float(scores[iy, ix]), float(scores[R, R])
    if peak < cfg.color_alignment_min_correlation:
        return ColorAlignment((0.0, 0.0), False, peak, zero,
                              f"depth outlines and colour edges do not correlate (peak {peak:.3f} < "
                              f"color_alignment_min_correlation {cfg.color_alignment_min_correlation:.2f})")
    ambiguity = _ambiguity(scores, iy, ix)
    if ambiguity > cfg.color_alignment_max_ambiguity:
        return ColorAlignment((float(ix - R), float(iy - R)), False, peak, zero,
                              f"ambiguous: another shift correlates nearly as well ({ambiguity:.2f} of the peak "
                              f"above the median > color_alignment_max_ambiguity {cfg.color_alignment_max_ambiguity:.2f})")
    if ix in (0, 2 * R) or iy in (0, 2 * R):
        return ColorAlignment((float(ix - R), float(iy - R)), False, peak, zero,
                              f"best shift at the search limit ({R} px): not measurable")
    du = ix - R + _subpixel(scores[iy, ix - 1], peak, scores[iy, ix + 1])
    dv = iy - R + _subpixel(scores[iy - 1, ix], peak, scores[iy + 1, ix])
    if max(abs(du), abs(dv)) < _MIN_APPLIED_PX:
        return ColorAlignment((du, dv), False, peak, zero, f"aligned within {_MIN_APPLIED_PX} px")
    return ColorAlignment((du, dv), True, peak, zero, f"colour moved by ({du:+.1f}, {dv:+.1f}) px onto depth")


def _shift_image(image: np.ndarray, du: float, dv: float) -> np.ndarray:
    """``out(u, v) = image(u + du, v + dv)`` (bilinear, edges replicated)."""
    import cv2

    M = np.float32([[1.0, 0.0, -du], [0.0, 1.0, -dv]])
    h, w = image.shape[:2]
    return cv2.warpAffine(np.ascontiguousarray(image), M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def align_frame(frame: RGBDFrame, cfg: RegistrationConfig) -> tuple[RGBDFrame, ColorAlignment]:
    """``frame`` with its colour moved onto its depth when that can be measured (a new frame; the
    input is not changed), and the alignment. ``cfg.align_color`` False: as is, not measured."""
    if not cfg.align_color:
        return frame, NOT_MEASURED
    alignment = estimate_color_shift(frame.color, frame.depth, cfg)
    if not alignment.applied:
        return frame, alignment
    du, dv = alignment.shift_px
    meta = dict(frame.meta) | {"color_alignment": alignment.to_dict()}
    return dataclasses.replace(frame, color=_shift_image(frame.color, du, dv), meta=meta), alignment


def align_cloud_colors(points: np.ndarray, colors: np.ndarray | None, cfg: RegistrationConfig
                       ) -> tuple[np.ndarray | None, ColorAlignment]:
    """The colours of a coloured cloud (camera optical frame, m; RGB in [0, 1]) moved onto its
    geometry, measured on its rendering from the origin
    (:func:`~mmpa_bt.registration.cloud_image.render_cloud`): each point takes the rendered colour
    at its own pixel plus the shift. Colourless clouds, clouds that render to no image and points
    outside it keep their colours."""
    if not cfg.align_color or colors is None:
        return colors, NOT_MEASURED
    # the whole angular extent (no percentile clipping): the rendering keeps every outline and, for a
    # cloud made from a frame, the frame's own scale
    K = virtual_intrinsics(np.asarray(points).reshape(-1, 3), percentile=0.0)
    view = render_cloud(points, colors, K) if K is not None else None
    if view is None:
        return colors, ColorAlignment((0.0, 0.0), False, 0.0, 0.0, "the cloud renders to no image")
    alignment = estimate_color_shift(view.color, view.depth, cfg)
    if not alignment.applied:
        return colors, alignment
    du, dv = alignment.shift_px
    K = view.intrinsics
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = pts[:, 0] / pts[:, 2] * K.fx + K.cx + du
        v = pts[:, 1] / pts[:, 2] * K.fy + K.cy + dv
    inside = np.isfinite(u) & np.isfinite(v) & (pts[:, 2] > 0) & (u >= 0) & (u <= K.width - 1) & (v >= 0) & (v <= K.height - 1)
    out = np.array(colors, dtype=np.float64, copy=True).reshape(-1, 3)
    if np.any(inside):
        out[inside] = np.clip(_bilinear(view.color.astype(np.float64) / 255.0, u[inside], v[inside]), 0.0, 1.0)
    return out, alignment


def _bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, C) samples of an (H, W, C) image at pixel positions ``u``, ``v`` inside it (bilinear)."""
    h, w = image.shape[:2]
    u0 = np.clip(np.floor(u).astype(np.int64), 0, w - 2)
    v0 = np.clip(np.floor(v).astype(np.int64), 0, h - 2)
    fu, fv = (u - u0)[:, None], (v - v0)[:, None]
    top = image[v0, u0] * (1 - fu) + image[v0, u0 + 1] * fu
    bottom = image[v0 + 1, u0] * (1 - fu) + image[v0 + 1, u0 + 1] * fu
    return top * (1 - fv) + bottom * fv


def aligned_input(x: Any, cfg: RegistrationConfig) -> tuple[Any, ColorAlignment]:
    """A registration input (RGBDFrame or Open3D cloud) with its colour aligned to its depth: a new
    frame or cloud when corrected, else ``x`` itself; and the alignment. Other inputs unchanged."""
    import open3d as o3d

    if isinstance(x, RGBDFrame):
        return align_frame(x, cfg)
    if isinstance(x, o3d.geometry.PointCloud) and x.has_colors() and len(x.colors) == len(x.points):
        points = np.asarray(x.points)
        colors, alignment = align_cloud_colors(points, np.asarray(x.colors), cfg)
        if not alignment.applied:
            return x, alignment
        out = o3d.geometry.PointCloud(x)
        out.colors = o3d.utility.Vector3dVector(colors)
        return out, alignment
    return x, NOT_MEASURED
