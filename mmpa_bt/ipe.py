"""IPE math (paper eq. 11-20): camera offset from registration, base-offset update,
next sampling pose, the search views, the plausibility bound and the convergence test
against alpha.

Frames (DESIGN.md §3): index 0 is the teaching stage, k the k-th IPE iteration.
``T_base_camera_0`` is the taught sampling camera pose in the taught arm-base frame B_0;
``T_base_camera_k`` is the camera pose at iteration k in the current arm-base frame B_k
(from FK of the arm's measured joints and the hand-eye ``T_tcp_camera``).

- Base offset ``dT_B``: ``p_base_k = dT_B @ p_base_0`` (the paper's Delta R_B, Delta t_B, eq. 14).
- Camera offset ``dT_C``: ``p_cam_k = dT_C @ p_cam_0`` (the paper's Delta R_C, Delta t_C, eq. 13).

No I/O here: the behaviour that runs IPE (``behaviors.ipe``) moves the arm, captures,
registers and calls these functions.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial.transform import Rotation

from mmpa_bt.geometry import as_rigid, inv_T, make_T, rotation_angle_deg, translation_norm

__all__ = [
    "Alpha",
    "BaseOffsetBound",
    "camera_offset_from_registration",
    "update_base_offset",
    "update_base_offset_components",
    "next_sampling_T_base_camera",
    "next_sampling_T_base_tcp",
    "camera_offset_within",
    "search_yaw_views",
    "search_view_dT_B",
    "implausible_base_offset",
]

#: Tolerance for accepting a 4x4 as rigid (registration results are float64 but may have
#: accumulated round-off over many ICP iterations).
_RIGID_TOL = 1e-5


class Alpha(BaseModel):
    """IPE convergence threshold alpha on the camera offset dT_C: ``translation_m`` (m) and
    ``rotation_deg`` (deg), both > 0 and finite.

    Also the ``alpha`` parameter of the task tree's ``ipe`` node (``mmpa_bt.task.nodes.IPEParams``):
    strict (a quoted ``"0.002"`` or ``true`` is not a number), unknown keys forbidden, frozen.
    A bad value raises ``pydantic.ValidationError`` (a ``ValueError``) that names the field.
    """

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)

    translation_m: float = Field(default=0.002, gt=0)
    rotation_deg: float = Field(default=0.5, gt=0)


class BaseOffsetBound(Protocol):
    """The largest base offset an estimate may imply (``mmpa_bt.task.nodes.BaseOffsetLimits``):
    ``translation_m`` (m) and ``tilt_deg`` (deg, between the taught and the current base z axes)."""

    @property
    def translation_m(self) -> float: ...

    @property
    def tilt_deg(self) -> float: ...


def _check_T(T: np.ndarray, name: str) -> np.ndarray:
    return as_rigid(T, name, tol=_RIGID_TOL)


def camera_offset_from_registration(T_target_source: np.ndarray) -> np.ndarray:
    """``dT_C`` from a registration of the current capture (source, camera k frame) onto the
    taught reference (target, camera 0 frame): ``p_cam_0 = T_target_source @ p_cam_k``, so
    ``dT_C = inv(T_target_source)`` maps ``p_cam_0`` to ``p_cam_k``."""
    return inv_T(_check_T(T_target_source, "T_target_source"))


def update_base_offset(T_base_camera_k: np.ndarray, dT_C: np.ndarray, T_base_camera_0: np.ndarray) -> np.ndarray:
    """Paper eq. 19-20 in matrix form: ``dT_B = T_base_camera_k @ dT_C @ inv(T_base_camera_0)``.

    ``T_base_camera_k``: camera at iteration k in B_k; ``T_base_camera_0``: taught camera in B_0.
    Returns ``dT_B`` with ``p_base_k = dT_B @ p_base_0``.
    """
    T_k = _check_T(T_base_camera_k, "T_base_camera_k")
    dT_C = _check_T(dT_C, "dT_C")
    T_0 = _check_T(T_base_camera_0, "T_base_camera_0")
    return T_k @ dT_C @ inv_T(T_0)


def update_base_offset_components(
    R_base_camera_k: np.ndarray,
    t_base_camera_k: np.ndarray,
    dR_C: np.ndarray,
    dt_C: np.ndarray,
    R_base_camera_0: np.ndarray,
    t_base_camera_0: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Paper eq. 19 and 20 written out as in the paper (rotation 3x3, translation (3,) m):

    ``dR_B = R_k dR_C R_0^-1`` and ``dt_B = -R_k dR_C R_0^-1 t_0 + R_k dt_C + t_k``,
    with ``R_k, t_k`` = camera k in B_k (the paper's R^{C_k}_{B_k}, t^{C_k}_{B_k}) and
    ``R_0, t_0`` = camera 0 in B_0. Returns ``(dR_B, dt_B)``.
    """
    R_k = np.asarray(R_base_camera_k, dtype=float).reshape(3, 3)
    t_k = np.asarray(t_base_camera_k, dtype=float).reshape(3)
    dR = np.asarray(dR_C, dtype=float).reshape(3, 3)
    dt = np.asarray(dt_C, dtype=float).reshape(3)
    R_0 = np.asarray(R_base_camera_0, dtype=float).reshape(3, 3)
    t_0 = np.asarray(t_base_camera_0, dtype=float).reshape(3)
    for name, v in (("R_base_camera_k", R_k), ("t_base_camera_k", t_k), ("dR_C", dR), ("dt_C", dt),
                    ("R_base_camera_0", R_0), ("t_base_camera_0", t_0)):
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be finite")
    R_0_inv = np.linalg.inv(R_0)  # the paper's R^{C_o -1}_{B_o}
    dR_B = R_k @ dR @ R_0_inv
    dt_B = -R_k @ dR @ R_0_inv @ t_0 + R_k @ dt + t_k
    return dR_B, dt_B


