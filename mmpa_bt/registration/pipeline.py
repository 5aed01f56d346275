"""Coloured global registration that is fast, accurate and says when it cannot see (issue 3).

``register(source, target)`` estimates ``T_target_source``: the rigid transform that brings
points of the *source* (the current capture, camera k) into the frame of the *target* (the
taught reference, camera 0): ``p_target = T_target_source @ p_source``. Inputs are
:class:`~mmpa_bt.rgbd.RGBDFrame`, coloured or colourless Open3D clouds in their camera optical
frame (x right, y down, z forward, metres), or, for the target, a
:class:`~mmpa_bt.registration.prepare.PreparedReference` made once by :func:`prepare_reference`.

Pipeline (seconds per stage in ``RegistrationResult.stages``):

1. ``prepare``: the target's voxel levels, normals, colour gradients, FPFH, KD-trees and
   image features (0 when a prepared reference is passed; its one-off cost is
   ``PreparedReference.seconds``). Voxel sizes follow the data: the finest is
   ``max(voxel_per_depth * median depth, min_spacing_factor * point spacing)``.
2. ``preprocess``: the source, cheaply: a pixel stride from the voxel and the depth, one voxel
   grid per level, seeded caps on the point count.
3. ``init``: the given ``init_T_target_source`` refined at the coarsest level; when it then
   explains the data (score >= ``init_accept_score``) the global stage is skipped.
4. ``global``: FPFH + FGR (geometric); the image stage (ORB keypoints lifted to 3D, RANSAC)
   when the target is flat (geometrically unreliable) or FGR scores low, and both frames
   have images. Each candidate is refined at the coarsest level and scored; the best wins.
5. ``icp``: the remaining levels of coloured point-to-plane ICP (Gauss-Newton, early exit).
   When the result overlaps the target by less than ``confident_overlap`` (a partial view,
   e.g. a base turned by 25-35 deg), one method's answer is not trusted: every method runs,
   every candidate is refined, and a pose is kept only when two independent methods (init,
   FGR, image) reach it (``corroborated_by``); otherwise the result fails.
6. ``verdict``: overlap (fitness or target coverage), colour agreement, fitness collapse
   between scales, and the conditioning of the information matrix.

The score of a transform is the fraction of source points (second level) that have a target
point within the level's correspondence distance and, for coloured data, agree in colour.

Outcomes are result objects: ``converged=False`` with a ``failure`` text when the estimate is
not trustworthy; ``degenerate=True`` (and ``converged=False``) when the overlap is fine but the
view does not constrain all six degrees of freedom (``weak_directions`` names them).
``T_target_source`` is ``None`` when there is no estimate; it is never silently the identity.
``ValueError`` only for programmer errors (wrong input type, malformed init or config).
"""

from __future__ import annotations

import contextlib
import re
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from mmpa_bt.rgbd import RGBDFrame, frame_points

if TYPE_CHECKING:
    from mmpa_bt.registration.prepare import Level, PreparedReference

__all__ = ["RegistrationConfig", "RegistrationResult", "register", "prepare_reference", "as_points", "STAGES"]

STAGES = ("prepare", "preprocess", "init", "global", "icp", "verdict")


