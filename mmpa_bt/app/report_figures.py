"""The pictures of ``report.html``: cloud overlays in the taught view, the convergence plot, the tool paths.

Overlay (frames of ``mmpa_bt.app.run_images``): the capture's points (camera k's optical frame,
metres) are mapped into the taught camera 0 by ``T_target_source`` (``p_cam_0 = T @ p_cam_k``;
the identity is IPE's initial guess, "before registration") and projected with the taught
intrinsics scaled to :data:`VIEW_WIDTH` pixels. The picture is the taught image dimmed to
:data:`DIM` (``(taught * DIM).astype(uint8)``) where no capture point lands, and the half-and-half
blend of the taught colour and the capture point's own colour where one does (the nearest point
wins): aligned clouds give a crisp picture, misaligned ones a double image. The *overlap* is where
the overlay differs from the dimmed taught image; inside it ``|overlay - taught|`` is half the
colour difference between the capture's point and the taught image, so it measures the
misalignment: a good registration lays every capture point onto the same scene point's colour.
Overlays and the taught view are PNG (lossless, so that this can be measured on the page).
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np

from mmpa_bt.app.run_images import project
from mmpa_bt.rgbd import Intrinsics, RGBDFrame, frame_points

__all__ = ["DIM", "VIEW_WIDTH", "scaled_intrinsics", "taught_small", "overlay", "png", "jpeg",
           "convergence_png", "tool_paths_png", "overlap_colour_difference"]

#: width (pixels) of the taught view, the captures and the overlays in the report
VIEW_WIDTH = 320
#: the taught image's brightness under the overlay
DIM = 0.35
#: at most this many capture points are projected (a stride over the depth image)
MAX_POINTS = 400_000


def scaled_intrinsics(K: Intrinsics, width: int) -> Intrinsics:
    """``K`` for the image resized to ``width`` pixels (pixel centres kept: ``c' = (c + 0.5) s - 0.5``)."""
    s = min(1.0, width / K.width)
    w, h = max(1, round(K.width * s)), max(1, round(K.height * s))
    sx, sy = w / K.width, h / K.height
    return Intrinsics(fx=K.fx * sx, fy=K.fy * sy, cx=(K.cx + 0.5) * sx - 0.5, cy=(K.cy + 0.5) * sy - 0.5,
                      width=w, height=h)


def _resize(image_rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    import cv2

    if image_rgb.shape[1] == width and image_rgb.shape[0] == height:
        return np.ascontiguousarray(image_rgb, dtype=np.uint8)
    return cv2.resize(np.ascontiguousarray(image_rgb, dtype=np.uint8), (width, height), interpolation=cv2.INTER_AREA)


def taught_small(taught_rgb: np.ndarray, K_taught: Intrinsics) -> tuple[np.ndarray, Intrinsics]:
    """The taught image at :data:`VIEW_WIDTH` and its intrinsics."""
    K = scaled_intrinsics(K_taught, VIEW_WIDTH)
    return _resize(taught_rgb, K.width, K.height), K


def overlay(taught: np.ndarray, K: Intrinsics, capture: RGBDFrame, T_target_source: np.ndarray) -> tuple[np.ndarray, int]:
    """The capture's points mapped by ``T_target_source``, blended into the taught image ``taught``
    (already at the intrinsics ``K``) which is dimmed elsewhere; returns (image, pixels drawn)."""
    stride = max(1, int(np.ceil(np.sqrt(capture.depth.size / MAX_POINTS))))
    pts, cols = frame_points(capture, stride=stride)
    out = (np.asarray(taught, dtype=np.float32) * DIM).astype(np.uint8)
    if len(pts) == 0:
        return out, 0
    T = np.asarray(T_target_source, dtype=float)
    p0 = pts @ T[:3, :3].T + T[:3, 3]
    uv, inside = project(p0, K)
    order = np.argsort(-p0[inside, 2], kind="stable")        # far first: the nearest point is written last
    colours = (np.asarray(cols)[inside][order] * 255.0).round().clip(0, 255).astype(np.uint8)
    uv = uv[order]
    capture_colour = np.zeros_like(out)
    capture_colour[uv[:, 1], uv[:, 0]] = colours
    drawn = np.zeros(out.shape[:2], dtype=bool)
    drawn[uv[:, 1], uv[:, 0]] = True
    blend = (np.asarray(taught, dtype=np.uint16) + capture_colour + 1) // 2
    out[drawn] = blend[drawn].astype(np.uint8)
    return out, int(drawn.sum())


def overlap_colour_difference(overlay_rgb: np.ndarray, taught: np.ndarray) -> tuple[float, int]:
    """Median over the overlap (pixels where the overlay is not the dimmed taught image) of the mean
    absolute colour difference (0..255) between overlay and taught image (half the capture's own
    difference, see the module docstring); (nan, 0) without overlap."""
    o = np.asarray(overlay_rgb, dtype=np.int16)
    t = np.asarray(taught, dtype=np.int16)
    dim = (np.asarray(taught, dtype=np.float32) * DIM).astype(np.uint8).astype(np.int16)
    mask = np.any(o != dim, axis=2)
    if not mask.any():
        return float("nan"), 0
    return float(np.median(np.abs(o - t).mean(axis=2)[mask])), int(mask.sum())


def png(image_rgb: np.ndarray) -> bytes:
    import cv2

    ok, data = cv2.imencode(".png", np.ascontiguousarray(np.asarray(image_rgb, dtype=np.uint8)[:, :, ::-1]))
    if not ok:
        raise ValueError("PNG encoding failed")
    return data.tobytes()


def jpeg(image_rgb: np.ndarray, width: int = VIEW_WIDTH, quality: int = 85) -> bytes:
    import cv2

    h, w = image_rgb.shape[:2]
    small = _resize(image_rgb, min(w, width), max(1, round(h * min(w, width) / w)))
    ok, data = cv2.imencode(".jpg", np.ascontiguousarray(small[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return data.tobytes()


def _figure(width_in: float, height_in: float) -> tuple[Any, Any]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, plt.subplots(1, 1, figsize=(width_in, height_in))


def _save(plt: Any, fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=96)
    plt.close(fig)
    return buf.getvalue()


def convergence_png(report: dict[str, Any]) -> bytes | None:
    """Camera offset |dT_C| per IPE iteration (mm and deg, log scale) against alpha; None without iterations."""
    its = (report.get("ipe") or {}).get("iterations") or []
    if not its:
        return None
    plt, (fig, ax) = _figure(7.5, 3.6)
    k = [it["k"] for it in its]
    ax.semilogy(k, [max(it["translation_m"] * 1000, 1e-3) for it in its], "o-", color="C0", label="translation (mm)")
    ax.semilogy(k, [max(it["rotation_deg"], 1e-4) for it in its], "s-", color="C1", label="rotation (deg)")
    alpha = next((it["alpha"] for it in reversed(its) if it.get("alpha")), None)
    if alpha:
        ax.axhline(alpha["translation_m"] * 1000, color="C0", ls=":", label=f"alpha {alpha['translation_m'] * 1000:g} mm")
        ax.axhline(alpha["rotation_deg"], color="C1", ls=":", label=f"alpha {alpha['rotation_deg']:g} deg")
    for view in (report.get("ipe") or {}).get("search") or []:
        ax.axvspan(view["k"] - 0.4, view["k"] + 0.4, color="0.88", zorder=0)
    ax.set_xticks(sorted(set(k) | {v["k"] for v in (report.get("ipe") or {}).get("search") or []}))
    ax.set_xlabel("IPE iteration k")
    ax.set_ylabel("camera offset dT_C")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(plt, fig)


def tool_paths_png(taught_T_map_tcp: np.ndarray, executed_T_map_tcp: np.ndarray) -> bytes:
    """Taught and executed TCP positions in the map frame (mm): top view (x, y) and side view (y, z)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    taught = np.asarray(taught_T_map_tcp)[:, :3, 3] * 1000
    executed = np.asarray(executed_T_map_tcp)[:, :3, 3] * 1000
    for ax, (i, j, name) in zip(axes, ((0, 1, "top view (x, y)"), (1, 2, "side view (y, z)"))):
        ax.plot(taught[:, i], taught[:, j], "-", lw=3, alpha=0.5, label="taught")
        ax.plot(executed[:, i], executed[:, j], "--", lw=1.2, label="executed")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"tool path in the map, {name}, mm", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    return _save(plt, fig)
