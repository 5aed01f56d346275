"""The ``reference`` registration of the benchmark: the paper's pipeline done the straightforward way.

Open3D's coloured-registration tutorial recipe, as the paper describes it: both clouds are
prepared anew on every call (voxel downsampling, normals, FPFH), a global FPFH + FGR
alignment at one voxel size, then coloured ICP (point-to-plane when a cloud has no colour) at
three scales, coarse to fine, with 50, 30 and 14 iterations, correspondence distance equal to
each scale's voxel (the tutorial's ``radius``). The finest voxel is given by the caller (the
benchmark passes the one ``ours`` uses), the coarser ones are 4x and 2x it.
Frames as :func:`mmpa_bt.registration.pipeline.register`: ``p_target = T_target_source @ p_source``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from mmpa_bt.rgbd import RGBDFrame, frame_to_cloud

__all__ = ["ReferenceResult", "register_reference", "ITERATIONS"]

ITERATIONS = (50, 30, 14)


@dataclass
class ReferenceResult:
    """``T_target_source`` (None when FGR found nothing), fitness at the finest scale, seconds."""

    T_target_source: np.ndarray | None
    fitness: float
    seconds: float
    failure: str | None = None


def _cloud(x: Any, max_depth_m: float) -> Any:
    import open3d as o3d

    if isinstance(x, RGBDFrame):
        return frame_to_cloud(x, max_depth_m=max_depth_m)
    if isinstance(x, o3d.geometry.PointCloud):
        return x
    raise ValueError(f"expected RGBDFrame or open3d.geometry.PointCloud, got {type(x).__name__}")


def register_reference(source: Any, target: Any, fine_voxel_m: float, global_voxel_m: float | None = None,
                       max_depth_m: float = 4.0, seed: int = 0) -> ReferenceResult:
    """Register like the tutorial: FGR at ``global_voxel_m`` (default 3 x fine), then coloured ICP
    at (4, 2, 1) x ``fine_voxel_m`` with 50/30/14 iterations."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    t0 = time.perf_counter()
    o3d.utility.random.seed(int(seed))
    src, tgt = _cloud(source, max_depth_m), _cloud(target, max_depth_m)
    colored = src.has_colors() and tgt.has_colors()
    gv = 3.0 * fine_voxel_m if global_voxel_m is None else global_voxel_m

    def prep(pc: Any, voxel: float) -> Any:
        down = pc.voxel_down_sample(voxel)
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        return down

    s_g, t_g = prep(src, gv), prep(tgt, gv)
    if len(s_g.points) < 10 or len(t_g.points) < 10:
        return ReferenceResult(None, 0.0, time.perf_counter() - t0, "too few points")
    feat = o3d.geometry.KDTreeSearchParamHybrid(radius=5 * gv, max_nn=100)
    f_s, f_t = reg.compute_fpfh_feature(s_g, feat), reg.compute_fpfh_feature(t_g, feat)
    option = reg.FastGlobalRegistrationOption(maximum_correspondence_distance=0.5 * gv)
    try:
        T = np.asarray(reg.registration_fgr_based_on_feature_matching(s_g, t_g, f_s, f_t, option).transformation)
    except RuntimeError as exc:
        return ReferenceResult(None, 0.0, time.perf_counter() - t0, f"FGR: {exc}")
    fitness = 0.0
    for factor, iterations in zip((4.0, 2.0, 1.0), ITERATIONS):
        radius = factor * fine_voxel_m
        s_d, t_d = prep(src, radius), prep(tgt, radius)
        criteria = reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=iterations)
        try:
            if colored:
                res = reg.registration_colored_icp(s_d, t_d, radius, T, reg.TransformationEstimationForColoredICP(),
                                                   criteria)
            else:
                res = reg.registration_icp(s_d, t_d, radius, T, reg.TransformationEstimationPointToPlane(), criteria)
        except RuntimeError as exc:
            return ReferenceResult(T, 0.0, time.perf_counter() - t0, f"ICP: {exc}")
        T = np.asarray(res.transformation)
        fitness = float(res.fitness)
    return ReferenceResult(T, fitness, time.perf_counter() - t0)
