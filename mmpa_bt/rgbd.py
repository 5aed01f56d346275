"""RGB-D frames and the one shared function that turns them into coloured clouds.

Frames: the cloud is in the camera's optical frame (x right, y down, z forward), metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # open3d is heavy: imported only where a cloud is made
    import open3d as o3d


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the colour image (pixels); depth is registered to colour."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def to_dict(self) -> dict[str, float | int]:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "width": self.width, "height": self.height}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Intrinsics:
        return cls(fx=float(d["fx"]), fy=float(d["fy"]), cx=float(d["cx"]), cy=float(d["cy"]),
                   width=int(d["width"]), height=int(d["height"]))


@dataclass
class RGBDFrame:
    """One capture: colour uint8 HxWx3 (RGB), depth float32 HxW metres (0 = no reading)."""

    color: np.ndarray
    depth: np.ndarray
    intrinsics: Intrinsics
    stamp: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field when the frame is malformed."""
        H, W = self.intrinsics.height, self.intrinsics.width
        if self.color.dtype != np.uint8 or self.color.shape != (H, W, 3):
            raise ValueError(f"color: expected uint8 {H}x{W}x3, got {self.color.dtype} {self.color.shape}")
        if self.depth.dtype != np.float32 or self.depth.shape != (H, W):
            raise ValueError(f"depth: expected float32 {H}x{W}, got {self.depth.dtype} {self.depth.shape}")

    def valid_count(self) -> int:
        """Number of pixels with a finite, positive depth reading."""
        d = self.depth
        return int(np.count_nonzero(np.isfinite(d) & (d > 0)))


def frame_points(frame: RGBDFrame, stride: int = 1, max_depth_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Back-project valid pixels: (N, 3) points in the camera frame (m), (N, 3) colours in [0, 1]."""
    frame.validate()
    K = frame.intrinsics
    depth = frame.depth[::stride, ::stride]
    color = frame.color[::stride, ::stride]
    v, u = np.mgrid[0:K.height:stride, 0:K.width:stride]
    valid = np.isfinite(depth) & (depth > 0)
    if max_depth_m is not None:
        valid &= depth <= max_depth_m
    z = depth[valid].astype(np.float64)
    x = (u[valid] - K.cx) * z / K.fx
    y = (v[valid] - K.cy) * z / K.fy
    pts = np.stack([x, y, z], axis=1)
    cols = color[valid].astype(np.float64) / 255.0
    return pts, cols


def frame_to_cloud(frame: RGBDFrame, stride: int = 1, max_depth_m: float | None = None) -> o3d.geometry.PointCloud:
    """The coloured Open3D cloud of a frame, in the camera optical frame (metres)."""
    import open3d as o3d

    pts, cols = frame_points(frame, stride=stride, max_depth_m=max_depth_m)
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(pts)
    cloud.colors = o3d.utility.Vector3dVector(cols)
    return cloud
