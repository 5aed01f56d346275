"""UR-family kinematics: FK against hand-worked poses, analytic IK round trips, limits, errors."""

from __future__ import annotations

import numpy as np
import pytest

from mmpa_bt.geometry import T_from_xyzrpy, make_T
from mmpa_bt.kinematics import (
    ARM_MODELS,
    UR5E,
    UR5E_DH,
    UR_JOINT_VELOCITY_RAD_S,
    DHParams,
    URKinematics,
    default_ur_joint_limits,
    kinematics_for,
)

D1, A2, A3, D4, D5, D6 = 0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996


def _pose_close(T_a: np.ndarray, T_b: np.ndarray, pos_tol: float = 1e-9, rot_tol: float = 1e-9) -> bool:
    return (np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]) <= pos_tol
            and np.linalg.norm(T_a[:3, :3] - T_b[:3, :3]) <= rot_tol)


def test_fk_zero_pose_matches_hand_computation() -> None:
    # q = 0: frame 1 = Tz(d1) Rx(90); links 2, 3 along x; frame 4 = +d4 along -y0, rotation
    # Rx(180); frame 5 = +d5 along -z0, Rx(90); flange = +d6 along -y0, rotation Rx(90).
    expected = make_T(np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]), [A2 + A3, -(D4 + D6), D1 - D5])
    T = UR5E.fk(np.zeros(6))
    assert np.allclose(T, expected, atol=1e-12)
    # Universal Robots' documented home pose of the UR5e: (-817.2, -232.9, 62.8) mm.
    assert np.allclose(T[:3, 3], [-0.8172, -0.2329, 0.0628], atol=1e-12)


def test_fk_shoulder_up_pose_matches_hand_computation() -> None:
    # q2 = -90 deg: upper arm and forearm point straight up (z), wrist offsets as at q = 0.
    expected = make_T(np.array([[0, 1, 0], [0, 0, -1], [-1, 0, 0]]), [-D5, -(D4 + D6), D1 - A2 - A3])
    assert np.allclose(UR5E.fk([0, -np.pi / 2, 0, 0, 0, 0]), expected, atol=1e-12)


def test_fk_base_rotation_rotates_pose_about_z() -> None:
    Rz90 = make_T(np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]]))
    assert np.allclose(UR5E.fk([np.pi / 2, 0, 0, 0, 0, 0]), Rz90 @ UR5E.fk(np.zeros(6)), atol=1e-12)


def test_fk_all_chain_ends_at_fk() -> None:
    q = np.array([0.3, -1.2, 1.4, -0.7, 1.1, 0.2])
    frames = UR5E.fk_all(q)
    assert frames.shape == (7, 4, 4)
    assert np.allclose(frames[0], np.eye(4))
    assert np.allclose(frames[6], UR5E.fk(q))
    assert np.isclose(frames[1][2, 3], D1)  # shoulder height


def test_ik_all_solutions_reproduce_pose_for_random_configurations() -> None:
    rng = np.random.default_rng(42)
    n_solutions = []
    for _ in range(300):
        q = rng.uniform(-np.pi, np.pi, 6)
        T = UR5E.fk(q)
        sols = UR5E.ik(T)
        assert 1 <= len(sols) <= 8
        n_solutions.append(len(sols))
        for s in sols:
            assert s.shape == (6,)
            assert _pose_close(UR5E.fk(s), T, 1e-9, 1e-9)
            assert UR5E.within_limits(s)
            assert np.all(np.abs(s) <= np.pi + 1e-9)  # representative nearest zero
        # the configuration that produced T is one of the solutions (modulo 2 pi)
        assert min(np.max(np.abs(np.angle(np.exp(1j * (s - q))))) for s in sols) < 1e-7
        # solutions are distinct
        for i in range(len(sols)):
            for j in range(i + 1, len(sols)):
                assert np.max(np.abs(sols[i] - sols[j])) > 1e-7
    assert max(n_solutions) == 8


def test_ik_nearest_returns_original_configuration_when_seeded_near_it() -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        q = rng.uniform(-np.pi, np.pi, 6)
        q_near = UR5E.ik_nearest(UR5E.fk(q), q + rng.uniform(-0.05, 0.05, 6))
        assert q_near is not None
        assert np.allclose(q_near, q, atol=1e-7)


def test_ik_nearest_picks_two_pi_equivalent_nearest_seed() -> None:
    q = np.array([5.0, -1.0, 1.2, -4.5, 1.0, 6.0])  # joints 1, 4, 6 beyond +-pi, within +-2pi
    T = UR5E.fk(q)
    q_near = UR5E.ik_nearest(T, q)
    assert np.allclose(q_near, q, atol=1e-8)
    # ik() uses the representatives nearest zero instead
    plain = UR5E.ik(T)
    wrapped = np.angle(np.exp(1j * q))
    assert any(np.allclose(s, wrapped, atol=1e-8) for s in plain)


