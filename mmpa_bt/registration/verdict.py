"""Stage ``verdict``: is the final estimate trustworthy, and does the view constrain all 6 DoF?

In order, an estimate fails on: too little overlap (the larger of fitness and target coverage
below ``min_fitness``); a flat target below ``confident_overlap`` (its geometry cannot
corroborate the image estimate); colours that disagree (coverage, agreement and intensity
correlation all too low: a floor slid onto the scene); fitness collapsing from the coarsest
to the finest level; a flat target not registered from its image; a degenerate view (the
normalised information has eigenvalues below ``degenerate_eigenvalue``; ``weak_directions``
named in the target camera frame). Transforms are ``T_target_source`` (metres).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mmpa_bt.registration.candidate import Method
from mmpa_bt.registration.config import RegistrationConfig
from mmpa_bt.registration.icp import analyse_constraints, evaluate
from mmpa_bt.registration.measure import Measurement, Measurer, score_index
from mmpa_bt.registration.prepare import PreparedReference
from mmpa_bt.registration.result import PoseUncertainty
from mmpa_bt.registration.source import Source
from mmpa_bt.registration.uncertainty import pose_uncertainty

__all__ = ["Verdict", "verdict", "judge", "uncertain"]


@dataclass
class Verdict:
    """The judgement of an estimate: ``failure`` (None: trusted), its ``measurement``, the
    normalised information's ``eigenvalues`` and, when ``degenerate``, the ``weak_directions``."""

    failure: str | None
    measurement: Measurement
    colored: bool
    eigenvalues: np.ndarray
    degenerate: bool = False
    weak_directions: list[str] = field(default_factory=list)
    uncertainty: PoseUncertainty | None = None

    def result_fields(self) -> dict[str, Any]:
        """The fields of :class:`~mmpa_bt.registration.result.RegistrationResult` it decides."""
        m = self.measurement
        fields: dict[str, Any] = dict(
            fitness=m.fitness, inlier_rmse=m.inlier_rmse, target_coverage=m.coverage,
            color_coverage=m.color_coverage, color_correlation=m.color_correlation if self.colored else None,
            eigenvalues=self.eigenvalues, uncertainty=self.uncertainty)
        if self.degenerate:
            fields.update(degenerate=True, weak_directions=self.weak_directions)
        return fields


def judge(m: Measurement, cfg: RegistrationConfig, *, planar: bool, coarse_fitness: float,
          fine_distance_m: float, coarse_voxel_m: float, fine_voxel_m: float) -> str | None:
    """The overlap, colour and scale checks of a measured estimate: the failure text, or None.

    ``coarse_fitness``: the fitness at the coarsest level (voxel ``coarse_voxel_m``, m);
    ``fine_distance_m``: the finest correspondence distance; ``fine_voxel_m`` the finest voxel."""
    fitness, rmse, coverage, color_coverage, color_corr = m
    overlap = max(fitness, coverage)
    if overlap < cfg.min_fitness:
        return (f"low overlap: fitness {fitness:.3f} and target coverage {coverage:.3f} < min_fitness "
                f"{cfg.min_fitness:.3f} (inlier rmse {rmse * 1000:.1f} mm within "
                f"{fine_distance_m * 1000:.1f} mm)")
    if planar and overlap < cfg.confident_overlap:
        return (f"low overlap on a flat target: {overlap:.3f} < confident_overlap "
                f"{cfg.confident_overlap:.2f} (its geometry cannot corroborate the image estimate)")
    if (color_coverage is not None and color_coverage < cfg.min_color_coverage
            and color_coverage < cfg.min_color_agreement * coverage
            and color_corr < cfg.min_color_correlation):
        return (f"colours disagree: only {color_coverage:.3f} of the target matches in colour "
                f"(< min_color_coverage {cfg.min_color_coverage:.3f}; geometric coverage {coverage:.3f}, "
                f"agreement {color_coverage / max(coverage, 1e-9):.2f} < {cfg.min_color_agreement:.2f}, "
                f"intensity correlation {color_corr:.2f} < {cfg.min_color_correlation:.2f})")
    if coarse_fitness > 0 and fitness < cfg.fitness_collapse_ratio * coarse_fitness:
        return (f"fitness collapsed between scales: {coarse_fitness:.3f} at {coarse_voxel_m * 1000:.1f} mm "
                f"-> {fitness:.3f} at {fine_voxel_m * 1000:.1f} mm")
    return None


