"""The source seen from the taught camera: a check of an estimate in the target's own image.

Two estimates that disagree (FGR + ICP beside the image stage) both fit the clouds: ICP makes
each one a local optimum of the point distances, so cloud-space overlap cannot tell them apart
(on fr3/teddy at 5-10 deg the wrong one overlaps *more*). Projected into the target camera,
the wrong one betrays itself: its points land in front of or behind the surface the target
saw, and their intensities no longer line up with the target's image at pixel scale.

:class:`ReprojectionView` is the target as the camera saw it (depth in metres and grey
intensity in [0, 1], downsampled to at most ``max_width`` pixels wide, with its intrinsics):
from the reference RGB-D frame, or from the coloured cloud rendered from its origin
(:func:`~mmpa_bt.registration.cloud_image.render_cloud`), so that a frame and a cloud of the
same capture are judged alike. :func:`reprojection_score` projects source points (source camera
frame, m) through ``T_target_source`` into it: ``agreement`` is the fraction of projected points
whose depth matches the target's within the overlap distance, ``correlation`` the Pearson
correlation of source and target intensities over those points. :func:`arbitrate` picks one of
two estimates when the data clearly prefer it, else none.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from mmpa_bt.registration.config import RegistrationConfig
from mmpa_bt.rgbd import Intrinsics, RGBDFrame

__all__ = ["ReprojectionView", "ReprojectionScore", "view_of_frame", "reprojection_score", "arbitrate"]

_MIN_AGREEING = 50          # fewer agreeing points than this: no correlation (0)


@dataclass(frozen=True)
class ReprojectionView:
    """The target camera's depth (H x W, m, 0 = none) and grey intensity (H x W, [0, 1]) with
    the intrinsics of that (downsampled) image."""

    depth: np.ndarray
    intensity: np.ndarray
    intrinsics: Intrinsics

    def to_arrays(self) -> dict[str, np.ndarray]:
        K = self.intrinsics
        return {"depth": self.depth.astype(np.float32), "intensity": self.intensity.astype(np.float32),
                "intrinsics": np.array([K.fx, K.fy, K.cx, K.cy, K.width, K.height], dtype=np.float64)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> ReprojectionView:
        fx, fy, cx, cy, w, h = (float(v) for v in np.asarray(arrays["intrinsics"], dtype=np.float64))
        depth = np.asarray(arrays["depth"], dtype=np.float32)
        intensity = np.asarray(arrays["intensity"], dtype=np.float32)
        if depth.shape != (int(h), int(w)) or intensity.shape != depth.shape:
            raise ValueError(f"reprojection view: depth {depth.shape} / intensity {intensity.shape} "
                             f"do not match the intrinsics' {int(w)} x {int(h)}")
        return cls(depth, intensity, Intrinsics(fx, fy, cx, cy, int(w), int(h)))


def view_of_frame(frame: RGBDFrame, max_width: int) -> ReprojectionView:
    """The view of an RGB-D frame, downsampled by the smallest integer step that makes it at most
    ``max_width`` pixels wide (every step-th pixel: depth is not averaged across edges)."""
    K = frame.intrinsics
    step = max(1, -(-int(K.width) // int(max_width)))
    depth = np.asarray(frame.depth, dtype=np.float32)[::step, ::step]
    color = np.asarray(frame.color)[::step, ::step].astype(np.float32)
    if np.issubdtype(np.asarray(frame.color).dtype, np.integer):
        color /= 255.0
    h, w = depth.shape
    K_view = Intrinsics(K.fx / step, K.fy / step, K.cx / step, K.cy / step, w, h)
    return ReprojectionView(np.nan_to_num(depth, nan=0.0), color.mean(axis=2), K_view)


class ReprojectionScore(NamedTuple):
    """``agreement``: fraction of the source points projected onto target depth whose depth
    matches within the overlap distance; ``correlation``: Pearson correlation of source and target
    intensities over the agreeing points (0 with fewer than 50); ``points``: how many projected."""

    agreement: float
    correlation: float
    points: int


def reprojection_score(points: np.ndarray, intensity: np.ndarray, T_target_source: np.ndarray,
                       view: ReprojectionView, cfg: RegistrationConfig, voxel_m: float) -> ReprojectionScore:
    """Score ``T_target_source`` by the source ``points`` (N x 3, source camera frame, m) and their
    ``intensity`` (N, [0, 1]) seen in the target ``view``; depths agree within
    ``cfg.overlap_distance(voxel_m, z)``."""
    K = view.intrinsics
    Q = np.asarray(points, dtype=float) @ T_target_source[:3, :3].T + T_target_source[:3, 3]
    z = Q[:, 2]
    front = z > 1e-3
    zs = np.where(front, z, 1.0)
    u = np.rint(K.fx * Q[:, 0] / zs + K.cx)
    v = np.rint(K.fy * Q[:, 1] / zs + K.cy)
    inside = front & (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
    ui, vi = u[inside].astype(np.int64), v[inside].astype(np.int64)
    z_target = view.depth[vi, ui].astype(float)
    seen = z_target > 0
    if not seen.any():
        return ReprojectionScore(0.0, 0.0, 0)
    z_src, z_target = z[inside][seen], z_target[seen]
    agree = np.abs(z_src - z_target) <= cfg.overlap_distance(voxel_m, z_target)
    corr = 0.0
    if np.count_nonzero(agree) >= _MIN_AGREEING:
        a = view.intensity[vi[seen][agree], ui[seen][agree]].astype(float)
        b = np.asarray(intensity, dtype=float)[inside][seen][agree]
        if a.std() > 1e-6 and b.std() > 1e-6:
            corr = float(np.corrcoef(a, b)[0, 1])
    return ReprojectionScore(float(agree.mean()), corr, int(len(z_src)))


def arbitrate(first: ReprojectionScore, second: ReprojectionScore, cfg: RegistrationConfig) -> int | None:
    """0 when the data clearly prefer the first estimate, 1 the second, None when neither: the
    winner's intensity correlation is higher by at least ``arbitration_min_correlation_gain`` and
    its depth agreement lower by at most ``arbitration_max_agreement_loss``."""
    for i, (w, lo) in enumerate(((first, second), (second, first))):
        if (w.correlation - lo.correlation >= cfg.arbitration_min_correlation_gain
                and w.agreement >= lo.agreement - cfg.arbitration_max_agreement_loss
                and w.points >= _MIN_AGREEING):
            return i
    return None
