"""Hand-eye from TCP poses and board observations: OpenCV's methods, then a joint refinement.

Eye in hand: the camera rides on the TCP, the board stands still in the arm-base frame.
For pose i with ``A_i = T_base_tcp`` (what the arm reports) and ``B_i = T_camera_board``
(the board seen by the camera), ``A_i @ X @ B_i = Y`` with ``X = T_tcp_camera`` and
``Y = T_base_board``.

1. ``cv2.calibrateHandEye`` with each of ``METHODS`` (TSAI, PARK, HORAUD, ANDREFF,
   DANIILIDIS) gives an ``X``; its ``Y`` is the mean of ``A_i X B_i``; each is scored by its
   RMS reprojection error over every corner of every pose.
2. The best one starts a joint refinement (``scipy.optimize.least_squares``) of the
   reprojection error of every corner over ``X`` and ``Y`` (12 parameters: a rotation vector
   and a translation applied on the right of each, i.e. in the camera / board frame).
   Its covariance is ``s^2 (J^T J)^-1`` with ``s^2`` the residual variance; the 1-sigma of X
   is given as translation (mm, tcp frame axes) and rotation (deg, about the camera axes).
   It assumes independent corner errors, so it is a lower bound when errors are correlated
   within a frame (lighting, a lens error). Optionally the camera's intrinsics and radial
   distortion are refined with it (6 more parameters), for a lens the frames do not describe,
   and the arm's gravity compliance and the base's sway (5 more, mmpa_bt.calibration.arm_flex):
   what makes the reported TCP poses differ from view to view from where the camera was.

Units: metres, degrees in the reports, pixels for residuals.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from mmpa_bt.calibration.arm_flex import ArmFlexModel
from mmpa_bt.calibration.checks import CalibrationWarning, HandEyeCalibrationError
from mmpa_bt.calibration.detect import BoardObservation, project
from mmpa_bt.geometry import inv_T, make_T, rotation_angle_deg, xyzrpy_from_T
from mmpa_bt.rgbd import Intrinsics

__all__ = ["METHODS", "HandEyeSolution", "MethodResult", "mean_T_base_board", "opencv_hand_eye", "solve_hand_eye"]

#: OpenCV's hand-eye methods by name (cv2.CALIB_HAND_EYE_<NAME>)
METHODS: tuple[str, ...] = ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS")
#: OpenCV methods further than this from the refined value: ``METHODS_DISAGREE``
DISAGREE_MM = 2.0
DISAGREE_DEG = 0.5
#: an overall RMS residual above this (px): ``HIGH_RESIDUAL``
HIGH_RESIDUAL_PX = 0.5
#: a pose whose RMS residual exceeds OUTLIER_FACTOR x the median and OUTLIER_MIN_PX: ``OUTLIER_POSE``
OUTLIER_FACTOR = 3.0
OUTLIER_MIN_PX = 0.5


@dataclass(frozen=True)
class MethodResult:
    """One OpenCV method's ``T_tcp_camera`` (None when it failed, with ``error``) and its RMS
    reprojection error (px) with its own ``T_base_board``."""

    name: str
    T_tcp_camera: np.ndarray | None
    rms_px: float | None
    error: str | None = None


@dataclass
class HandEyeSolution:
    """The refined hand-eye and its board pose, their 1-sigma, and per-pose residuals.

    ``sigma_translation_mm`` / ``sigma_rotation_deg``: (3,) 1-sigma of X's translation along the
    tcp axes and of its rotation about the camera axes; ``pose_rms_px`` (n,) the RMS residual of
    each pose, ``rms_px`` over all corners; ``lens`` the refined [fx, fy, cx, cy, k1, k2] when the
    intrinsics were refined too; ``flex_gains`` the refined compliance and sway gains (rad / N m,
    mmpa_bt.calibration.arm_flex) when they were."""

    T_tcp_camera: np.ndarray
    T_base_board: np.ndarray
    sigma_translation_mm: np.ndarray
    sigma_rotation_deg: np.ndarray
    rms_px: float
    pose_rms_px: np.ndarray
    methods: list[MethodResult]
    start_method: str
    warnings: list[CalibrationWarning] = field(default_factory=list)
    lens: list[float] | None = None
    flex_gains: list[float] | None = None

    @property
    def uncertainty_mm(self) -> float:
        """1-sigma length of the translation error (mm): the root of the trace of its covariance."""
        return float(np.linalg.norm(self.sigma_translation_mm))

    @property
    def uncertainty_deg(self) -> float:
        """1-sigma of the rotation error (deg)."""
        return float(np.linalg.norm(self.sigma_rotation_deg))


def _rt(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3].reshape(3, 1))


def opencv_hand_eye(T_base_tcp: list[np.ndarray], T_camera_board: list[np.ndarray], method: str) -> np.ndarray:
    """``T_tcp_camera`` by ``cv2.calibrateHandEye`` with ``method`` (a name of METHODS)."""
    import cv2

    if method not in METHODS:
        raise ValueError(f"unknown hand-eye method {method!r}; known: {', '.join(METHODS)}")
    Ra, ta = zip(*(_rt(A) for A in T_base_tcp))
    Rb, tb = zip(*(_rt(B) for B in T_camera_board))
    R, t = cv2.calibrateHandEye(list(Ra), list(ta), list(Rb), list(tb), method=getattr(cv2, f"CALIB_HAND_EYE_{method}"))
    T = make_T(np.asarray(R, dtype=float), np.asarray(t, dtype=float).reshape(3))
    if not np.all(np.isfinite(T)) or abs(np.linalg.det(T[:3, :3]) - 1.0) > 1e-3:
        raise HandEyeCalibrationError("REFINEMENT_FAILED", f"cv2.calibrateHandEye ({method}) returned no rotation")
    return T


def mean_T_base_board(T_base_tcp: list[np.ndarray], T_camera_board: list[np.ndarray], X: np.ndarray) -> np.ndarray:
    """The board pose ``Y`` in the arm base that ``X`` implies: the mean of ``A_i X B_i``."""
    Ys = np.stack([A @ X @ B for A, B in zip(T_base_tcp, T_camera_board)])
    R = Rotation.from_matrix(Ys[:, :3, :3]).mean().as_matrix()
    return make_T(R, Ys[:, :3, 3].mean(axis=0))


def _project_lens(lens: np.ndarray, T_camera_board: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Pixels of board points through ``lens`` = [fx, fy, cx, cy, k1, k2] (radial distortion)."""
    p = P @ T_camera_board[:3, :3].T + T_camera_board[:3, 3]
    x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    r2 = x * x + y * y
    f = 1.0 + lens[4] * r2 + lens[5] * r2 * r2
    return np.stack([lens[0] * x * f + lens[2], lens[1] * y * f + lens[3]], axis=1)


