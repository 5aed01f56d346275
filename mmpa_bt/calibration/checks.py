"""Checks of a hand-eye data set: named warnings and the errors that stop a calibration.

Warnings (``CalibrationWarning.code``): ``TOO_FEW_POSES`` (fewer usable poses than ``min_poses``),
``LOW_ROTATION`` (the largest rotation between two TCP poses is below ``min_rotation_deg``),
``ROTATION_AXES_NOT_SPREAD`` (the axes of the relative rotations lie near one line, so the
rotation about it is poorly determined), ``OUTLIER_POSE`` (a pose's RMS reprojection residual
after the refinement is above ``outlier_factor`` x the median and above ``outlier_min_px``),
``BOARD_NOT_DETECTED`` (a pose was skipped), ``METHODS_DISAGREE`` (an OpenCV method differs
from the refined value by more than 2 mm or 0.5 deg, or failed), ``HIGH_RESIDUAL`` (the RMS
reprojection residual after the refinement is above 0.5 px: the model does not explain the
data), ``VIEWS_UNREACHABLE`` (fewer views than asked for could be planned),
``DEPTH_EDGES_UNUSABLE`` (the colour image's misalignment against depth was asked for, but the
board's outer edge was not found often enough in depth: the colour frame is calibrated).

Errors (``HandEyeCalibrationError.code``): ``NOT_ENOUGH_POSES`` (fewer than 3 usable poses),
``DEGENERATE_ROTATIONS`` (no two relative rotations with axes apart: the hand-eye is not
determined), ``REFINEMENT_FAILED``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from mmpa_bt.errors import MmpaError

__all__ = [
    "MIN_POSES_RECOMMENDED",
    "MIN_ROTATION_DEG",
    "HandEyeCalibrationError",
    "RotationDiversity",
    "CalibrationWarning",
    "rotation_diversity",
    "diversity_warnings",
]

#: fewer usable poses than this: ``TOO_FEW_POSES``
MIN_POSES_RECOMMENDED = 10
#: largest pairwise TCP rotation below this (deg): ``LOW_ROTATION``
MIN_ROTATION_DEG = 30.0
#: second / first eigenvalue of the rotation axes' scatter below this: ``ROTATION_AXES_NOT_SPREAD``
MIN_AXIS_SPREAD = 0.05
#: below this (deg) a relative rotation has no usable axis
_AXIS_MIN_ANGLE_DEG = 2.0


class HandEyeCalibrationError(MmpaError, RuntimeError):
    """The hand-eye calibration cannot give a value; ``code`` names why (module doc)."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


@dataclass(frozen=True)
class CalibrationWarning:
    """A named warning (``code``, module doc) with its message; ``pose`` when it is about one pose."""

    code: str
    message: str
    pose: int | None = None

    def to_dict(self) -> dict[str, object]:
        return {"code": self.code, "message": self.message, "pose": self.pose}


@dataclass(frozen=True)
class RotationDiversity:
    """How varied the TCP orientations are: the largest rotation between two of them (deg) and
    the spread of the relative rotations' axes (second / first eigenvalue of their scatter:
    0 = all parallel, 1 = spread in at least a plane)."""

    max_pairwise_deg: float
    axis_spread: float
    n_axes: int


def rotation_diversity(T_base_tcp: list[np.ndarray] | np.ndarray) -> RotationDiversity:
    """Rotation diversity of TCP poses (4x4 each, any common frame)."""
    R = Rotation.from_matrix(np.stack([np.asarray(T)[:3, :3] for T in T_base_tcp]))
    n = len(R)
    max_deg = 0.0
    axes = []
    for i in range(n - 1):
        rv = (R[i].inv() * R[i + 1:]).as_rotvec()
        ang = np.degrees(np.linalg.norm(rv, axis=1))
        max_deg = max(max_deg, float(ang.max()))
        keep = ang > _AXIS_MIN_ANGLE_DEG
        if np.any(keep):
            # the axis in the tcp frame of pose i, mapped to the base frame (a common frame)
            axes.append(R[i].apply(rv[keep] / np.linalg.norm(rv[keep], axis=1, keepdims=True)))
    if not axes:
        return RotationDiversity(max_deg, 0.0, 0)
    A = np.concatenate(axes)
    ev = np.sort(np.linalg.eigvalsh(A.T @ A / len(A)))[::-1]
    spread = float(ev[1] / ev[0]) if ev[0] > 0 else 0.0
    return RotationDiversity(max_deg, spread, len(A))


def diversity_warnings(n_poses: int, diversity: RotationDiversity, min_poses: int = MIN_POSES_RECOMMENDED,
                       min_rotation_deg: float = MIN_ROTATION_DEG) -> list[CalibrationWarning]:
    """``TOO_FEW_POSES``, ``LOW_ROTATION``, ``ROTATION_AXES_NOT_SPREAD`` where they apply; raises
    ``HandEyeCalibrationError`` (``NOT_ENOUGH_POSES``, ``DEGENERATE_ROTATIONS``) where the hand-eye
    is not determined at all."""
    if n_poses < 3:
        raise HandEyeCalibrationError("NOT_ENOUGH_POSES", f"{n_poses} usable pose(s): a hand-eye needs at least 3 "
                                                          f"(recommended {min_poses} or more)")
    if diversity.n_axes < 2 or diversity.axis_spread < 1e-4:
        raise HandEyeCalibrationError("DEGENERATE_ROTATIONS",
                                      f"the TCP rotations between poses are all about one axis or too small "
                                      f"(largest {diversity.max_pairwise_deg:.1f} deg, axis spread "
                                      f"{diversity.axis_spread:.2g}): tilt the camera about two different axes")
    out: list[CalibrationWarning] = []
    if n_poses < min_poses:
        out.append(CalibrationWarning("TOO_FEW_POSES", f"{n_poses} usable poses, fewer than the {min_poses} recommended"))
    if diversity.max_pairwise_deg < min_rotation_deg:
        out.append(CalibrationWarning("LOW_ROTATION", f"the largest rotation between two poses is {diversity.max_pairwise_deg:.1f} "
                                           f"deg (< {min_rotation_deg:g} deg): the translation is poorly determined"))
    if diversity.axis_spread < MIN_AXIS_SPREAD:
        out.append(CalibrationWarning("ROTATION_AXES_NOT_SPREAD", f"the rotation axes between poses lie near one line (spread "
                                                       f"{diversity.axis_spread:.3f} < {MIN_AXIS_SPREAD:g})"))
    return out