def verdict(T: np.ndarray, method: Method, src: Source, ref: PreparedReference, cfg: RegistrationConfig,
            measurer: Measurer, *, planar: bool, image_ok: bool,
            cross: tuple[str, np.ndarray] | None = None) -> Verdict:
    """Judge the final estimate ``T`` reached from ``method`` (see the module docstring).

    ``planar``: the target is flat; ``image_ok``: the image stage was available; ``cross``: an
    independent method's refined estimate (see :func:`~.uncertainty.pose_uncertainty`)."""
    colored = src.colored
    coarse = ref.levels[0]
    coarse_fitness = evaluate(src.levels[0], coarse, T, cfg.icp_distance(coarse.voxel_m))[0]
    i = score_index(ref)
    geo = (src.levels[i], ref.levels[i], cfg.icp_distance(ref.levels[i].voxel_m))
    fine_d = cfg.icp_distance(ref.fine.voxel_m)
    m = measurer(T)
    cons = analyse_constraints(geo, (src.fine, ref.fine, fine_d) if colored else None, T,
                               cfg.color_information_weight, cfg.degenerate_eigenvalue)
    failure = judge(m, cfg, planar=planar, coarse_fitness=coarse_fitness, fine_distance_m=fine_d,
                    coarse_voxel_m=coarse.voxel_m, fine_voxel_m=ref.fine.voxel_m)
    if failure is not None:
        return Verdict(failure, m, colored, cons.eigenvalues)
    if planar and method is not Method.IMAGE and not cons.degenerate:
        # colour alone constrains the in-plane pose, but coloured ICP from a geometric or guessed
        # start cannot be verified there (paper, scene A.3): without the image stage, not trusted
        geometric = analyse_constraints(geo, None, T, 0.0, cfg.degenerate_eigenvalue)
        why = "image stage unavailable" if not image_ok else "image stage found no estimate"
        return Verdict("degenerate: flat target and " + why + "; the geometry does not constrain "
                       + "; ".join(geometric.weak_directions), m, colored, cons.eigenvalues, degenerate=True,
                       weak_directions=geometric.weak_directions)
    if cons.degenerate:
        return Verdict("degenerate: the view does not constrain " + "; ".join(cons.weak_directions)
                       + f" (normalised information eigenvalues < {cfg.degenerate_eigenvalue:g})",
                       m, colored, cons.eigenvalues, degenerate=True, weak_directions=cons.weak_directions)
    # the finest level ended coloured (see refine.refine_levels): the other cue is geometry
    final_colored = colored and not (planar and method is Method.IMAGE) and (planar or cfg.fine_colored)
    u = pose_uncertainty(src, ref, cfg, T, final_colored, cross)
    return Verdict(uncertain(u, cfg), m, colored, cons.eigenvalues, uncertainty=u)


def uncertain(u: PoseUncertainty, cfg: RegistrationConfig) -> str | None:
    """The failure text when the predicted bound exceeds ``max_error_t_m`` or ``max_error_R``, or None."""
    if u.bound_t_m <= cfg.max_error_t_m and u.bound_R <= cfg.max_error_R:
        return None
    return (f"uncertain: predicted error bound {u.bound_t_m * 1000:.1f} mm / E_R {u.bound_R:.3f} exceeds "
            f"max_error_t_m {cfg.max_error_t_m * 1000:.0f} mm / max_error_R {cfg.max_error_R:.2f} "
            f"(precision {u.sigma_t_m * 1000:.1f} mm / {u.sigma_R:.4f}; geometry and colour disagree by "
            f"{u.disagreement_t_m * 1000:.1f} mm / {u.disagreement_R:.4f}"
            + ("" if u.cross_checked_by is None else
               f"; the {u.cross_checked_by} estimate is {u.method_disagreement_t_m * 1000:.1f} mm / "
               f"{u.method_disagreement_R:.4f} away") + ")")
