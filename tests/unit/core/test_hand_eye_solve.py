"""Hand-eye solving (mmpa_bt.calibration.solve / checks) on synthetic board observations."""

from __future__ import annotations

import numpy as np
import pytest

from mmpa_bt.calibration.board import BoardSpec
from mmpa_bt.calibration.checks import (
    HandEyeCalibrationError,
    diversity_warnings,
    rotation_diversity,
)
from mmpa_bt.calibration.detect import BoardObservation, project
from mmpa_bt.calibration.solve import METHODS, outlier_poses, solve_hand_eye
from mmpa_bt.calibration.views import SurfaceClearance, camera_views, plan_views
from mmpa_bt.geometry import T_from_xyzrpy, inv_T, make_T, rotation_angle_deg
from mmpa_bt.kinematics import kinematics_for
from mmpa_bt.rgbd import Intrinsics

K = Intrinsics(fx=615.0, fy=615.0, cx=319.5, cy=239.5, width=640, height=480)
SPEC = BoardSpec()
X_TRUE = T_from_xyzrpy([0.0006, 0.0707, 0.0305, 0.20, -0.15, 0.12])
X_BELIEVED = T_from_xyzrpy([0.0, 0.07, 0.03, 0.0, 0.0, 0.0])
# the board on the demo table, in the arm base (board z into the table)
Y_TRUE = make_T(np.diag([1.0, -1.0, -1.0]), [0.5775, -0.0125, -0.047])
Q_START = np.array([0.0, -1.9, 2.2, -1.87, -1.5708, 0.0])


def _corners() -> np.ndarray:
    from mmpa_bt.calibration.board import charuco_board

    return np.asarray(charuco_board(SPEC).getChessboardCorners(), dtype=float)


def _observe(T_base_tcp: list[np.ndarray], sigma_px: float, seed: int = 0, X: np.ndarray = X_TRUE) -> list[BoardObservation]:
    """Board corners seen from each pose (pinhole, Gaussian pixel noise), posed by solvePnP."""
    import cv2

    rng = np.random.default_rng(seed)
    P = _corners()
    Km = np.array([[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1.0]])
    out = []
    for A in T_base_tcp:
        T_cb = inv_T(X) @ inv_T(A) @ Y_TRUE
        uv = project(K, T_cb, P) + rng.normal(0.0, sigma_px, (len(P), 2))
        ok, rv, tv = cv2.solvePnP(P, uv, Km, np.zeros(5), flags=cv2.SOLVEPNP_IPPE)
        assert ok
        out.append(BoardObservation(np.arange(len(P)), uv, P, make_T(cv2.Rodrigues(rv)[0], tv.ravel()), 0.0))
    return out


def _views(n: int) -> list[np.ndarray]:
    plan = plan_views(kinematics_for("ur5e"), Y_TRUE, SPEC.size_m, n, X_BELIEVED, Q_START)
    assert len(plan.T_base_tcp) == n
    return plan.T_base_tcp


def _errors(X: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(X[:3, 3] - X_TRUE[:3, 3]) * 1000), rotation_angle_deg(inv_T(X_TRUE) @ X)


def test_exact_observations_give_the_hand_eye_exactly():
    A = _views(6)
    sol = solve_hand_eye(A, _observe(A, 0.0), K)
    mm, deg = _errors(sol.T_tcp_camera)
    assert mm < 1e-4 and deg < 1e-5
    assert sol.rms_px < 1e-4
    assert {m.name for m in sol.methods} == set(METHODS)


def test_noisy_observations_within_tolerance_and_uncertainty_honest():
    # measured: 0.06 mm / 0.013 deg at 0.1 px over 10 views, 1-sigma 0.08 mm / 0.013 deg
    A = _views(10)
    sol = solve_hand_eye(A, _observe(A, 0.1, seed=3), K)
    mm, deg = _errors(sol.T_tcp_camera)
    assert mm < 0.15 and deg < 0.03
    assert 0.05 < sol.rms_px < 0.2                      # ~ sqrt(2) x 0.1 px, less the fitted parameters
    assert 0.01 < sol.uncertainty_mm < 0.3
    assert mm < 4 * sol.uncertainty_mm                   # the claimed uncertainty covers the error
    assert sol.T_base_board.shape == (4, 4)


def test_refinement_beats_or_matches_the_best_opencv_method():
    A = _views(10)
    sol = solve_hand_eye(A, _observe(A, 0.2, seed=5), K)
    best = min(m.rms_px for m in sol.methods if m.rms_px is not None)
    assert sol.rms_px <= best + 1e-9


def test_fewer_than_three_poses_is_an_error():
    A = _views(3)[:2]
    with pytest.raises(HandEyeCalibrationError) as exc:
        solve_hand_eye(A, _observe(A, 0.0), K)
    assert exc.value.code == "NOT_ENOUGH_POSES"
    with pytest.raises(HandEyeCalibrationError, match="NOT_ENOUGH_POSES"):
        diversity_warnings(2, rotation_diversity(A))


def test_unknown_method_and_mismatched_inputs_are_value_errors():
    A = _views(4)
    obs = _observe(A, 0.0)
    with pytest.raises(ValueError, match="unknown"):
        solve_hand_eye(A, obs, K, methods=("TSAI", "NOPE"))
    with pytest.raises(ValueError, match="observations"):
        solve_hand_eye(A, obs[:3], K)


def _about_one_axis(n: int, step_deg: float) -> list[np.ndarray]:
    """TCP poses that differ by rotations about the tool z axis only (and translations)."""
    base = make_T(np.diag([1.0, -1.0, -1.0]), [0.45, -0.05, 0.30])
    return [base @ T_from_xyzrpy([0.01 * k, 0.0, 0.0, 0.0, 0.0, step_deg * k]) for k in range(n)]


