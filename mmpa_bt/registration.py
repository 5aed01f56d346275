"""Coloured point-cloud global registration (paper, Methodology, IPE part II).

``register(source, target)`` estimates ``T_target_source``: the rigid transform that
brings points of the *source* cloud (the current capture, camera k) into the frame of
the *target* cloud (the taught reference, camera 0): ``p_target = T_target_source @ p_source``.
Both clouds are expected in their own camera optical frame (x right, y down, z forward,
metres), which is what :func:`mmpa_bt.rgbd.frame_to_cloud` produces: depth cropping uses
``z`` and normals are oriented toward the origin (the camera centre).

Pipeline (each stage timed in ``RegistrationResult.stages``):

1. ``preprocess``: drop non-finite points, crop to ``0 < z <= max_depth_m``, voxel
   downsample once per scale, estimate normals (oriented toward the camera).
2. ``features``: FPFH features on the clouds downsampled at ``global_voxel_m``.
3. ``global``: coarse alignment by Fast Global Registration (FGR) on FPFH matches.
   When ``init_T_target_source`` is given and already fits well at the coarsest ICP
   scale, ``features`` and ``global`` are skipped (their stage time is 0.0). When
   both an init and an FGR result exist, the one that fits better is kept.
4. ``icp``: multi-scale coloured ICP (Park et al. 2017), coarse to fine, from the
   coarse result; point-to-plane ICP when ``colored`` is off or a cloud has no colour.

Outcomes are result objects, not exceptions: a result with ``converged=False`` carries
a human-readable ``failure``. ``T_target_source`` is ``None`` when no estimate exists
(empty input, too few points, global stage failed); it is never silently replaced by
the identity. A low final fitness keeps the estimate (for diagnosis) but
``converged=False``. ``ValueError`` is raised only for programmer errors (wrong input
type, malformed init).

Open3D is imported lazily so that importing this module stays cheap.
"""

from __future__ import annotations

import re
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from mmpa_bt.rgbd import RGBDFrame, frame_to_cloud

if TYPE_CHECKING:
    import open3d as o3d

__all__ = ["ICPScale", "RegistrationConfig", "RegistrationResult", "register"]

STAGES = ("preprocess", "features", "global", "icp")


def _o3d() -> Any:
    import open3d as o3d

    return o3d


class ICPScale(BaseModel):
    """One level of the multi-scale ICP: voxel size (m) and iteration budget."""

    model_config = ConfigDict(extra="forbid")

    voxel_m: float = Field(gt=0)
    max_iterations: int = Field(gt=0)


