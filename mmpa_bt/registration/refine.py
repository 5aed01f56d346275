"""A candidate refined by ICP: at the coarsest level (to score it), then through the remaining levels.

Every level is coloured point-to-plane ICP (:func:`~mmpa_bt.registration.icp.icp`) of the
source level onto the reference level of the same voxel, correspondences within
``icp_distance_factor`` voxels. The finest level is geometric only unless the target is flat or
``fine_colored`` is set. A flat target registered from its image is refined at the finest level
only, along the directions its geometry constrains (the in-plane pose stays the image
estimate's). Transforms are ``T_target_source`` (4x4, source -> target camera frame, metres).
"""

from __future__ import annotations

import numpy as np

from mmpa_bt.registration.candidate import Refined, Scored
from mmpa_bt.registration.config import RegistrationConfig
from mmpa_bt.registration.icp import icp
from mmpa_bt.registration.measure import score
from mmpa_bt.registration.prepare import PreparedReference
from mmpa_bt.registration.result import plain_message
from mmpa_bt.registration.source import Source

__all__ = ["coarse_refine", "refine_levels"]


def coarse_refine(T0: np.ndarray, src: Source, ref: PreparedReference, cfg: RegistrationConfig,
                  refine: bool = True) -> Scored | None:
    """Coarsest-level ICP from ``T0`` and the :func:`~mmpa_bt.registration.measure.score` of the
    outcome; None when ICP finds too few correspondences. ``refine=False``: ``T0`` scored as is."""
    if not refine:
        return Scored(T0, score(src, ref, cfg, T0))
    coarse = ref.levels[0]
    try:
        out = icp(src.levels[0], coarse, T0, cfg.icp_distance(coarse.voxel_m), cfg.level_iterations[0],
                  src.colored, cfg.lambda_geometric, cfg.coarse_tolerance, depth_noise_per_m2=cfg.depth_noise_per_m2)
    except RuntimeError:
        return None
    return Scored(out.T, score(src, ref, cfg, out.T))


def refine_levels(T0: np.ndarray, src: Source, ref: PreparedReference, cfg: RegistrationConfig, *,
                  planar: bool, flat_from_image: bool) -> Refined:
    """The remaining ICP levels from ``T0`` (a coarsely refined candidate): (T, 6x6 information
    at the last level, or None when it cannot be computed).

    ``planar``: the target is flat (colour at the finest level too); ``flat_from_image``: the
    candidate comes from the image stage on a flat target (finest level only, degeneracy-aware).
    ``RuntimeError`` naming the voxel of the level where ICP found too few correspondences."""
    T = T0
    information = None
    colored = src.colored
    for i in range(1, len(ref.levels)) if not flat_from_image else [len(ref.levels) - 1]:
        last = i == len(ref.levels) - 1
        use_color = colored and not flat_from_image and (not last or planar or cfg.fine_colored)
        lv = ref.levels[i]
        try:
            out = icp(src.levels[i], lv, T, cfg.icp_distance(lv.voxel_m), cfg.level_iterations[i], use_color,
                      cfg.lambda_geometric, cfg.icp_tolerance if last else cfg.coarse_tolerance,
                      weak_eigenvalue=cfg.flat_refine_eigenvalue if flat_from_image else None,
                      depth_noise_per_m2=cfg.depth_noise_per_m2)
        except RuntimeError as exc:
            raise RuntimeError(f"at voxel {lv.voxel_m * 1000:.1f} mm: {plain_message(exc)}") from None
        T, information = out.T, out.information
    if information is None:        # a single level: the system at the coarse estimate
        coarse = ref.levels[0]
        try:
            information = icp(src.levels[0], coarse, T, cfg.icp_distance(coarse.voxel_m), 1, colored,
                              cfg.lambda_geometric, cfg.icp_tolerance).information
        except RuntimeError:
            information = None
    return Refined(T, information)
