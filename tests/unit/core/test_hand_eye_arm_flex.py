"""Gravity compliance and base sway refined with the hand-eye (mmpa_bt.calibration.arm_flex, solve ``flex=``)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mmpa_bt.calibration.arm_flex import ArmFlexModel, gravity_loads
from mmpa_bt.calibration.solve import solve_hand_eye
from mmpa_bt.calibration.views import plan_views
from mmpa_bt.geometry import T_from_xyzrpy, make_T
from mmpa_bt.kinematics import kinematics_for

from .test_hand_eye_solve import Q_START, SPEC, X_BELIEVED, Y_TRUE, K, _errors, _observe

KIN = kinematics_for("ur5e")
T_MOBILE_BASE = T_from_xyzrpy([0.10, 0.0, 0.55, 0.0, 0.0, 0.0])
#: a UR5e-like stiffness (shoulder 30, elbow 15, wrist 1 5 kN m/rad) and a soft suspension (0.002 deg / N m)
GAINS_TRUE = np.array([1 / 30000, 1 / 15000, 1 / 5000, np.radians(0.002), np.radians(0.002)])


def _potential(frames: np.ndarray, T: np.ndarray = np.eye(4)) -> float:
    """Potential energy (J) of the links + a 0.5 kg payload, with every body moved by ``T`` (mobile frame)."""
    from mmpa_bt.calibration.arm_flex import UR5E_LINK_COM_M, UR5E_LINK_MASS_KG

    m = (*UR5E_LINK_MASS_KG, 0.5)
    com = (*UR5E_LINK_COM_M, (0.0, 0.0, 0.05))
    owner = (1, 2, 3, 4, 5, 6, 6)
    V = 0.0
    for mi, ci, o in zip(m, com, owner):
        p = T @ T_MOBILE_BASE @ frames[o] @ np.array([*ci, 1.0])
        V += mi * 9.80665 * p[2]
    return V


def test_torques_and_moments_are_minus_the_gradient_of_the_potential():
    q = np.array([0.3, -1.2, 1.5, -1.9, -1.5708, 0.4])
    tau, M = gravity_loads(KIN.fk_all(q)[None], T_MOBILE_BASE, 0.5, (0.0, 0.0, 0.05))
    h = 1e-6
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        dV = (_potential(KIN.fk_all(q + dq)) - _potential(KIN.fk_all(q - dq))) / (2 * h)
        assert tau[0, i] == pytest.approx(-dV, abs=1e-4)
    frames = KIN.fk_all(q)
    for axis in range(2):
        w = np.zeros(3)
        w[axis] = h
        Rp, Rm = (make_T(Rotation.from_rotvec(s * w).as_matrix(), None) for s in (1, -1))
        dV = (_potential(frames, Rp) - _potential(frames, Rm)) / (2 * h)
        assert M[0, axis] == pytest.approx(-dV, abs=1e-4)
    assert abs(tau[0, 1]) > 10.0                 # the shoulder carries the arm


def _flexed_views(n: int) -> tuple[list[np.ndarray], np.ndarray, list[np.ndarray]]:
    """Reported poses, their joints, and where gravity really put the TCP (GAINS_TRUE)."""
    plan = plan_views(KIN, Y_TRUE, SPEC.size_m, n, X_BELIEVED, Q_START)
    Q = np.stack(plan.q)
    true = ArmFlexModel(KIN, Q, T_MOBILE_BASE, 0.5, (0.0, 0.0, 0.05)).poses(GAINS_TRUE)
    return plan.T_base_tcp, Q, true


def test_refining_the_arm_flex_removes_the_gravity_bias():
    """Corners (0.1 px noise) seen from where gravity put the camera: the plain refinement is biased (measured
    1.32 mm / 0.39 deg), the one with the arm flex is not (0.10 mm / 0.016 deg; exact without noise) and
    recovers the shoulder's compliance and the sway within 5 %, the elbow's within 25 % (wrist 1 carries
    little torque: loosely determined)."""
    A_reported, Q, A_true = _flexed_views(15)
    obs = _observe(A_true, 0.1, seed=3)
    plain = solve_hand_eye(A_reported, obs, K)
    flexed = solve_hand_eye(A_reported, obs, K, flex=ArmFlexModel(KIN, Q, T_MOBILE_BASE, 0.5, (0.0, 0.0, 0.05)))
    mm_p, deg_p = _errors(plain.T_tcp_camera)
    mm, deg = _errors(flexed.T_tcp_camera)
    assert mm_p > 0.6 and deg_p > 0.2            # the bias exists
    assert mm < 0.2 and deg < 0.035
    assert deg < deg_p / 5
    ratio = np.asarray(flexed.flex_gains) / GAINS_TRUE
    assert np.allclose(ratio[[0, 3, 4]], 1.0, atol=0.1)
    assert ratio[1] == pytest.approx(1.0, abs=0.5)
    assert flexed.rms_px < plain.rms_px
    assert plain.flex_gains is None


def test_flex_model_inputs_are_checked():
    with pytest.raises(ValueError, match=r"\(N, 6\)"):
        ArmFlexModel(KIN, np.zeros((3, 5)), T_MOBILE_BASE)
    A_reported, Q, A_true = _flexed_views(6)
    obs = _observe(A_true, 0.1, seed=1)
    with pytest.raises(ValueError, match="flex: 5 poses' joints for 6 poses"):
        solve_hand_eye(A_reported, obs, K, flex=ArmFlexModel(KIN, Q[:5], T_MOBILE_BASE))
    sub = ArmFlexModel(KIN, Q, T_MOBILE_BASE).subset([0, 2, 4])
    assert len(sub.q) == 3 and np.allclose(sub.q, Q[[0, 2, 4]])
    assert np.allclose(sub.poses(np.zeros(5))[1], KIN.fk(Q[2]))     # zero gains: the reported chain


def test_bench_flex_variant_announces_and_refines():
    from drivers.sim.config import load_world_config
    from mmpa_bt.bench.hand_eye import HANDEYE_WORLD, WORLD_VARIANTS, world_overrides

    assert {"announced-lens", "announced-flex"} <= set(WORLD_VARIANTS)
    w = load_world_config(HANDEYE_WORLD, **world_overrides("announced-flex"))
    assert w.arm.announce_calibration.enabled and w.errors.compliance.enabled
