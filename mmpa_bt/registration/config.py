"""The parameters of :func:`~mmpa_bt.registration.pipeline.register` (one validated model).

Lengths in metres; ``*_factor`` fields are multiples of a voxel (the finest one, ``voxel_m``,
unless the description says otherwise). Every field has a default: ``RegistrationConfig()``
is the configuration the benchmarks and the paper's experiments use. Which fields change
what :func:`~mmpa_bt.registration.prepare.prepare_reference` builds is decided by
:func:`~mmpa_bt.registration.prepare.config_fingerprint`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = ["RegistrationConfig", "config_or_default"]


class RegistrationConfig(BaseModel):
    """Parameters of :func:`register`. Lengths in metres; ``*_factor`` are multiples of a voxel."""

    model_config = ConfigDict(extra="forbid")

    # input
    max_depth_m: float = Field(4.0, gt=0, description="points with z beyond this are dropped")
    frame_stride: int | None = Field(None, ge=1,
                                     description="pixel stride for an RGBDFrame source; None: derived")
    min_points: int = Field(200, ge=3, description="fewer usable points -> failed")
    # scale (derived from the data unless voxel_m is given)
    voxel_m: float | None = Field(None, gt=0,
                                  description="finest ICP voxel; None: derived from depth and density")
    voxel_per_depth: float = Field(0.0065, gt=0, description="finest voxel / median target depth")
    min_spacing_factor: float = Field(2.0, gt=0, description="finest voxel >= this x median point spacing")
    level_factors: list[float] = Field(default_factory=lambda: [4.0, 2.0, 1.0], min_length=1,
                                       description="ICP levels, coarse to fine, as multiples of voxel_m")
    level_iterations: list[int] = Field(default_factory=lambda: [30, 15, 10], min_length=1)
    level_max_points: list[int] = Field(default_factory=lambda: [1500, 3000, 6000], min_length=1,
                                        description="source points kept per level (seeded sample)")
    icp_distance_factor: float = Field(1.5, gt=0, description="correspondence distance / level voxel")
    lambda_geometric: float = Field(0.968, ge=0, le=1,
                                    description="weight of the geometric term (Park et al.)")
    icp_tolerance: float = Field(1e-5, gt=0,
                                 description="finest level: stop when an update is below this (rad, m)")
    coarse_tolerance: float = Field(1e-4, gt=0,
                                    description="coarser levels: stop when an update is below this")
    colored: bool = Field(True, description="False -> point-to-plane only (also when a cloud has no colour)")
    normal_radius_factor: float = Field(2.0, gt=0)
    normal_max_nn: int = Field(30, gt=0)
    # init and global stages
    init_accept_score: float = Field(0.5, ge=0, le=1,
                                     description="init score at or above this skips the global stage")
    global_voxel_factor: float = Field(3.0, gt=0, description="FPFH voxel / voxel_m")
    fpfh_radius_factor: float = Field(5.0, gt=0)
    fpfh_max_nn: int = Field(100, gt=0)
    global_max_points: int = Field(10_000, gt=0,
                                   description="the source's FPFH level is capped to this many points (seeded), so "
                                               "that a capture of noise (a faulty camera) cannot take minutes; a "
                                               "workbench view has a few thousand")
    fgr_distance_factor: float = Field(0.5, gt=0,
                                       description="FGR max correspondence distance / global voxel")
    fgr_iterations: int = Field(64, gt=0)
    fgr_tuple_scale: float = Field(0.95, gt=0, le=1)
    fgr_max_tuples: int = Field(1000, gt=0)
    fgr_retries: int = Field(2, ge=0, description="FGR runs again with derived seeds while no candidate "
                                                  "scores init_accept_score (FGR samples tuples at random)")
    planar_eigenvalue: float = Field(0.02, ge=0,
                                     description="target geometric min eigenvalue below this -> geometry "
                                                 "unreliable: image stage first, colour at the finest level")
    fine_colored: bool = Field(False, description="colour term at the finest level even when the geometry is "
                                                  "well conditioned (it is always used on flat targets)")
    image_features: bool = Field(True, description="use the colour images (ORB) when both sides have one (a "
                                                   "coloured cloud is rendered)")
    # colour and depth of one capture: a camera that exposes them apart (Kinect v1: ~16 ms) or whose
    # colour-to-depth extrinsic is off shifts colour against depth (mmpa_bt.registration.color_alignment)
    align_color: bool = Field(True, description="measure the shift of each input's colour image against its depth "
                                                "outlines and correct it before any colour cue is used")
    color_alignment_max_px: int = Field(20, ge=1, le=64, description="largest shift searched (px): a camera "
                                        "turning at 60 deg/s for 16 ms at fx 525")
    color_alignment_min_correlation: float = Field(
        0.1, ge=-1, le=1, description="the shift is measured (and applied) only when depth outlines and colour "
                                      "edges correlate at least this much at its peak")
    color_alignment_max_ambiguity: float = Field(
        0.8, gt=0, le=1, description="... and when the next best shift's correlation above the median is at most "
                                     "this fraction of the peak's (a ratio test, as orb_ratio for image matches)")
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
    # tests/unit/core/test_registration_corroboration.py): wrong poses that fit a partial view
    # reached an overlap of 0.36; right ones went down to 0.2
    confident_overlap: float = Field(
        0.5, ge=0, le=1,
        description="below this overlap one method's estimate is not enough: two independent methods "
                    "(init, fgr, image) must reach the same pose after refinement (a flat target cannot "
                    "be corroborated: its geometry is unreliable, so below this it fails)")
    corroboration_fgr_retries: int = Field(4, ge=0, description="extra FGR seeds tried while a low-overlap "
                                                                  "estimate has no corroboration")
    agree_distance_factor: float = Field(
        2.0, gt=0, description="two refined estimates agree when they move the source points by at most "
                               "this x the finest voxel (RMS)")
    min_color_coverage: float = Field(
        0.2, ge=0, le=1,
        description="coloured: fraction of target points with a source point within the finest distance "
                    "AND a colour within color_tolerance; below -> failed (e.g. the floor slid onto the "
                    "scene)")
    min_color_agreement: float = Field(
        0.5, ge=0, le=1,
        description="colour check fails only when color_coverage is also below this x the geometric "
                    "coverage (a real camera's exposure changes; a wide baseline shrinks the overlap, not "
                    "the agreement)")
    color_tolerance: float = Field(0.15, gt=0,
                                   description="RGB distance (colours in [0, 1]) of a colour match")
    min_color_correlation: float = Field(
        0.3, ge=-1, le=1,
        description="... and only when the intensity correlation over the overlap is also below this (a "
                    "change of exposure or white balance keeps the pattern, a floor slid onto the scene "
                    "does not)")
    fitness_collapse_ratio: float = Field(
        0.5, ge=0, le=1, description="finest fitness below this x coarsest fitness -> failed")
    # measured weakest normalised eigenvalues: planes of one colour (with or without a small
    # dot) 0.0003-0.0013, printed planes (simulated A.3 with its sensor noise) 0.0037-0.005 and
    # more, structured scenes far higher: 2e-3 keeps a factor of about 2 to each side
    degenerate_eigenvalue: float = Field(2e-3, ge=0, description="normalised information eigenvalue "
                                                                  "below this -> that direction is weak "
                                                                  "(degenerate)")
    flat_refine_eigenvalue: float = Field(6e-3, ge=0, description="a flat target registered from its image: "
                                          "directions whose normalised information is below this keep the "
                                          "image estimate during the final ICP (colour alone would let them "
                                          "slide)")
    color_information_weight: float = Field(4.0, ge=0, description="weight of the colour part of the "
                                                                    "normalised information (degeneracy "
                                                                    "test)")
    # real sensors: depth noise and the predicted error bound (mmpa_bt.registration.uncertainty)
    depth_noise_per_m2: float = Field(
        0.0016, ge=0,
        description="depth noise sigma = this x z^2 (m, z in m): Kinect-class structured light, about 4 cm at "
                    "5 m (Khoshelham and Elberink 2012; Nguyen et al. 2012 fit 0.0012 + 0.0019 (z - 0.4)^2); "
                    "overlap counts a point within max(correspondence distance, noise_sigmas x sigma(z)), so "
                    "far, noisy points still count as seen; at a wrist camera's 0.3-0.8 m the term is below "
                    "the correspondence distance and changes nothing")
    noise_sigmas: float = Field(3.0, ge=0, description="see depth_noise_per_m2")
    uncertainty_iterations: int = Field(6, gt=0, description="iterations of the re-estimate with the other "
                                                              "cue (colour / geometry) at the finest level")
    # chosen from a first look at fr1_desk / fr3_teddy pairs, before the full real suite ran; that
    # suite (mmpa bench registration --suite real, "calibration") reports how many actual errors
    # fall inside (0.96 of E_t, 0.95 of E_R over 130 real pairs) and the leave-one-sequence-out fits
    uncertainty_floor_t_m: float = Field(
        0.0125, ge=0, description="predicted 95 % translation bound = this + uncertainty_scale_t x raw "
                                   "uncertainty (m): the part no cue of one capture sees (sensor timing, "
                                   "calibration; on the real suites also the ground truth's own error)")
    uncertainty_scale_t: float = Field(1.5, gt=0, description="see uncertainty_floor_t_m")
    uncertainty_floor_R: float = Field(0.02, ge=0, description="the same for rotation (E_R)")
    uncertainty_scale_R: float = Field(1.5, gt=0, description="see uncertainty_floor_R")
    cross_check_min_deg: float = Field(
        2.0, ge=0, description="an estimate that is more than a small correction of the given guess (this "
                               "rotation, or cross_check_min_m) is re-estimated by the image stage too, refined "
                               "through the levels, and their disagreement counts in the bound: on real "
                               "scenes a far wall and a near object let FGR + ICP settle 5-10 cm off with a high "
                               "fitness (fr3/teddy at 5-10 deg) where the image estimate stays right")
    cross_check_min_m: float = Field(0.02, ge=0, description="see cross_check_min_deg")
    max_error_t_m: float = Field(
        0.04, gt=0, description="a predicted translation bound (E_t of T_target_source, m) above this -> "
                                "failed ('uncertain'): 20 % under the 5 cm that counts as a wrong estimate")
    max_error_R: float = Field(0.08, gt=0, description="the same for rotation (E_R, 0.1 counts as wrong)")
    # when the image estimate and FGR + ICP disagree so much that the bound refuses, the target's own
    # image may still tell which is right (mmpa_bt.registration.reprojection). Fitted on fr3/teddy: the
    # right estimate's correlation was higher by 0.06-0.13 on the six refused pairs (half the smallest
    # gap); checked on fr1/desk, fr1/plant and the simulated suites, which were not used to fit it
    arbitration_min_correlation_gain: float = Field(
        0.03, gt=0, description="of two disagreeing estimates, one wins when its intensity correlation in the "
                                "target's image is higher by at least this ...")
    arbitration_max_agreement_loss: float = Field(
        0.02, ge=0, description="... and its depth agreement there lower by at most this; the loser's "
                                "disagreement then no longer counts in the bound")
    reprojection_view_width: int = Field(320, gt=0, description="the target's image for the check above is "
                                                                 "downsampled to at most this width (pixels)")
    reprojection_max_points: int = Field(20000, gt=0, description="source points projected for the check "
                                                                   "(seeded sample)")
    seed: int = 0

    @model_validator(mode="after")
    def _check_levels(self) -> RegistrationConfig:
        f = self.level_factors
        if any(b > a for a, b in zip(f, f[1:])):
            raise ValueError(f"level_factors must go coarse to fine (non-increasing), got {f}")
        if not (len(self.level_iterations) == len(self.level_max_points) == len(f)):
            raise ValueError("level_factors, level_iterations and level_max_points must have the same "
                             "length")
        if any(v <= 0 for v in f) or any(v <= 0 for v in self.level_iterations + self.level_max_points):
            raise ValueError("level factors, iterations and point caps must be positive")
        return self

    def icp_distance(self, voxel_m: float) -> float:
        """ICP correspondence distance (m) at a level of voxel ``voxel_m`` (m)."""
        return self.icp_distance_factor * voxel_m

    def overlap_distance(self, voxel_m: float, z_m: np.ndarray) -> np.ndarray:
        """Per point: the distance (m) within which a point of depth ``z_m`` (m, its own camera)
        counts as overlapping at a level of voxel ``voxel_m``: the correspondence distance, or
        ``noise_sigmas`` x the depth noise where that is larger."""
        return np.maximum(self.icp_distance(voxel_m),
                          self.noise_sigmas * self.depth_noise_per_m2 * np.square(np.asarray(z_m, dtype=float)))


def config_or_default(config: Any) -> RegistrationConfig:
    """``config``, or the defaults when it is None; ``ValueError`` when it is no RegistrationConfig."""
    cfg = config if config is not None else RegistrationConfig()
    if not isinstance(cfg, RegistrationConfig):
        raise ValueError(f"config: expected RegistrationConfig, got {type(cfg).__name__}")
    return cfg
