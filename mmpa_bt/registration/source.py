"""The two inputs of one registration made ready: the target as a prepared reference, the source
cheaply (stages ``prepare`` and ``preprocess`` of :func:`~mmpa_bt.registration.pipeline.register`).

The source (the current capture, camera k) is sampled with a pixel stride derived from the
voxel and its depth, cleaned (finite, ``0 < z <= max_depth_m``) and put on one voxel grid per
level of the reference, each capped to ``level_max_points`` with one seeded generator drawn
level after level. Frames: each input in its own camera optical frame, metres. Bad data raise
:class:`~mmpa_bt.registration.result.StageFailed`; a wrong input type ``ValueError``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mmpa_bt.registration.config import RegistrationConfig
from mmpa_bt.registration.prepare import (
    CleanCloud,
    Level,
    PreparedReference,
    as_points,
    clean_cloud,
    config_fingerprint,
    intensity_of,
    level_from_points,
    prepare_reference,
)
from mmpa_bt.registration.result import StageFailed
from mmpa_bt.rgbd import RGBDFrame

__all__ = ["Source", "sample_cloud", "check_init", "check_inputs", "check_frames", "target_reference", "source_stride",
           "preprocess_source", "check_enough_points"]


@dataclass
class Source:
    """The source ready for registration: the ``cloud`` after cleaning (for FPFH), ``levels``
    (one per reference level, coarse to fine, capped), and whether colour is used (both sides
    coloured and ``cfg.colored``)."""

    cloud: CleanCloud
    levels: list[Level]
    colored: bool

    @property
    def fine(self) -> Level:
        return self.levels[-1]


def check_init(T: Any) -> np.ndarray | None:
    """The initial guess as a finite 4x4 float array (or None); ``ValueError`` otherwise."""
    if T is None:
        return None
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"init_T_target_source: expected a finite 4x4 array, got shape {T.shape}")
    return T


def check_inputs(source: Any, target: Any, cfg: RegistrationConfig) -> None:
    """Programmer errors as ``ValueError``: a reference prepared with another configuration, or
    an input that is neither an RGBDFrame nor an Open3D cloud (nor, for the target, prepared)."""
    if isinstance(target, PreparedReference) and target.fingerprint != config_fingerprint(cfg):
        raise ValueError("target: PreparedReference was prepared with another RegistrationConfig "
                         f"({target.fingerprint} != {config_fingerprint(cfg)})")
    for name, x in (("source", source), ("target", target)):
        if not isinstance(x, (RGBDFrame, PreparedReference)):
            as_points(x, name, cfg)     # raises ValueError for a wrong type


def check_frames(source: Any, target: Any) -> None:
    """``StageFailed`` when an RGBDFrame input is malformed."""
    for name, x in (("source", source), ("target", target)):
        if isinstance(x, RGBDFrame):
            try:
                x.validate()
            except ValueError as exc:
                raise StageFailed(f"{name} frame is malformed: {exc}") from None


def _cleaned(x: Any, name: str, cfg: RegistrationConfig, stride: int = 1) -> CleanCloud:
    """The usable points of an input; ``StageFailed`` when it has none."""
    pts, cols = as_points(x, name, cfg, stride=stride)
    n_raw = len(pts)
    cloud = clean_cloud(pts, cols, cfg.max_depth_m)
    if n_raw == 0:
        why = " (frame has no depth reading)" if isinstance(x, RGBDFrame) else ""
        raise StageFailed(f"{name} cloud is empty{why}")
    if len(cloud) == 0:
        raise StageFailed(f"{name} cloud has no finite points with 0 < z <= {cfg.max_depth_m} m "
                          f"({n_raw} points before cleaning)")
    return cloud


def target_reference(target: Any, cfg: RegistrationConfig) -> PreparedReference:
    """``target`` itself when prepared, else prepared now (its ``seconds`` then 0: the cost
    is the ``prepare`` stage's); ``StageFailed`` when it has too few usable points."""
    if isinstance(target, PreparedReference):
        return target
    _cleaned(target, "target", cfg)
    try:
        ref = prepare_reference(target, cfg)
    except ValueError as exc:
        raise StageFailed(f"target cloud has too few points: {exc}") from None
    ref.seconds = 0.0
    return ref


def source_stride(frame: RGBDFrame, voxel_m: float, cfg: RegistrationConfig) -> int:
    """Pixel stride so that neighbouring samples are about 3/4 voxel apart at the median depth."""
    if cfg.frame_stride is not None:
        return cfg.frame_stride
    d = frame.depth[::8, ::8]
    d = d[np.isfinite(d) & (d > 0) & (d <= cfg.max_depth_m)]
    if d.size == 0:
        return 1
    footprint = float(np.median(d)) / float(frame.intrinsics.fx)
    return int(max(1, min(8, np.floor(0.75 * voxel_m / footprint))))


def preprocess_source(source: Any, ref: PreparedReference, cfg: RegistrationConfig) -> Source:
    """The source on the reference's voxel levels (caps drawn from one generator seeded by
    ``cfg.seed``, coarse level first); ``StageFailed`` when it has no usable point."""
    stride = source_stride(source, ref.voxel_m, cfg) if isinstance(source, RGBDFrame) else 1
    cloud = _cleaned(source, "source", cfg, stride=stride)
    colored = cfg.colored and ref.colored and cloud.colors is not None
    src_colors = cloud.colors if colored else None
    rng = np.random.default_rng(cfg.seed)
    levels: list[Level] = []
    for lv_t, cap in zip(ref.levels, cfg.level_max_points):
        levels.append(level_from_points(cloud.points, src_colors, lv_t.voxel_m, cfg, normals=False,
                                        gradients=False, max_points=cap, rng=rng))
    return Source(cloud=cloud, levels=levels, colored=colored)


def check_enough_points(src: Source, ref: PreparedReference, cfg: RegistrationConfig) -> None:
    """``StageFailed`` when the finest level of the source or of the reference has fewer than
    ``cfg.min_points`` points."""
    n_src = len(src.fine)
    if n_src < cfg.min_points:
        raise StageFailed(f"source cloud has too few points after preprocessing: {n_src} < min_points "
                          f"{cfg.min_points} at voxel {ref.fine.voxel_m * 1000:.1f} mm")
    if len(ref.fine) < cfg.min_points:
        raise StageFailed(f"target cloud has too few points after preprocessing: {len(ref.fine)} < "
                          f"min_points {cfg.min_points}")


def sample_cloud(src: Source, cfg: RegistrationConfig) -> tuple[np.ndarray, np.ndarray]:
    """Up to ``cfg.reprojection_max_points`` of the source's cleaned points (camera frame, m; a
    sample seeded by ``cfg.seed``) and their grey intensity in [0, 1]; ``ValueError`` when the
    source has no colours."""
    cloud = src.cloud
    if cloud.colors is None:
        raise ValueError("sample_cloud: the source has no colours")
    n = len(cloud)
    idx = np.arange(n)
    if n > cfg.reprojection_max_points:
        idx = np.sort(np.random.default_rng(cfg.seed).choice(n, cfg.reprojection_max_points, replace=False))
    return cloud.points[idx], intensity_of(cloud.colors[idx])