class RegistrationConfig(BaseModel):
    """Parameters of :func:`register`. Lengths in metres; ``*_factor`` are multiples of a voxel."""

    model_config = ConfigDict(extra="forbid")

    # input
    max_depth_m: float = Field(4.0, gt=0, description="points with z beyond this are dropped")
    frame_stride: int | None = Field(None, ge=1, description="pixel stride for an RGBDFrame source; None: derived")
    min_points: int = Field(200, ge=3, description="fewer usable points -> failed")
    # scale (derived from the data unless voxel_m is given)
    voxel_m: float | None = Field(None, gt=0, description="finest ICP voxel; None: derived from depth and density")
    voxel_per_depth: float = Field(0.0065, gt=0, description="finest voxel / median target depth")
    min_spacing_factor: float = Field(2.0, gt=0, description="finest voxel >= this x median point spacing")
    level_factors: list[float] = Field(default_factory=lambda: [4.0, 2.0, 1.0], min_length=1,
                                       description="ICP levels, coarse to fine, as multiples of voxel_m")
    level_iterations: list[int] = Field(default_factory=lambda: [30, 15, 10], min_length=1)
    level_max_points: list[int] = Field(default_factory=lambda: [1500, 3000, 6000], min_length=1,
                                        description="source points kept per level (seeded sample)")
    icp_distance_factor: float = Field(1.5, gt=0, description="correspondence distance / level voxel")
    lambda_geometric: float = Field(0.968, ge=0, le=1, description="weight of the geometric term (Park et al.)")
    icp_tolerance: float = Field(1e-5, gt=0, description="finest level: stop when an update is below this (rad, m)")
    coarse_tolerance: float = Field(1e-4, gt=0, description="coarser levels: stop when an update is below this")
    colored: bool = Field(True, description="False -> point-to-plane only (also when a cloud has no colour)")
    normal_radius_factor: float = Field(2.0, gt=0)
    normal_max_nn: int = Field(30, gt=0)
    # init and global stages
    init_accept_score: float = Field(0.5, ge=0, le=1, description="init score at or above this skips the global stage")
    global_voxel_factor: float = Field(3.0, gt=0, description="FPFH voxel / voxel_m")
    fpfh_radius_factor: float = Field(5.0, gt=0)
    fpfh_max_nn: int = Field(100, gt=0)
    fgr_distance_factor: float = Field(0.5, gt=0, description="FGR max correspondence distance / global voxel")
    fgr_iterations: int = Field(64, gt=0)
    fgr_tuple_scale: float = Field(0.95, gt=0, le=1)
    fgr_max_tuples: int = Field(1000, gt=0)
    fgr_retries: int = Field(2, ge=0, description="FGR runs again with derived seeds while no candidate scores "
                                                  "init_accept_score (FGR samples tuples at random)")
    planar_eigenvalue: float = Field(0.02, ge=0, description="target geometric min eigenvalue below this -> "
                                                             "geometry unreliable: image stage first, colour at the finest level")
    fine_colored: bool = Field(False, description="colour term at the finest level even when the geometry is well "
                                                  "conditioned (it is always used on flat targets)")
    image_features: bool = Field(True, description="use the colour images (ORB) when both sides have one")
    orb_features: int = Field(1500, gt=0)
    orb_ratio: float = Field(0.8, gt=0, le=1)
    image_min_inliers: int = Field(12, ge=3)
    image_ransac_iterations: int = Field(400, gt=0)
    image_inlier_factor: float = Field(3.0, gt=0, description="RANSAC inlier distance / voxel_m")
    # verdict
    min_fitness: float = Field(
        0.2, ge=0, le=1,
        description="overlap below this -> failed; overlap is the larger of the source-side fitness and "
                    "the target coverage, so a wide view that contains the taught scene passes")
    # measured on 60 Site 2' views turned 22-35 deg (rendered as in
    # tests/test_registration_corroboration.py): wrong poses that fit a partial view reached an
    # overlap of 0.36; right ones went down to 0.2
    confident_overlap: float = Field(
        0.5, ge=0, le=1,
        description="below this overlap one method's estimate is not enough: two independent methods "
                    "(init, fgr, image) must reach the same pose after refinement (a flat target cannot be "
                    "corroborated: its geometry is unreliable, so below this it fails)")
    corroboration_fgr_retries: int = Field(4, ge=0, description="extra FGR seeds tried while a low-overlap "
                                                                  "estimate has no corroboration")
    agree_distance_factor: float = Field(
        2.0, gt=0, description="two refined estimates agree when they move the source points by at most this x "
                               "the finest voxel (RMS)")
    min_color_coverage: float = Field(
        0.2, ge=0, le=1,
        description="coloured: fraction of target points with a source point within the finest distance AND "
                    "a colour within color_tolerance; below -> failed (e.g. the floor slid onto the scene)")
    min_color_agreement: float = Field(
        0.5, ge=0, le=1,
        description="colour check fails only when color_coverage is also below this x the geometric coverage "
                    "(a real camera's exposure changes; a wide baseline shrinks the overlap, not the agreement)")
    color_tolerance: float = Field(0.15, gt=0, description="RGB distance (colours in [0, 1]) of a colour match")
    min_color_correlation: float = Field(
        0.3, ge=-1, le=1,
        description="... and only when the intensity correlation over the overlap is also below this (a change of "
                    "exposure or white balance keeps the pattern, a floor slid onto the scene does not)")
    fitness_collapse_ratio: float = Field(0.5, ge=0, le=1,
                                          description="finest fitness below this x coarsest fitness -> failed")
    # measured weakest normalised eigenvalues: planes of one colour (with or without a small
    # dot) 0.0003-0.0013, printed planes (simulated A.3 with its sensor noise) 0.0037-0.005 and
    # more, structured scenes far higher: 2e-3 keeps a factor of about 2 to each side
    degenerate_eigenvalue: float = Field(2e-3, ge=0, description="normalised information eigenvalue below this "
                                                                  "-> that direction is weak (degenerate)")
    flat_refine_eigenvalue: float = Field(6e-3, ge=0, description="a flat target registered from its image: "
                                          "directions whose normalised information is below this keep the image "
                                          "estimate during the final ICP (colour alone would let them slide)")
    color_information_weight: float = Field(4.0, ge=0, description="weight of the colour part of the "
                                                                    "normalised information (degeneracy test)")
    seed: int = 0

    @model_validator(mode="after")
    def _check_levels(self) -> "RegistrationConfig":
        f = self.level_factors
        if any(b > a for a, b in zip(f, f[1:])):
            raise ValueError(f"level_factors must go coarse to fine (non-increasing), got {f}")
        if not (len(self.level_iterations) == len(self.level_max_points) == len(f)):
            raise ValueError("level_factors, level_iterations and level_max_points must have the same length")
        if any(v <= 0 for v in f) or any(v <= 0 for v in self.level_iterations + self.level_max_points):
            raise ValueError("level factors, iterations and point caps must be positive")
        return self