def test_ik_nearest_at_wrist_singularity_keeps_seed_theta6() -> None:
    q = np.array([0.4, -1.3, 1.5, -0.9, 0.0, 0.8])  # theta5 = 0: joints 4 and 6 coaxial
    T = UR5E.fk(q)
    q_near = UR5E.ik_nearest(T, q)
    assert q_near is not None
    assert np.allclose(q_near, q, atol=1e-7)
    assert all(_pose_close(UR5E.fk(s), T, 1e-9, 1e-9) for s in UR5E.ik(T))


def test_unreachable_pose_gives_empty_list_and_none() -> None:
    T_far = T_from_xyzrpy([2.0, 0.0, 0.3, 180.0, 0.0, 0.0])
    assert UR5E.ik(T_far) == []
    assert UR5E.ik_nearest(T_far, np.zeros(6)) is None
    # wrist centre on the base axis (inside the shoulder-offset cylinder)
    T_axis = make_T(np.eye(3), [0.0, 0.0, 0.5 - D6])
    assert UR5E.ik(T_axis) == []


def test_joint_limits_are_respected() -> None:
    assert np.allclose(UR5E.joint_limits[2], [-np.pi, np.pi])
    assert np.allclose(UR5E.joint_limits[[0, 1, 3, 4, 5]], [[-2 * np.pi, 2 * np.pi]] * 5)
    limits = default_ur_joint_limits()
    limits[0] = [-0.5, 0.5]
    limits[2] = [0.0, np.pi]  # elbow on one side only
    narrow = URKinematics(UR5E_DH, joint_limits=limits)
    q = np.array([0.2, -1.2, 1.3, -1.0, 1.2, 0.3])
    T = UR5E.fk(q)
    full = UR5E.ik(T)
    sols = narrow.ik(T)
    assert sols, "the generating configuration is within the narrow limits"
    assert len(sols) < len(full)
    for s in sols:
        assert narrow.within_limits(s)
        assert -0.5 <= s[0] <= 0.5 and s[2] >= 0.0
    expected = [s for s in full if -0.5 <= s[0] <= 0.5 and s[2] >= 0.0]
    assert len(expected) == len(sols)
    # a target reachable only outside the limits gives []
    T_behind = UR5E.fk(np.array([-2.5, -1.2, 1.3, -1.0, 1.2, 0.3]))
    reachable = [s for s in UR5E.ik(T_behind) if abs(s[0]) <= 0.5 + 1e-9]
    assert not reachable
    assert narrow.ik(T_behind) == []
    assert narrow.ik_nearest(T_behind, q) is None


def test_malformed_input_raises() -> None:
    with pytest.raises(ValueError, match="4x4"):
        UR5E.ik(np.eye(3))
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        UR5E.ik(bad)
    skew = np.eye(4)
    skew[0, 1] = 0.5
    with pytest.raises(ValueError, match="rigid"):
        UR5E.ik(skew)
    with pytest.raises(ValueError, match="shape"):
        UR5E.fk(np.zeros(5))
    with pytest.raises(ValueError, match="finite"):
        UR5E.fk([0, 0, np.inf, 0, 0, 0])
    with pytest.raises(ValueError, match="q_seed"):
        UR5E.ik_nearest(UR5E.fk(np.zeros(6)), [0, 0, 0])
    with pytest.raises(ValueError, match="joint_limits"):
        URKinematics(UR5E_DH, joint_limits=np.zeros((6, 2)))
    with pytest.raises(ValueError, match="alpha"):
        DHParams(d=UR5E_DH.d, a=UR5E_DH.a, alpha=(0.0,) * 6)


def test_kinematics_for_known_and_unknown_models() -> None:
    assert np.allclose(kinematics_for("ur5e").fk(np.zeros(6)), UR5E.fk(np.zeros(6)))
    assert np.allclose(kinematics_for("UR5e").fk(np.zeros(6)), UR5E.fk(np.zeros(6)))
    for model, reach in (("ur3e", -0.24355 - 0.2132), ("ur10e", -0.6127 - 0.57155)):
        kin = kinematics_for(model)
        assert np.isclose(kin.fk(np.zeros(6))[0, 3], reach)
        q = np.array([0.5, -1.0, 1.1, -0.4, 0.9, -0.3])
        assert np.allclose(kin.ik_nearest(kin.fk(q), q), q, atol=1e-8)
    with pytest.raises(ValueError, match="ur7x"):
        kinematics_for("ur7x")


def test_every_arm_model_has_kinematics_and_joint_velocities() -> None:
    assert ARM_MODELS == ("ur3e", "ur5e", "ur10e")
    assert set(UR_JOINT_VELOCITY_RAD_S) == set(ARM_MODELS)
    for model in ARM_MODELS:
        kinematics_for(model)
        velocity = np.asarray(UR_JOINT_VELOCITY_RAD_S[model])
        assert velocity.shape == (6,) and np.all(velocity > 0)