def _residuals(X: np.ndarray, Y: np.ndarray, A: list[np.ndarray], obs: list[BoardObservation], K: Intrinsics,
               lens: np.ndarray | None = None) -> list[np.ndarray]:
    """Per pose (n_i, 2) pixel residuals (predicted - detected), through ``K`` or ``lens``."""
    out = []
    iX = inv_T(X)
    for Ai, o in zip(A, obs):
        T_camera_board = iX @ inv_T(Ai) @ Y
        pred = project(K, T_camera_board, o.object_points) if lens is None else _project_lens(lens, T_camera_board,
                                                                                                o.object_points)
        out.append(pred - o.image_points)
    return out


def _rms(res: list[np.ndarray]) -> float:
    r = np.concatenate(res)
    return float(np.sqrt(np.mean(np.sum(r * r, axis=1))))


def _perturb(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return T @ make_T(Rotation.from_rotvec(p[:3]).as_matrix(), p[3:])


def solve_hand_eye(T_base_tcp: list[np.ndarray], observations: list[BoardObservation], K: Intrinsics,
                   methods: tuple[str, ...] | list[str] = METHODS, refine_intrinsics: bool = False,
                   flex: ArmFlexModel | None = None) -> HandEyeSolution:
    """Hand-eye of poses ``T_base_tcp`` (4x4 each, as the arm reports them) and their board
    observations (same order): OpenCV's ``methods`` compared, the best refined (module doc).
    ``refine_intrinsics`` also refines the camera's [fx, fy, cx, cy] and radial distortion k1, k2
    (starting from ``K`` and none) with the same residuals: for a lens the frames' intrinsics do
    not describe (the board poses of the methods still use ``K``). ``flex`` (the same poses' joints)
    also refines the arm's gravity compliance and the base's sway (mmpa_bt.calibration.arm_flex):
    the poses are then ``flex.poses(gains)``, ``T_base_tcp`` only starts OpenCV's methods.
    Raises ``HandEyeCalibrationError`` (``NOT_ENOUGH_POSES`` below 3 poses, ``REFINEMENT_FAILED``
    when every method fails or the refinement is singular)."""
    from scipy.optimize import least_squares

    if len(T_base_tcp) != len(observations):
        raise ValueError(f"{len(T_base_tcp)} TCP poses but {len(observations)} observations")
    if len(observations) < 3:
        raise HandEyeCalibrationError("NOT_ENOUGH_POSES", f"{len(observations)} usable pose(s): at least 3 are needed")
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise ValueError(f"hand-eye methods: unknown {', '.join(unknown) or '(none given)'}; known: {', '.join(METHODS)}")
    if flex is not None and len(flex.q) != len(T_base_tcp):
        raise ValueError(f"flex: {len(flex.q)} poses' joints for {len(T_base_tcp)} poses")
    A = [np.asarray(T, dtype=float) for T in T_base_tcp]
    B = [o.T_camera_board for o in observations]
    results: list[MethodResult] = []
    for m in methods:
        try:
            X = opencv_hand_eye(A, B, m)
            Y = mean_T_base_board(A, B, X)
            results.append(MethodResult(m, X, _rms(_residuals(X, Y, A, observations, K))))
        except Exception as exc:   # HandEyeCalibrationError, or cv2.error for a degenerate set
            results.append(MethodResult(m, None, None, error=str(exc).strip().splitlines()[-1][:200]))
    ok = [r for r in results if r.T_tcp_camera is not None and np.isfinite(r.rms_px)]
    if not ok:
        raise HandEyeCalibrationError("REFINEMENT_FAILED", "every hand-eye method failed: "
                                      + "; ".join(f"{r.name}: {r.error}" for r in results))
    start = min(ok, key=lambda r: r.rms_px)
    X0 = start.T_tcp_camera
    Y0 = mean_T_base_board(A, B, X0)

    lens0 = np.array([K.fx, K.fy, K.cx, K.cy, 0.0, 0.0])
    n_lens = 6 if refine_intrinsics else 0
    n_flex = flex.n_params if flex is not None else 0
    n_par = 12 + n_lens + n_flex

    def lens_of(p: np.ndarray) -> np.ndarray | None:
        return lens0 + p[12:12 + n_lens] if refine_intrinsics else None

    def poses_of(p: np.ndarray) -> list[np.ndarray]:
        return flex.poses(p[12 + n_lens:]) if flex is not None else A

    def fun(p: np.ndarray) -> np.ndarray:
        return np.concatenate(_residuals(_perturb(X0, p[:6]), _perturb(Y0, p[6:12]), poses_of(p), observations, K,
                                         lens_of(p))).ravel()

    scale = np.concatenate([[1e-3] * 12, [1.0, 1.0, 1.0, 1.0, 1e-3, 1e-3][:n_lens],
                            flex.scale if flex is not None else []])
    sol = least_squares(fun, np.zeros(n_par), method="lm", x_scale=scale)
    if not sol.success and sol.status <= 0:
        raise HandEyeCalibrationError("REFINEMENT_FAILED", f"the joint refinement did not converge: {sol.message}")
    X = _perturb(X0, sol.x[:6])
    Y = _perturb(Y0, sol.x[6:12])
    lens = lens_of(sol.x)
    A = poses_of(sol.x)
    J = sol.jac
    m_res, n_par = J.shape
    dof = max(m_res - n_par, 1)
    s2 = float(np.sum(sol.fun ** 2)) / dof
    JtJ = J.T @ J
    Js = J * scale[None, :]          # the parameters in their own units (rad, m, px, rad / N m ...)
    if np.linalg.cond(Js.T @ Js) > 1e14:
        raise HandEyeCalibrationError("DEGENERATE_ROTATIONS", "the refinement is singular: the poses do not determine "
                                                              "the hand-eye (vary the camera's orientation about two axes)")
    cov = s2 * np.linalg.inv(JtJ)
    # X = X0 Exp(w, v): translation t = t0 + R0 v (tcp axes), rotation about the camera axes
    R0 = X0[:3, :3]
    cov_t = R0 @ cov[3:6, 3:6] @ R0.T
    sig_t_mm = np.sqrt(np.clip(np.diag(cov_t), 0, None)) * 1000.0
    sig_r_deg = np.degrees(np.sqrt(np.clip(np.diag(cov[:3, :3]), 0, None)))
    res = _residuals(X, Y, A, observations, K, lens)
    pose_rms = np.array([float(np.sqrt(np.mean(np.sum(r * r, axis=1)))) for r in res])
    sol_out = HandEyeSolution(T_tcp_camera=X, T_base_board=Y, sigma_translation_mm=sig_t_mm, sigma_rotation_deg=sig_r_deg,
                              rms_px=_rms(res), pose_rms_px=pose_rms, methods=results, start_method=start.name,
                              lens=None if lens is None else lens.tolist(),
                              flex_gains=None if flex is None else sol.x[12 + n_lens:].tolist())
    extra = [w for w, on in (("the refined lens", refine_intrinsics), ("the arm flex", flex is not None)) if on]
    sol_out.warnings.extend(_method_warnings(X, results, " and ".join(extra)))
    if sol_out.rms_px > HIGH_RESIDUAL_PX:
        sol_out.warnings.append(CalibrationWarning(
            "HIGH_RESIDUAL", f"RMS reprojection residual {sol_out.rms_px:.2f} px (> {HIGH_RESIDUAL_PX:g} px): the arm's "
                             "reported poses or the camera model do not explain the images (the arm's absolute accuracy, "
                             "a lens the intrinsics do not describe); the value is biased and its uncertainty too small"))
    return sol_out


def outlier_poses(pose_rms_px: np.ndarray) -> list[int]:
    """Indices of the poses whose RMS residual is an outlier (``OUTLIER_POSE``)."""
    med = float(np.median(pose_rms_px))
    limit = max(OUTLIER_FACTOR * med, OUTLIER_MIN_PX)
    return [int(i) for i in np.flatnonzero(pose_rms_px > limit)]


def _method_warnings(X: np.ndarray, results: list[MethodResult], refined_extra: str = "") -> list[CalibrationWarning]:
    note = f"; the methods do not model {refined_extra}" if refined_extra else ""
    out = []
    for r in results:
        if r.T_tcp_camera is None:
            out.append(CalibrationWarning("METHODS_DISAGREE", f"{r.name} failed: {r.error}"))
            continue
        d = inv_T(X) @ r.T_tcp_camera
        mm, deg = float(np.linalg.norm(X[:3, 3] - r.T_tcp_camera[:3, 3]) * 1000), rotation_angle_deg(d)
        if mm > DISAGREE_MM or deg > DISAGREE_DEG:
            out.append(CalibrationWarning("METHODS_DISAGREE", f"{r.name} is {mm:.2f} mm / {deg:.2f} deg from the refined "
                                                              f"value (xyzrpy {np.round(xyzrpy_from_T(r.T_tcp_camera), 4).tolist()})"
                                                              f"{note}"))
    return out