@dataclass
class RegistrationResult:
    """Outcome of :func:`register`.

    ``T_target_source`` (4x4) maps source points into the target frame, or ``None`` when there
    is no estimate. ``fitness``: fraction of finest-level source points with a target point
    within the finest correspondence distance; ``inlier_rmse`` (m) their RMS distance.
    ``converged`` False -> ``failure`` says why. ``degenerate``: the view does not constrain
    all 6 DoF (``weak_directions``, target camera frame). ``information``: 6x6 Gauss-Newton
    information at the estimate (rotation first, as Open3D; about the target frame origin).
    ``seconds`` total wall time, ``stages`` seconds per stage. ``global_method``: None (init
    accepted), ``"fgr"`` or ``"image"``. ``target_coverage``: fraction of finest target points
    with a source point within the finest distance; ``color_coverage`` those agreeing in
    colour (None when colourless), ``color_correlation`` the intensity correlation over the
    overlap. ``eigenvalues``: the normalised information's spectrum.
    """

    T_target_source: np.ndarray | None
    fitness: float
    inlier_rmse: float
    converged: bool
    failure: str | None
    seconds: float
    stages: dict[str, float] = field(default_factory=lambda: {s: 0.0 for s in STAGES})
    information: np.ndarray | None = None
    degenerate: bool = False
    weak_directions: list[str] = field(default_factory=list)
    eigenvalues: np.ndarray | None = None
    used_global: bool = False
    global_method: str | None = None
    colored: bool = False
    target_coverage: float = 0.0
    color_coverage: float | None = None
    color_correlation: float | None = None
    voxel_m: float | None = None
    init_score: float | None = None
    candidates: dict[str, float] = field(default_factory=dict)
    candidate_transforms: dict[str, np.ndarray] = field(default_factory=dict)
    corroborated_by: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------- inputs


def _open3d_message(exc: BaseException) -> str:
    """An Open3D exception's text without terminal colour codes."""
    return re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip()


def as_points(x: Any, name: str, cfg: RegistrationConfig, stride: int = 1) -> tuple[np.ndarray, np.ndarray | None]:
    """RGBDFrame or Open3D cloud -> (points (N, 3), colours (N, 3) or None). Wrong type -> ValueError.

    A malformed frame (image sizes not matching its intrinsics) raises ``ValueError`` too."""
    import open3d as o3d

    if isinstance(x, RGBDFrame):
        pts, cols = frame_points(x, stride=stride)
        return pts, cols
    if isinstance(x, o3d.geometry.PointCloud):
        pts = np.asarray(x.points)
        cols = np.asarray(x.colors) if x.has_colors() and len(x.colors) == len(x.points) else None
        return pts, cols
    raise ValueError(f"{name}: expected RGBDFrame or open3d.geometry.PointCloud, got {type(x).__name__}")


def _check_init(T: Any) -> np.ndarray | None:
    if T is None:
        return None
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"init_T_target_source: expected a finite 4x4 array, got shape {T.shape}")
    return T


def _source_stride(frame: RGBDFrame, voxel_m: float, cfg: RegistrationConfig) -> int:
    """Pixel stride so that neighbouring samples are about 3/4 voxel apart at the median depth."""
    if cfg.frame_stride is not None:
        return cfg.frame_stride
    d = frame.depth[::8, ::8]
    d = d[np.isfinite(d) & (d > 0) & (d <= cfg.max_depth_m)]
    if d.size == 0:
        return 1
    footprint = float(np.median(d)) / float(frame.intrinsics.fx)
    return int(max(1, min(8, np.floor(0.75 * voxel_m / footprint))))


def prepare_reference(reference: Any, config: RegistrationConfig | None = None,
                      frame: RGBDFrame | None = None) -> "PreparedReference":
    """Prepare a target once (see :func:`mmpa_bt.registration.prepare.prepare_reference`)."""
    from mmpa_bt.registration.prepare import prepare_reference as _prepare

    return _prepare(reference, config, frame)


# --------------------------------------------------------------------------- entry point


