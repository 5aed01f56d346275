"""The outcome of :func:`~mmpa_bt.registration.pipeline.register` and how a stage reports a failure.

A registration that cannot be trusted is a result (``converged=False`` with a ``failure``
text), never an exception; inside the pipeline a stage raises :class:`StageFailed`, which
:func:`~mmpa_bt.registration.pipeline.register` turns into such a result.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["STAGES", "PoseUncertainty", "RegistrationResult", "StageFailed", "plain_message"]

#: the stages of :func:`~mmpa_bt.registration.pipeline.register`, in order (``RegistrationResult.stages``)
STAGES = ("prepare", "preprocess", "init", "global", "icp", "verdict")


@dataclass(frozen=True)
class PoseUncertainty:
    """How far the estimate may be from the truth, with its parts (:mod:`.uncertainty`).

    Translation terms are errors of ``T_target_source``'s translation (metres, the source camera
    origin in the target frame: E_t, paper eq. 24); rotation terms are in units of E_R (eq. 23,
    ``||I - R_gt R^T||_F``, about sqrt(2) x the angle in radians).
    ``sigma_*``: from the finest level's Gauss-Newton information and its residuals (the local
    precision); ``disagreement_*``: between the geometric estimate and a coloured re-estimate
    from it (two independent cues that a right pose satisfies both; 0 when colourless), or,
    when larger, ``method_disagreement_*``: between the estimate and the refined estimate of an
    independent method (``cross_checked_by``, e.g. ``"image"``; 0 when none was run);
    ``raw_*`` = sqrt(sigma^2 + disagreement^2); ``bound_*`` = ``uncertainty_floor_*`` +
    ``uncertainty_scale_*`` x raw: the predicted 95 % bound, calibrated on real sequences (see
    the config fields)."""

    sigma_t_m: float
    sigma_R: float
    disagreement_t_m: float
    disagreement_R: float
    raw_t_m: float
    raw_R: float
    bound_t_m: float
    bound_R: float
    method_disagreement_t_m: float = 0.0
    method_disagreement_R: float = 0.0
    cross_checked_by: str | None = None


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
    overlap. ``eigenvalues``: the normalised information's spectrum. ``uncertainty``: the
    predicted error bound of the estimate (None when there is no final estimate or it failed
    before the bound was computed); ``converged`` requires it within ``max_error_t_m`` and
    ``max_error_R``. ``arbitration``: when two methods' estimates disagreed beyond the bound and
    the target's image decided between them (:mod:`.reprojection`): the methods, their scores and
    the ``winner``; None otherwise. ``color_alignment``: the source's colour-to-depth shift
    (:class:`~mmpa_bt.registration.color_alignment.ColorAlignment` as a dict), None before it ran.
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
    uncertainty: PoseUncertainty | None = None
    arbitration: dict[str, Any] | None = None
    color_alignment: dict[str, Any] | None = None


class StageFailed(Exception):
    """A stage cannot go on: ``failure`` says why; ``T_target_source`` is the estimate so far (or None)."""

    def __init__(self, failure: str, T_target_source: np.ndarray | None = None) -> None:
        super().__init__(failure)
        self.failure = failure
        self.T_target_source = T_target_source


def plain_message(exc: BaseException) -> str:
    """An exception's text without terminal colour codes (Open3D colours its messages)."""
    return re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip()