class RegistrationConfig(BaseModel):
    """Parameters of :func:`register`. Lengths in metres; ``*_factor`` are multiples of a voxel.

    Defaults suit the demo wrist camera looking at a workbench from 0.5-1.2 m. For
    room-scale data (median depth of metres) either pass larger voxels or set
    ``scale_to_median_depth``: every length (voxels) is then multiplied by
    ``max(1, median_depth / reference_depth_m)``, the median depth being that of the
    cropped target cloud.
    """

    model_config = ConfigDict(extra="forbid")

    # preprocessing
    max_depth_m: float = Field(3.0, gt=0, description="points with z beyond this are dropped")
    frame_stride: int = Field(1, ge=1, description="pixel stride when an RGBDFrame is converted")
    min_points: int = Field(200, ge=3, description="fewer points after downsampling -> failed")
    normal_radius_factor: float = Field(2.0, gt=0)
    normal_max_nn: int = Field(30, gt=0)
    scale_to_median_depth: bool = False
    reference_depth_m: float = Field(0.8, gt=0)
    # global stage (FPFH + FGR)
    global_voxel_m: float = Field(0.015, gt=0)
    fpfh_radius_factor: float = Field(5.0, gt=0)
    fpfh_max_nn: int = Field(100, gt=0)
    fgr_distance_factor: float = Field(0.5, gt=0, description="FGR max correspondence distance / global voxel")
    fgr_iterations: int = Field(64, gt=0)
    fgr_tuple_scale: float = Field(0.95, gt=0, le=1)
    fgr_max_tuples: int = Field(1000, gt=0)
    init_accept_fitness: float = Field(
        0.6, ge=0, le=1,
        description="an init fitting at least this well at the coarsest ICP scale skips the global stage",
    )
    # local stage (multi-scale ICP)
    icp_scales: list[ICPScale] = Field(
        default_factory=lambda: [
            ICPScale(voxel_m=0.02, max_iterations=50),
            ICPScale(voxel_m=0.01, max_iterations=30),
            ICPScale(voxel_m=0.005, max_iterations=20),
        ],
        min_length=1,
        description="coarse to fine",
    )
    icp_distance_factor: float = Field(1.5, gt=0, description="ICP max correspondence distance / scale voxel")
    lambda_geometric: float = Field(0.968, ge=0, le=1, description="coloured ICP weight of the geometric term")
    relative_fitness: float = Field(1e-6, gt=0)
    relative_rmse: float = Field(1e-6, gt=0)
    colored: bool = Field(True, description="False -> point-to-plane ICP (also used when a cloud has no colour)")
    # verdict
    min_fitness: float = Field(
        0.3, ge=0, le=1,
        description="overlap below this -> converged False; overlap is the larger of the source-side "
                    "fitness and the target coverage, so a wide view that contains the taught scene passes")
    min_color_coverage: float = Field(
        0.2, ge=0, le=1,
        description="coloured clouds: fraction of target points with a source point within the finest "
                    "correspondence distance AND a colour within color_tolerance; below -> converged False "
                    "(a plane of another colour, e.g. the floor, slid onto the scene)")
    color_tolerance: float = Field(0.15, gt=0, description="RGB distance (colours in [0, 1]) of a colour match")
    compute_information: bool = True
    seed: int = 0

    @model_validator(mode="after")
    def _check_scales(self) -> "RegistrationConfig":
        voxels = [s.voxel_m for s in self.icp_scales]
        if any(b > a for a, b in zip(voxels, voxels[1:])):
            raise ValueError(f"icp_scales must go coarse to fine (non-increasing voxel_m), got {voxels}")
        return self

    def scaled(self, factor: float) -> "RegistrationConfig":
        """A copy with every voxel size multiplied by ``factor`` (> 0)."""
        if not factor > 0:
            raise ValueError(f"scale factor must be > 0, got {factor}")
        return self.model_copy(update={
            "global_voxel_m": self.global_voxel_m * factor,
            "icp_scales": [ICPScale(voxel_m=s.voxel_m * factor, max_iterations=s.max_iterations)
                           for s in self.icp_scales],
        })


@dataclass
class RegistrationResult:
    """Outcome of :func:`register`.

    ``T_target_source`` (4x4) maps source points into the target frame, or is ``None``
    when there is no estimate. ``fitness`` is the fraction of (finest-scale) source
    points with a target point within the finest ICP correspondence distance;
    ``inlier_rmse`` (m) their RMS distance. ``failure`` says why ``converged`` is
    False. ``seconds`` is the total wall time, ``stages`` the seconds per stage.
    ``information`` is the 6x6 information matrix at the finest scale (or None).
    ``used_global`` says whether FGR produced the coarse estimate that ICP started from.
    ``target_coverage`` is the fraction of finest-scale target points with a source point
    within the finest correspondence distance; ``color_coverage`` the fraction that also
    agree in colour (None for colourless registration).
    """

    T_target_source: np.ndarray | None
    fitness: float
    inlier_rmse: float
    converged: bool
    failure: str | None
    seconds: float
    stages: dict[str, float] = field(default_factory=lambda: {s: 0.0 for s in STAGES})
    information: np.ndarray | None = None
    used_global: bool = False
    colored: bool = False
    target_coverage: float = 0.0
    color_coverage: float | None = None


# --------------------------------------------------------------------------- inputs


def _as_cloud(x: Any, name: str, cfg: RegistrationConfig) -> "o3d.geometry.PointCloud":
    """An RGBDFrame or an Open3D cloud -> Open3D cloud (camera frame). Wrong type -> ValueError."""
    o3d = _o3d()
    if isinstance(x, RGBDFrame):
        return frame_to_cloud(x, stride=cfg.frame_stride, max_depth_m=cfg.max_depth_m)
    if isinstance(x, o3d.geometry.PointCloud):
        return x
    raise ValueError(f"{name}: expected RGBDFrame or open3d.geometry.PointCloud, got {type(x).__name__}")