def register(source: Any, target: Any, init_T_target_source: np.ndarray | None = None,
             config: RegistrationConfig | None = None) -> RegistrationResult:
    """Estimate ``T_target_source`` (source camera frame -> target camera frame).

    ``source``: RGBDFrame or Open3D cloud (camera k). ``target``: RGBDFrame, Open3D cloud or
    PreparedReference (camera 0). ``init_T_target_source``: an optional 4x4 guess, evaluated,
    never trusted blindly. Never raises for bad data; ``ValueError`` for a wrong input type,
    a malformed init, a config of the wrong type, or a PreparedReference made with another
    configuration.
    """
    from mmpa_bt.registration.prepare import PreparedReference, config_fingerprint

    t_start = time.perf_counter()
    cfg = config if config is not None else RegistrationConfig()
    if not isinstance(cfg, RegistrationConfig):
        raise ValueError(f"config: expected RegistrationConfig, got {type(cfg).__name__}")
    T_init = _check_init(init_T_target_source)
    if isinstance(target, PreparedReference) and target.fingerprint != config_fingerprint(cfg):
        raise ValueError("target: PreparedReference was prepared with another RegistrationConfig "
                         f"({target.fingerprint} != {config_fingerprint(cfg)})")
    stages = {s: 0.0 for s in STAGES}
    extra: dict[str, Any] = {}

    def result(T: np.ndarray | None, failure: str | None, fitness: float = 0.0, rmse: float = 0.0,
               **kw: Any) -> RegistrationResult:
        return RegistrationResult(T_target_source=T, fitness=fitness, inlier_rmse=rmse, converged=failure is None,
                                  failure=failure, seconds=time.perf_counter() - t_start, stages=stages,
                                  **(extra | kw))

    # type checks first (programmer errors), then data problems as statuses
    for name, x in (("source", source), ("target", target)):
        if not isinstance(x, (RGBDFrame, PreparedReference)):
            as_points(x, name, cfg)     # raises ValueError for a wrong type
    for name, x in (("source", source), ("target", target)):
        if isinstance(x, RGBDFrame):
            try:
                x.validate()
            except ValueError as exc:
                return result(None, f"{name} frame is malformed: {exc}")

    # 1. prepare the target --------------------------------------------------------
    t0 = time.perf_counter()
    if isinstance(target, PreparedReference):
        ref = target
    else:
        from mmpa_bt.registration.prepare import clean_cloud

        pts, cols = as_points(target, "target", cfg)
        n_raw = len(pts)
        cloud = clean_cloud(pts, cols, cfg.max_depth_m)
        if n_raw == 0:
            why = " (frame has no depth reading)" if isinstance(target, RGBDFrame) else ""
            return result(None, f"target cloud is empty{why}")
        if len(cloud) == 0:
            return result(None, f"target cloud has no finite points with 0 < z <= {cfg.max_depth_m} m "
                                f"({n_raw} points before cleaning)")
        try:
            ref = prepare_reference(target, cfg)
        except ValueError as exc:
            return result(None, f"target cloud has too few points: {exc}")
        ref.seconds = 0.0
    stages["prepare"] = time.perf_counter() - t0
    extra["voxel_m"] = ref.voxel_m

    # 2. preprocess the source -----------------------------------------------------
    t0 = time.perf_counter()
    from mmpa_bt.registration.prepare import clean_cloud, level_from_points

    stride = _source_stride(source, ref.voxel_m, cfg) if isinstance(source, RGBDFrame) else 1
    pts, cols = as_points(source, "source", cfg, stride=stride)
    n_raw = len(pts)
    src_cloud = clean_cloud(pts, cols, cfg.max_depth_m)
    if n_raw == 0:
        stages["preprocess"] = time.perf_counter() - t0
        why = " (frame has no depth reading)" if isinstance(source, RGBDFrame) else ""
        return result(None, f"source cloud is empty{why}")
    if len(src_cloud) == 0:
        stages["preprocess"] = time.perf_counter() - t0
        return result(None, f"source cloud has no finite points with 0 < z <= {cfg.max_depth_m} m "
                            f"({n_raw} points before cleaning)")
    colored = cfg.colored and ref.colored and src_cloud.colors is not None
    extra["colored"] = colored
    src_colors = src_cloud.colors if colored else None
    rng = np.random.default_rng(cfg.seed)
    src_levels: list[Level] = []
    for lv_t, cap in zip(ref.levels, cfg.level_max_points):
        src_levels.append(level_from_points(src_cloud.points, src_colors, lv_t.voxel_m, cfg, normals=False,
                                            gradients=False, max_points=cap, rng=rng))
    stages["preprocess"] = time.perf_counter() - t0
    n_src = len(src_levels[-1])
    if n_src < cfg.min_points:
        return result(None, f"source cloud has too few points after preprocessing: {n_src} < min_points "
                            f"{cfg.min_points} at voxel {ref.fine.voxel_m * 1000:.1f} mm")
    if len(ref.fine) < cfg.min_points:
        return result(None, f"target cloud has too few points after preprocessing: {len(ref.fine)} < min_points "
                            f"{cfg.min_points}")

    from mmpa_bt.registration.icp import evaluate, icp

    def dist(lv: "Level") -> float:
        return cfg.icp_distance_factor * lv.voxel_m

    score_i = 1 if len(ref.levels) > 1 else 0
    tol = cfg.color_tolerance if colored else None

    def coarse_refine(T0: np.ndarray, refine: bool = True) -> tuple[np.ndarray, float] | None:
        """Coarsest-level ICP from ``T0`` and the score of the outcome (None if ICP finds nothing)."""
        if not refine:
            fit, _, cfit = evaluate(src_levels[score_i], ref.levels[score_i], T0, dist(ref.levels[score_i]), tol)
            return T0, (cfit if cfit is not None else fit)
        try:
            out = icp(src_levels[0], ref.levels[0], T0, dist(ref.levels[0]), cfg.level_iterations[0], colored,
                      cfg.lambda_geometric, cfg.coarse_tolerance)
        except RuntimeError:
            return None
        fit, _, cfit = evaluate(src_levels[score_i], ref.levels[score_i], out.T, dist(ref.levels[score_i]), tol)
        return out.T, (cfit if cfit is not None else fit)

    candidates: dict[str, tuple[np.ndarray, float]] = {}
    fgr_source: dict[str, Any] = {}            # the source's FPFH, computed once for every FGR seed
    # 3. init ----------------------------------------------------------------------
    if T_init is not None:
        t0 = time.perf_counter()
        got = coarse_refine(T_init)
        if got is not None:
            candidates["init"] = got
            extra["init_score"] = got[1]
        stages["init"] = time.perf_counter() - t0

    # 4. global --------------------------------------------------------------------
    global_notes: list[str] = []
    planar = ref.planarity < cfg.planar_eigenvalue
    image_ok = cfg.image_features and isinstance(source, RGBDFrame) and ref.image is not None
    if planar and not image_ok:
        global_notes.append("image: unavailable (needs RGB-D frames on both sides)")
    # a flat target: geometry cannot judge an init (any in-plane slide fits), the image decides
    if "init" not in candidates or candidates["init"][1] < cfg.init_accept_score or (planar and image_ok):
        t0 = time.perf_counter()
        order = ["image", "fgr"] if planar else ["fgr", "image"]
        order += [f"fgr#{i}" for i in range(1, cfg.fgr_retries + 1)] if not planar else []
        for method in order:
            if method == "image" and not image_ok:
                continue
            if method != order[0] and (("image" in candidates) if planar else
                                        max((c[1] for c in candidates.values()), default=0.0) >= cfg.init_accept_score):
                break
            if method.startswith("fgr"):
                retry = int(method.split("#")[1]) if "#" in method else 0
                T_g, note = _fgr_stage(src_cloud.points, ref, cfg, cfg.seed + 1000 * retry, fgr_source)
            else:
                T_g, note = _image_stage(source, ref, cfg)
            global_notes.append(f"{method}: {note}")
            if T_g is None:
                continue
            # on a flat target coarse ICP slides in the plane: the image estimate is kept as is
            got = coarse_refine(T_g, refine=not (planar and method == "image"))
            if got is not None:
                candidates[method] = got
        stages["global"] = time.perf_counter() - t0
    extra["candidates"] = {k: float(v[1]) for k, v in candidates.items()}
    if not candidates:
        why = "; ".join(global_notes) if global_notes else "no candidate"
        return result(None, f"no coarse alignment: {why}" + ("" if T_init is not None else " (no init given)"))
    method = "image" if (planar and "image" in candidates) else max(candidates, key=lambda k: candidates[k][1])

    # 5. remaining ICP levels --------------------------------------------------------
    t0 = time.perf_counter()

    def refine(name: str) -> tuple[np.ndarray, np.ndarray | None]:
        """The remaining levels from candidate ``name``: (T, information); RuntimeError from ICP."""
        T = candidates[name][0]
        information = None
        # a flat target registered from its image: only the directions the geometry constrains are
        # refined (finest level, point-to-plane), the in-plane pose stays the image estimate's
        flat_from_image = planar and name == "image"
        for i in range(1, len(ref.levels)) if not flat_from_image else [len(ref.levels) - 1]:
            last = i == len(ref.levels) - 1
            use_color = colored and not flat_from_image and (not last or planar or cfg.fine_colored)
            try:
                out = icp(src_levels[i], ref.levels[i], T, dist(ref.levels[i]), cfg.level_iterations[i], use_color,
                          cfg.lambda_geometric, cfg.icp_tolerance if last else cfg.coarse_tolerance,
                          weak_eigenvalue=cfg.flat_refine_eigenvalue if flat_from_image else None)
            except RuntimeError as exc:
                raise RuntimeError(f"at voxel {ref.levels[i].voxel_m * 1000:.1f} mm: {_open3d_message(exc)}") from None
            T, information = out.T, out.information
        if information is None:        # a single level: the system at the coarse estimate
            try:
                information = icp(src_levels[0], ref.levels[0], T, dist(ref.levels[0]), 1, colored,
                                  cfg.lambda_geometric, cfg.icp_tolerance).information
            except RuntimeError:
                information = None
        return T, information

    measured: dict[bytes, tuple[float, float, float, float | None, float]] = {}

    def measure(T: np.ndarray) -> tuple[float, float, float, float | None, float]:
        """(fitness, inlier rmse, target coverage, colour coverage, colour correlation) at ``T``."""
        key = T.tobytes()
        if key not in measured:
            fit, rmse, _ = evaluate(src_levels[-1], ref.fine, T, dist(ref.fine))
            measured[key] = (fit, rmse) + _target_coverage(src_levels[-1], ref.levels[score_i],
                                                           dist(ref.levels[score_i]), T, colored, cfg.color_tolerance)
        return measured[key]

    def overlap_of(T: np.ndarray) -> float:
        m = measure(T)
        return max(m[0], m[2])

    try:
        T, information = refine(method)
    except RuntimeError as exc:
        stages["icp"] = time.perf_counter() - t0
        return result(candidates[method][0], f"ICP failed {exc} (from the {method.split('#')[0]} estimate)")
    confident = planar or overlap_of(T) >= cfg.confident_overlap
    stages["icp"] = time.perf_counter() - t0

    # 5b. corroboration: a partial view can fit the wrong place well -----------------
    if not confident:
        t0 = time.perf_counter()
        for name in ("fgr", "image"):          # every independent method has its say
            tried = any(note.startswith(f"{name}:") for note in global_notes)
            if name in candidates or tried or (name == "image" and not image_ok):
                continue
            T_g, note = _fgr_stage(src_cloud.points, ref, cfg, cfg.seed, fgr_source) if name == "fgr" else \
                _image_stage(source, ref, cfg)
            global_notes.append(f"{name}: {note}")
            if T_g is not None and (got := coarse_refine(T_g)) is not None:
                candidates[name] = got
        refined = {method: (T, information)}
        tolerance_m = cfg.agree_distance_factor * ref.fine.voxel_m
        points = src_levels[-1].points

        def refine_once(name: str) -> None:
            """Refine ``name``, or reuse the refinement of a candidate that started where it starts."""
            T_start = candidates[name][0]
            same = next((n for n in refined if _rms_displacement(candidates[n][0], T_start, points) <= 0.1 * tolerance_m),
                        None)
            if same is not None:
                refined[name] = refined[same]
                return
            with contextlib.suppress(RuntimeError):
                refined[name] = refine(name)

        for name in candidates:
            if name not in refined:
                refine_once(name)
        chosen, groups = _corroborated(refined, points, tolerance_m, overlap_of)
        # FGR samples its tuples at random: a hard view gets more draws before it is refused
        retry = cfg.fgr_retries
        while chosen is None and retry < cfg.fgr_retries + cfg.corroboration_fgr_retries:
            retry += 1
            T_g, note = _fgr_stage(src_cloud.points, ref, cfg, cfg.seed + 1000 * retry, fgr_source)
            global_notes.append(f"fgr#{retry}: {note}")
            if T_g is None or (got := coarse_refine(T_g)) is None:
                continue
            candidates[f"fgr#{retry}"] = got
            refine_once(f"fgr#{retry}")
            chosen, groups = _corroborated(refined, points, tolerance_m, overlap_of)
        extra["candidates"] = {k: float(v[1]) for k, v in candidates.items()}
        extra["candidate_transforms"] = {k: v[0] for k, v in candidates.items()}
        stages["icp"] += time.perf_counter() - t0
        if chosen is None:
            summary = ", ".join(f"{k}: overlap {overlap_of(v[0]):.2f}" for k, v in refined.items())
            return result(T, f"low overlap {overlap_of(T):.3f} < confident_overlap {cfg.confident_overlap:.2f} and "
                             f"no two independent methods (init, fgr, image) agree on the pose ({summary})")
        method = chosen
        T, information = refined[chosen]
        extra["corroborated_by"] = groups
    method = method.split("#")[0]
    extra["used_global"] = method != "init"
    extra["global_method"] = None if method == "init" else method
    coarse_fitness = evaluate(src_levels[0], ref.levels[0], T, dist(ref.levels[0]))[0]

    # 6. verdict ----------------------------------------------------------------------
    t0 = time.perf_counter()
    from mmpa_bt.registration.icp import analyse_constraints

    fine_s, fine_t = src_levels[-1], ref.fine
    fine_d = dist(fine_t)
    # coverage on the second level: the capped source is denser than its correspondence distance there
    fitness, rmse, coverage, color_coverage, color_corr = measure(T)
    cons = analyse_constraints((src_levels[score_i], ref.levels[score_i], dist(ref.levels[score_i])),
                               (fine_s, fine_t, fine_d) if colored else None, T, cfg.color_information_weight,
                               cfg.degenerate_eigenvalue)
    stages["verdict"] = time.perf_counter() - t0
    kw = dict(information=information, target_coverage=coverage, color_coverage=color_coverage,
              color_correlation=color_corr if colored else None,
              eigenvalues=cons.eigenvalues)
    overlap = max(fitness, coverage)
    if overlap < cfg.min_fitness:
        return result(T, f"low overlap: fitness {fitness:.3f} and target coverage {coverage:.3f} < min_fitness "
                         f"{cfg.min_fitness:.3f} (inlier rmse {rmse * 1000:.1f} mm within {fine_d * 1000:.1f} mm)",
                      fitness, rmse, **kw)
    if planar and overlap < cfg.confident_overlap:
        return result(T, f"low overlap on a flat target: {overlap:.3f} < confident_overlap {cfg.confident_overlap:.2f} "
                         "(its geometry cannot corroborate the image estimate)", fitness, rmse, **kw)
    if (color_coverage is not None and color_coverage < cfg.min_color_coverage
            and color_coverage < cfg.min_color_agreement * coverage and color_corr < cfg.min_color_correlation):
        return result(T, f"colours disagree: only {color_coverage:.3f} of the target matches in colour "
                         f"(< min_color_coverage {cfg.min_color_coverage:.3f}; geometric coverage {coverage:.3f}, "
                         f"agreement {color_coverage / max(coverage, 1e-9):.2f} < {cfg.min_color_agreement:.2f}, "
                         f"intensity correlation {color_corr:.2f} < {cfg.min_color_correlation:.2f})",
                      fitness, rmse, **kw)
    if coarse_fitness > 0 and fitness < cfg.fitness_collapse_ratio * coarse_fitness:
        return result(T, f"fitness collapsed between scales: {coarse_fitness:.3f} at "
                         f"{ref.levels[0].voxel_m * 1000:.1f} mm -> {fitness:.3f} at {fine_t.voxel_m * 1000:.1f} mm",
                      fitness, rmse, **kw)
    if planar and method != "image" and not cons.degenerate:
        # colour alone constrains the in-plane pose, but coloured ICP from a geometric or guessed
        # start cannot be verified there (paper, scene A.3): without the image stage, not trusted
        geo = analyse_constraints((src_levels[score_i], ref.levels[score_i], dist(ref.levels[score_i])), None, T,
                                  0.0, cfg.degenerate_eigenvalue)
        why = "image stage unavailable" if not image_ok else "image stage found no estimate"
        return result(T, "degenerate: flat target and " + why + "; the geometry does not constrain "
                         + "; ".join(geo.weak_directions), fitness, rmse, degenerate=True,
                      weak_directions=geo.weak_directions, **kw)
    if cons.degenerate:
        return result(T, "degenerate: the view does not constrain " + "; ".join(cons.weak_directions)
                         + f" (normalised information eigenvalues < {cfg.degenerate_eigenvalue:g})",
                      fitness, rmse, degenerate=True, weak_directions=cons.weak_directions, **kw)
    return result(T, None, fitness, rmse, **kw)