def next_sampling_T_base_camera(dT_B: np.ndarray, T_base_camera_0: np.ndarray) -> np.ndarray:
    """Where the camera should be, in the current base frame B_k, to coincide in the world
    with the taught sampling camera pose: ``dT_B @ T_base_camera_0``."""
    return _check_T(dT_B, "dT_B") @ _check_T(T_base_camera_0, "T_base_camera_0")


def next_sampling_T_base_tcp(dT_B: np.ndarray, T_base_camera_0: np.ndarray, T_tcp_camera: np.ndarray) -> np.ndarray:
    """TCP goal (in B_k) that puts the camera at :func:`next_sampling_T_base_camera`:
    ``dT_B @ T_base_camera_0 @ inv(T_tcp_camera)``."""
    return next_sampling_T_base_camera(dT_B, T_base_camera_0) @ inv_T(_check_T(T_tcp_camera, "T_tcp_camera"))


def camera_offset_within(dT_C: np.ndarray, alpha: Alpha) -> bool:
    """True when the camera offset is below alpha: translation norm <= ``alpha.translation_m``
    AND rotation angle <= ``alpha.rotation_deg`` (both bounds inclusive)."""
    if not isinstance(alpha, Alpha):
        raise ValueError(f"alpha must be an Alpha, got {type(alpha).__name__}")
    dT_C = _check_T(dT_C, "dT_C")
    return translation_norm(dT_C) <= alpha.translation_m and rotation_angle_deg(dT_C) <= alpha.rotation_deg


def search_yaw_views(search_yaw_deg: Sequence[float]) -> list[float]:
    """The turns (deg, about the arm-base z axis) of the views IPE tries until it recognises
    the scene: the taught view ``0.0`` first, then each of ``search_yaw_deg`` in order."""
    return [0.0] + [float(a) for a in search_yaw_deg]


def search_view_dT_B(yaw_deg: float) -> np.ndarray:
    """The base offset a search view assumes: the taught base turned by ``yaw_deg`` (deg) about
    its z axis. A hypothesis of how far the base turned, not an estimate; at ``0.0`` it is the
    paper's assumption at k = 1 that the base parked where it was taught."""
    return make_T(Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix())


def implausible_base_offset(dT_B: np.ndarray, limits: BaseOffsetBound) -> str | None:
    """Why the base offset ``dT_B`` cannot be that of a parked ground vehicle, or None when it can.

    Implausible: the base ``translation_norm(dT_B)`` m from where it was taught beyond
    ``limits.translation_m``, or its z axis tilted against the taught one (angle from
    ``dT_B[2, 2]``) beyond ``limits.tilt_deg``. The message names the ``ipe`` node's
    ``max_base_offset`` parameter."""
    dT_B = np.asarray(dT_B, dtype=float)
    if dT_B.shape != (4, 4):
        raise ValueError(f"dT_B must be 4x4, got shape {dT_B.shape}")
    offset_m = translation_norm(dT_B)
    tilt_deg = float(np.degrees(np.arccos(np.clip(dT_B[2, 2], -1.0, 1.0))))
    if offset_m > limits.translation_m:
        return (f"implausible estimate: the base would be {offset_m:.3f} m from where it was taught "
                f"(max_base_offset.translation_m {limits.translation_m:g})")
    if tilt_deg > limits.tilt_deg:
        return (f"implausible estimate: the base would be tilted by {tilt_deg:.1f} deg against the taught "
                f"base (max_base_offset.tilt_deg {limits.tilt_deg:g})")
    return None