def _clean(cloud: "o3d.geometry.PointCloud", max_depth_m: float) -> "o3d.geometry.PointCloud":
    """Finite points with 0 < z <= max_depth_m (colours kept when present and consistent)."""
    o3d = _o3d()
    pts = np.asarray(cloud.points).reshape(-1, 3)
    with np.errstate(invalid="ignore"):
        keep = np.all(np.isfinite(pts), axis=1) & (pts[:, 2] > 0) & (pts[:, 2] <= max_depth_m)
    out = o3d.geometry.PointCloud()
    out.points = o3d.utility.Vector3dVector(pts[keep])
    if cloud.has_colors() and len(cloud.colors) == len(pts):
        cols = np.asarray(cloud.colors)[keep]
        out.colors = o3d.utility.Vector3dVector(np.clip(np.nan_to_num(cols), 0.0, 1.0))
    return out


def _downsample(cloud: "o3d.geometry.PointCloud", voxel_m: float, cfg: RegistrationConfig) -> "o3d.geometry.PointCloud":
    """Voxel-downsampled copy with normals oriented toward the camera centre."""
    o3d = _o3d()
    down = cloud.voxel_down_sample(voxel_m)
    if len(down.points) >= 3:
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(
            radius=cfg.normal_radius_factor * voxel_m, max_nn=cfg.normal_max_nn))
        down.orient_normals_towards_camera_location(np.zeros(3))
    return down


def _check_init(T: Any) -> np.ndarray | None:
    if T is None:
        return None
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"init_T_target_source: expected a finite 4x4 array, got shape {T.shape}")
    return T


# --------------------------------------------------------------------------- stages


def _open3d_message(exc: BaseException) -> str:
    """An Open3D exception's text without terminal colour codes."""
    return re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip()


def _fpfh(cloud: "o3d.geometry.PointCloud", voxel_m: float, cfg: RegistrationConfig) -> Any:
    reg = _o3d().pipelines.registration
    return reg.compute_fpfh_feature(cloud, _o3d().geometry.KDTreeSearchParamHybrid(
        radius=cfg.fpfh_radius_factor * voxel_m, max_nn=cfg.fpfh_max_nn))


def _fgr(src: Any, tgt: Any, f_src: Any, f_tgt: Any, voxel_m: float, cfg: RegistrationConfig) -> np.ndarray | None:
    """FGR on FPFH matches; None when Open3D fails or returns a non-rigid/non-finite result."""
    reg = _o3d().pipelines.registration
    option = reg.FastGlobalRegistrationOption(
        use_absolute_scale=True,
        decrease_mu=True,
        maximum_correspondence_distance=cfg.fgr_distance_factor * voxel_m,
        iteration_number=cfg.fgr_iterations,
        tuple_scale=cfg.fgr_tuple_scale,
        maximum_tuple_count=cfg.fgr_max_tuples,
    )
    try:
        res = reg.registration_fgr_based_on_feature_matching(src, tgt, f_src, f_tgt, option)
    except RuntimeError:
        return None
    T = np.asarray(res.transformation, dtype=float)
    if not np.all(np.isfinite(T)) or abs(np.linalg.det(T[:3, :3]) - 1.0) > 1e-3:
        return None
    return T


def _evaluate(src: Any, tgt: Any, distance_m: float, T: np.ndarray) -> tuple[float, float]:
    r = _o3d().pipelines.registration.evaluate_registration(src, tgt, distance_m, T)
    return float(r.fitness), float(r.inlier_rmse)


def _icp_level(src: Any, tgt: Any, distance_m: float, T_init: np.ndarray, iterations: int,
               colored: bool, cfg: RegistrationConfig) -> np.ndarray:
    """One ICP level; raises RuntimeError from Open3D, returns the refined 4x4."""
    reg = _o3d().pipelines.registration
    criteria = reg.ICPConvergenceCriteria(relative_fitness=cfg.relative_fitness,
                                          relative_rmse=cfg.relative_rmse, max_iteration=iterations)
    if colored:
        res = reg.registration_colored_icp(
            src, tgt, distance_m, T_init,
            reg.TransformationEstimationForColoredICP(lambda_geometric=cfg.lambda_geometric), criteria)
    else:
        res = reg.registration_icp(src, tgt, distance_m, T_init,
                                   reg.TransformationEstimationPointToPlane(), criteria)
    return np.asarray(res.transformation, dtype=float)