# --------------------------------------------------------------------------- stages


def _corroborated(refined: dict[str, tuple[np.ndarray, Any]], points: np.ndarray, tolerance_m: float,
                  overlap_of: Any) -> tuple[str | None, list[str]]:
    """The refined candidate that another METHOD (``init``, ``fgr`` with any seed, ``image``)
    reaches too, the best overlap first: (its name, the methods that agree), or (None, []).

    Two estimates agree when they move ``points`` (source frame, m) by at most
    ``tolerance_m`` RMS; runs of one method with other seeds are not independent evidence."""
    best: tuple[float, str, list[str]] | None = None
    for name, (T_a, _) in refined.items():
        groups = sorted({other.split("#")[0] for other, (T_b, _) in refined.items()
                         if _rms_displacement(T_a, T_b, points) <= tolerance_m})
        if len(groups) >= 2:
            ov = overlap_of(T_a)
            if best is None or ov > best[0]:
                best = (ov, name, groups)
    return (best[1], best[2]) if best is not None else (None, [])


def _rms_displacement(T_a: np.ndarray, T_b: np.ndarray, points: np.ndarray) -> float:
    """RMS distance (m) between ``points`` moved by ``T_a`` and by ``T_b``."""
    d = points @ (T_a[:3, :3] - T_b[:3, :3]).T + (T_a[:3, 3] - T_b[:3, 3])
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1)))) if len(points) else 0.0