def test_rotations_about_one_axis_are_degenerate():
    A = _about_one_axis(6, 10.0)
    div = rotation_diversity(A)
    assert div.axis_spread < 1e-6
    with pytest.raises(HandEyeCalibrationError) as exc:
        diversity_warnings(len(A), div)
    assert exc.value.code == "DEGENERATE_ROTATIONS"


def test_small_and_few_rotations_are_named_warnings():
    base = make_T(np.diag([1.0, -1.0, -1.0]), [0.45, -0.05, 0.30])
    A = [base @ T_from_xyzrpy([0.0, 0.0, 0.0, 4.0 * (k % 2), 4.0 * (k // 2), 0.0]) for k in range(4)]
    codes = {w.code for w in diversity_warnings(len(A), rotation_diversity(A))}
    assert codes >= {"TOO_FEW_POSES", "LOW_ROTATION"}
    good = _views(12)
    assert diversity_warnings(len(good), rotation_diversity(good)) == []


def test_a_corrupted_pose_is_an_outlier():
    A = _views(10)
    obs = _observe(A, 0.1, seed=7)
    bad = obs[4]
    obs[4] = BoardObservation(bad.ids, bad.image_points + np.random.default_rng(1).normal(0, 4.0, bad.image_points.shape),
                              bad.object_points, bad.T_camera_board, 0.0)
    sol = solve_hand_eye(A, obs, K)
    assert outlier_poses(sol.pose_rms_px) == [4]
    assert outlier_poses(np.full(8, 0.1)) == []


def test_views_look_at_the_board_and_keep_clear_of_its_surface():
    views = camera_views(Y_TRUE, SPEC.size_m, 12)
    centre = Y_TRUE @ np.array([SPEC.size_m[0] / 2, SPEC.size_m[1] / 2, 0.0, 1.0])
    for T in views:
        to_centre = centre[:3] - T[:3, 3]
        assert 0.28 < np.linalg.norm(to_centre) < 0.46
        assert np.degrees(np.arccos(T[:3, 2] @ to_centre / np.linalg.norm(to_centre))) < 6.0
    kin = kinematics_for("ur5e")
    clearance = SurfaceClearance(Y_TRUE)
    plan = plan_views(kin, Y_TRUE, SPEC.size_m, 8, X_BELIEVED, Q_START)
    assert all(clearance.ok(kin, q, X_BELIEVED) for q in plan.q)
    # the board's surface raised to the camera's height: nothing is clear, nothing is kept
    high = SurfaceClearance(Y_TRUE, margin_m=0.40)
    assert not plan_views(kin, Y_TRUE, SPEC.size_m, 4, X_BELIEVED, Q_START, clearance=high).q


def test_poses_the_arm_misreports_give_a_high_residual_warning():
    A = _views(10)
    obs = _observe(A, 0.1, seed=2)
    rng = np.random.default_rng(4)
    # the arm reports each pose 2 mm / 0.2 deg off where it really was (absolute accuracy)
    A_reported = [a @ T_from_xyzrpy([*rng.normal(0, 0.002, 3), *rng.normal(0, 0.2, 3)]) for a in A]
    sol = solve_hand_eye(A_reported, obs, K)
    assert sol.rms_px > 0.5
    assert "HIGH_RESIDUAL" in {w.code for w in sol.warnings}
    assert "HIGH_RESIDUAL" not in {w.code for w in solve_hand_eye(A, obs, K).warnings}


def test_intrinsics_refinement_recovers_a_distorted_lens():
    """Corners through a lens the frames do not describe (focal +0.5 %, principal point +2 px, k1 0.02): with the
    lens refined the hand-eye is as good as without the lens error (measured 0.06 mm / 0.01 deg)."""
    from mmpa_bt.calibration import solve as solve_mod

    A = _views(15)
    true_lens = np.array([K.fx * 1.005, K.fy * 1.005, K.cx + 2.0, K.cy - 1.0, 0.02, -0.01])
    rng = np.random.default_rng(9)
    P = _corners()
    obs = []
    import cv2

    Km = np.array([[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1.0]])
    for a in A:
        uv = solve_mod._project_lens(true_lens, inv_T(X_TRUE) @ inv_T(a) @ Y_TRUE, P) + rng.normal(0, 0.1, (len(P), 2))
        ok, rv, tv = cv2.solvePnP(P, uv, Km, np.zeros(5), flags=cv2.SOLVEPNP_IPPE)
        obs.append(BoardObservation(np.arange(len(P)), uv, P, make_T(cv2.Rodrigues(rv)[0], tv.ravel()), 0.0))
    plain = solve_hand_eye(A, obs, K)
    refined = solve_hand_eye(A, obs, K, refine_intrinsics=True)
    mm_plain, _ = _errors(plain.T_tcp_camera)
    mm, deg = _errors(refined.T_tcp_camera)
    assert mm < 0.2 and deg < 0.05
    assert mm < mm_plain / 3
    lens = np.asarray(refined.lens)
    assert np.allclose(lens[:4], true_lens[:4], rtol=0, atol=[1.5, 1.5, 1.0, 1.0])
    # k1 and k2 trade off over the corners seen (r < ~0.5): their radial scale there agrees
    for r2 in (0.04, 0.16):
        assert lens[4] * r2 + lens[5] * r2 * r2 == pytest.approx(true_lens[4] * r2 + true_lens[5] * r2 * r2, abs=0.002)
    assert plain.lens is None