# --------------------------------------------------------------------------- entry point


def register(source: Any, target: Any, init_T_target_source: np.ndarray | None = None,
             config: RegistrationConfig | None = None) -> RegistrationResult:
    """Estimate ``T_target_source`` (source camera frame -> target camera frame).

    ``source``/``target``: :class:`~mmpa_bt.rgbd.RGBDFrame` or ``open3d.geometry.PointCloud``
    in its camera frame (metres). ``init_T_target_source``: optional 4x4 guess.
    Never raises for bad data (see the module docstring); raises ``ValueError`` for a
    wrong input type or a malformed init.
    """
    t_start = time.perf_counter()
    cfg = config if config is not None else RegistrationConfig()
    if not isinstance(cfg, RegistrationConfig):
        raise ValueError(f"config: expected RegistrationConfig, got {type(cfg).__name__}")
    T_init = _check_init(init_T_target_source)
    o3d = _o3d()
    stages = {s: 0.0 for s in STAGES}
    t0 = time.perf_counter()
    src_raw = _as_cloud(source, "source", cfg)
    tgt_raw = _as_cloud(target, "target", cfg)
    o3d.utility.random.seed(int(cfg.seed))

    def result(T: np.ndarray | None, failure: str | None, fitness: float = 0.0, rmse: float = 0.0,
               **extra: Any) -> RegistrationResult:
        return RegistrationResult(T_target_source=T, fitness=fitness, inlier_rmse=rmse,
                                  converged=failure is None, failure=failure,
                                  seconds=time.perf_counter() - t_start, stages=stages, **extra)

    # 1. preprocess (RGBDFrame -> cloud conversion included) ------------------------
    src = _clean(src_raw, cfg.max_depth_m)
    tgt = _clean(tgt_raw, cfg.max_depth_m)
    for name, given, raw, clean in (("source", source, src_raw, src), ("target", target, tgt_raw, tgt)):
        if len(raw.points) == 0:
            stages["preprocess"] = time.perf_counter() - t0
            why = f" (frame has no depth reading in (0, {cfg.max_depth_m}] m)" if isinstance(given, RGBDFrame) else ""
            return result(None, f"{name} cloud is empty{why}")
        if len(clean.points) == 0:
            stages["preprocess"] = time.perf_counter() - t0
            return result(None, f"{name} cloud has no finite points with 0 < z <= {cfg.max_depth_m} m "
                                f"({len(raw.points)} points before cleaning)")
    if cfg.scale_to_median_depth:
        factor = max(1.0, float(np.median(np.asarray(tgt.points)[:, 2])) / cfg.reference_depth_m)
        cfg = cfg.scaled(factor)
    colored = cfg.colored and src.has_colors() and tgt.has_colors()
    icp_levels = []
    for scale in cfg.icp_scales:
        icp_levels.append((scale, _downsample(src, scale.voxel_m, cfg), _downsample(tgt, scale.voxel_m, cfg)))
    stages["preprocess"] = time.perf_counter() - t0
    for name, idx in (("source", 1), ("target", 2)):
        n = len(icp_levels[0][idx].points)
        if n < cfg.min_points:
            return result(None, f"{name} cloud has too few points after preprocessing: {n} < min_points "
                                f"{cfg.min_points} at voxel {icp_levels[0][0].voxel_m:.4f} m")

    # 2-3. coarse estimate: init if it already fits, else FGR on FPFH ---------------
    coarse_scale, coarse_src, coarse_tgt = icp_levels[0]
    coarse_dist = cfg.icp_distance_factor * coarse_scale.voxel_m
    candidates: list[tuple[float, np.ndarray, bool]] = []  # (fitness, T, from_global)
    if T_init is not None:
        candidates.append((_evaluate(coarse_src, coarse_tgt, coarse_dist, T_init)[0], T_init, False))
    if not candidates or candidates[0][0] < cfg.init_accept_fitness:
        t0 = time.perf_counter()
        g_src = _downsample(src, cfg.global_voxel_m, cfg)
        g_tgt = _downsample(tgt, cfg.global_voxel_m, cfg)
        f_src = _fpfh(g_src, cfg.global_voxel_m, cfg)
        f_tgt = _fpfh(g_tgt, cfg.global_voxel_m, cfg)
        stages["features"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        T_fgr = None
        if len(g_src.points) >= cfg.min_points and len(g_tgt.points) >= cfg.min_points:
            T_fgr = _fgr(g_src, g_tgt, f_src, f_tgt, cfg.global_voxel_m, cfg)
        if T_fgr is not None:
            candidates.append((_evaluate(coarse_src, coarse_tgt, coarse_dist, T_fgr)[0], T_fgr, True))
        stages["global"] = time.perf_counter() - t0
    if not candidates:
        return result(None, "global registration (FGR on FPFH features) failed and no init was given")
    _, T, used_global = max(candidates, key=lambda c: c[0])

    # 4. multi-scale ICP, coarse to fine --------------------------------------------
    t0 = time.perf_counter()
    for scale, s_down, t_down in icp_levels:
        dist = cfg.icp_distance_factor * scale.voxel_m
        try:
            T = _icp_level(s_down, t_down, dist, T, scale.max_iterations, colored, cfg)
        except RuntimeError as exc:
            stages["icp"] = time.perf_counter() - t0
            return result(T, f"ICP failed at voxel {scale.voxel_m:.4f} m: {_open3d_message(exc)}",
                          used_global=used_global, colored=colored)
        if not np.all(np.isfinite(T)):
            stages["icp"] = time.perf_counter() - t0
            return result(None, f"ICP diverged (non-finite transform) at voxel {scale.voxel_m:.4f} m",
                          used_global=used_global, colored=colored)
    fine_scale, fine_src, fine_tgt = icp_levels[-1]
    fine_dist = cfg.icp_distance_factor * fine_scale.voxel_m
    fitness, rmse = _evaluate(fine_src, fine_tgt, fine_dist, T)
    information = None
    if cfg.compute_information and fitness > 0:
        information = np.asarray(o3d.pipelines.registration.get_information_matrix_from_point_clouds(
            fine_src, fine_tgt, fine_dist, T), dtype=float)
    stages["icp"] = time.perf_counter() - t0

    coverage, color_coverage = _target_coverage(fine_src, fine_tgt, fine_dist, T, colored, cfg.color_tolerance)

    failure = None
    overlap = max(fitness, coverage)
    if overlap < cfg.min_fitness:
        failure = (f"low overlap: fitness {fitness:.3f} and target coverage {coverage:.3f} < min_fitness "
                   f"{cfg.min_fitness:.3f} (inlier rmse {rmse * 1000:.1f} mm within {fine_dist * 1000:.1f} mm)")
    elif color_coverage is not None and color_coverage < cfg.min_color_coverage:
        failure = (f"colours disagree: only {color_coverage:.3f} of the target matches in colour "
                   f"(< min_color_coverage {cfg.min_color_coverage:.3f}; geometric coverage {coverage:.3f})")
    return result(T, failure, fitness, rmse, information=information, used_global=used_global, colored=colored,
                  target_coverage=coverage, color_coverage=color_coverage)


def _target_coverage(src: Any, tgt: Any, distance_m: float, T_target_source: np.ndarray, colored: bool,
                     color_tolerance: float) -> tuple[float, float | None]:
    """Fraction of target points with a transformed source point within ``distance_m``,
    and (coloured) the fraction whose nearest such point also matches in colour."""
    from scipy.spatial import cKDTree

    src_pts = np.asarray(src.points) @ T_target_source[:3, :3].T + T_target_source[:3, 3]
    tgt_pts = np.asarray(tgt.points)
    if len(src_pts) == 0 or len(tgt_pts) == 0:
        return 0.0, (0.0 if colored else None)
    dist, idx = cKDTree(src_pts).query(tgt_pts, k=1, distance_upper_bound=distance_m)
    near = np.isfinite(dist)
    coverage = float(near.mean())
    if not colored:
        return coverage, None
    dc = np.linalg.norm(np.asarray(tgt.colors)[near] - np.asarray(src.colors)[idx[near]], axis=1)
    return coverage, float(np.count_nonzero(dc < color_tolerance) / len(tgt_pts))