def geometric_planarity(lv: "Level") -> float:
    """Smallest normalised eigenvalue of a level's own geometric (point-to-plane) information
    (0 for a plane; about 0.05-0.1 for a cluttered workbench)."""
    if lv.normals is None or len(lv) < 6:
        return 0.0
    c = lv.points.mean(axis=0)
    radius = float(np.sqrt(np.mean(np.sum((lv.points - c) ** 2, axis=1)))) or 1.0
    J = np.hstack([np.cross((lv.points - c) / radius, lv.normals), lv.normals])
    return float(np.linalg.eigvalsh(J.T @ J / len(J))[0])


def _fgr_stage(src_points: np.ndarray, ref: "PreparedReference", cfg: RegistrationConfig, seed: int,
               source_features: dict[str, Any]) -> tuple[np.ndarray | None, str]:
    """FPFH of the source at the global voxel, FGR against the prepared target features.

    ``source_features``: a dict of this call of :func:`register`; the source's FPFH is
    computed on the first run and reused by the runs with other seeds."""
    import open3d as o3d

    from mmpa_bt.registration.prepare import fpfh_of, level_from_points

    g_voxel = ref.global_level.voxel_m
    if not source_features:
        src_g = level_from_points(src_points, None, g_voxel, cfg, normals=True, gradients=False)
        source_features["count"] = len(src_g)
        if len(src_g) >= cfg.min_points:
            src_pc = o3d.geometry.PointCloud()
            src_pc.points = o3d.utility.Vector3dVector(src_g.points)
            src_pc.normals = o3d.utility.Vector3dVector(src_g.normals)
            src_f = o3d.pipelines.registration.Feature()
            src_f.data = fpfh_of(src_g, cfg)
            source_features.update(cloud=src_pc, features=src_f)
    n_src = source_features["count"]
    if n_src < cfg.min_points or len(ref.global_level) < cfg.min_points:
        return None, f"too few points at {g_voxel * 1000:.1f} mm ({n_src} source, {len(ref.global_level)} target)"
    tgt_pc, tgt_f = ref.o3d_global()
    src_pc, src_f = source_features["cloud"], source_features["features"]
    reg = o3d.pipelines.registration
    option = reg.FastGlobalRegistrationOption(
        use_absolute_scale=True, decrease_mu=True, maximum_correspondence_distance=cfg.fgr_distance_factor * g_voxel,
        iteration_number=cfg.fgr_iterations, tuple_scale=cfg.fgr_tuple_scale, maximum_tuple_count=cfg.fgr_max_tuples)
    o3d.utility.random.seed(int(seed))
    try:
        res = reg.registration_fgr_based_on_feature_matching(src_pc, tgt_pc, src_f, tgt_f, option)
    except RuntimeError as exc:
        return None, f"Open3D: {_open3d_message(exc)}"
    T = np.asarray(res.transformation, dtype=float)
    if not np.all(np.isfinite(T)) or abs(np.linalg.det(T[:3, :3]) - 1.0) > 1e-3:
        return None, "non-rigid or non-finite result"
    return T, "ok"


def _image_stage(source: RGBDFrame, ref: "PreparedReference", cfg: RegistrationConfig) -> tuple[np.ndarray | None, str]:
    """ORB features of the source frame against the reference frame's, lifted to 3D, RANSAC."""
    from mmpa_bt.registration.image import estimate_from_images, extract_image_features

    feats = extract_image_features(source, cfg)
    match = estimate_from_images(feats, ref.image, cfg, cfg.image_inlier_factor * ref.voxel_m,
                                 np.random.default_rng(cfg.seed))
    return match.T_target_source, (match.message if match.T_target_source is None
                                   else f"{match.inliers} inliers of {match.matches} matches")


def _target_coverage(src: "Level", tgt: "Level", distance_m: float, T_target_source: np.ndarray, colored: bool,
                     color_tolerance: float) -> tuple[float, float | None, float]:
    """Fraction of target points with a transformed source point within ``distance_m``,
    and (coloured) the fraction whose nearest such point also matches in colour, and the
    correlation of target and source intensities over those pairs (0 when undefined)."""
    from scipy.spatial import cKDTree

    src_pts = src.points @ T_target_source[:3, :3].T + T_target_source[:3, 3]
    if len(src_pts) == 0 or len(tgt.points) == 0:
        return 0.0, (0.0 if colored else None), 0.0
    # the source is capped: judge coverage on target points at the source's sampling density
    dist, idx = cKDTree(src_pts).query(tgt.points, k=1, distance_upper_bound=distance_m)
    near = np.isfinite(dist)
    coverage = float(near.mean())
    if not colored:
        return coverage, None, 0.0
    dc = np.linalg.norm(tgt.colors[near] - src.colors[idx[near]], axis=1)
    corr = 0.0
    if np.count_nonzero(near) > 10:
        a, b = tgt.intensity[near], src.intensity[idx[near]]
        if a.std() > 1e-6 and b.std() > 1e-6:
            corr = float(np.corrcoef(a, b)[0, 1])
    result_extra = float(np.count_nonzero(dc < color_tolerance) / len(tgt.points))
    return coverage, result_extra, corr
