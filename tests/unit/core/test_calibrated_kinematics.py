"""mmpa_bt.kinematics.CalibratedURKinematics: FK of a controller's calibrated DH and IK refined on it."""

from __future__ import annotations

import numpy as np
import pytest

from mmpa_bt.kinematics import UR5E_DH, CalibratedDH, CalibratedURKinematics, DHParams, URKinematics

#: a UR5 (CB3) calibration as its controller reports it (Universal_Robots_ROS_Driver issue 457): the parallel
#: shoulder / elbow / wrist-1 axes carry d of hundreds of metres and theta offsets of about a radian that cancel
UR5_CB3_NOMINAL = DHParams(d=(0.089159, 0, 0, 0.10915, 0.09465, 0.0823), a=(0, -0.425, -0.39225, 0, 0, 0),
                           alpha=(np.pi / 2, 0, 0, np.pi / 2, -np.pi / 2, 0))
UR5_CB3_CALIBRATED = CalibratedDH(
    theta=(-9.62699668632896e-06, -1.43707039992005, 2.02543119975016, -0.588254688694989, 4.13647390228702e-05,
           8.1737464953645e-06),
    a=(0.000279332356195598, -0.0566854832098269, -0.32646702272051, 1.49388687216263e-05, 2.23692592990586e-07, 0),
    d=(0.0888794492754001, 574.241384579456, -507.363402098168, -66.7676839353205, 0.0949734691141216,
       0.0825625014554953),
    alpha=(1.57033858830411, -0.000733893428160216, 0.00325607356326439, 1.57040005185553, -1.57101000328584, 0))


def perturbed(dh: DHParams, seed: int, std_m: float = 1e-3, std_rad: float = 1e-3) -> CalibratedDH:
    rng = np.random.default_rng(seed)
    return CalibratedDH(theta=tuple(rng.normal(0, std_rad, 6)), d=tuple(np.asarray(dh.d) + rng.normal(0, std_m, 6)),
                        a=tuple(np.asarray(dh.a) + rng.normal(0, std_m, 6)),
                        alpha=tuple(np.asarray(dh.alpha) + rng.normal(0, std_rad, 6)))


def joints(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    Q = rng.uniform(-2.5, 2.5, (n, 6))
    Q[:, 4] = np.sign(Q[:, 4]) * np.clip(np.abs(Q[:, 4]), 0.3, 2.8)      # away from the wrist singularity
    Q[:, 2] = np.sign(Q[:, 2]) * np.clip(np.abs(Q[:, 2]), 0.3, 2.8)      # and from the elbow one
    return Q


def test_nominal_parameters_give_the_nominal_fk_exactly() -> None:
    nominal, cal = URKinematics(UR5E_DH), CalibratedURKinematics(UR5E_DH, CalibratedDH.from_nominal(UR5E_DH))
    for q in joints(20, 1):
        assert np.allclose(cal.fk(q), nominal.fk(q), atol=1e-12)
        assert np.allclose(cal.fk_all(q), nominal.fk_all(q), atol=1e-12)


def test_a_real_reparametrised_calibration_stays_within_millimetres_of_nominal() -> None:
    """The chain convention (Rz(q + theta) Tz(d) Tx(a) Rx(alpha)) is the controller's: with it, the
    UR5's calibration of hundreds of metres lands within a few mm of the nominal UR5 (measured 3.0 mm
    max over 200 joint sets); a wrong convention would be off by metres."""
    cal, nominal = CalibratedURKinematics(UR5_CB3_NOMINAL, UR5_CB3_CALIBRATED), URKinematics(UR5_CB3_NOMINAL)
    dev = np.array([np.linalg.norm(cal.fk(q)[:3, 3] - nominal.fk(q)[:3, 3]) for q in joints(200, 2)])
    assert dev.max() < 6e-3
    assert dev.mean() > 5e-4          # and it is not the nominal model


@pytest.mark.parametrize("model", ["perturbed", "ur5_cb3"])
def test_ik_solutions_reach_the_target_on_the_calibrated_fk(model: str) -> None:
    kin = CalibratedURKinematics(UR5E_DH, perturbed(UR5E_DH, 3)) if model == "perturbed" \
        else CalibratedURKinematics(UR5_CB3_NOMINAL, UR5_CB3_CALIBRATED)
    for q in joints(15, 4):
        T = kin.fk(q)
        sols = kin.ik(T)
        assert len(sols) >= 4
        for s in sols:
            Ts = kin.fk(s)
            assert np.linalg.norm(Ts[:3, 3] - T[:3, 3]) < 1e-9 and np.linalg.norm(Ts[:3, :3] - T[:3, :3]) < 1e-9
        near = kin.ik_nearest(T, q + 0.01)
        assert near is not None and np.max(np.abs(near - q)) < 1e-8


def test_nominal_ik_misses_a_calibrated_target_that_the_calibrated_ik_hits() -> None:
    cal = CalibratedURKinematics(UR5E_DH, perturbed(UR5E_DH, 5))
    q = np.array([0.3, -1.2, 1.4, -1.7, -1.5, 0.4])
    T = cal.fk(q)
    q_nominal = URKinematics(UR5E_DH).ik_nearest(T, q)
    assert np.linalg.norm(cal.fk(q_nominal)[:3, 3] - T[:3, 3]) > 5e-4     # about 3.6 mm off
    assert np.linalg.norm(cal.fk(cal.ik_nearest(T, q))[:3, 3] - T[:3, 3]) < 1e-9


def test_unreachable_target_gives_no_solution() -> None:
    cal = CalibratedURKinematics(UR5E_DH, perturbed(UR5E_DH, 6))
    T = np.eye(4)
    T[:3, 3] = [2.0, 0.0, 0.5]
    assert cal.ik(T) == [] and cal.ik_nearest(T, np.zeros(6)) is None


def test_with_joint_limits_keeps_the_calibration_and_deltas_are_against_nominal() -> None:
    dh = perturbed(UR5E_DH, 7)
    cal = CalibratedURKinematics(UR5E_DH, dh, source="controller test")
    limited = cal.with_joint_limits(np.tile([-np.pi, np.pi], (6, 1)))
    assert isinstance(limited, CalibratedURKinematics) and limited.calibrated == dh and limited.source == cal.source
    q = joints(1, 8)[0]
    assert np.allclose(limited.fk(q), cal.fk(q))
    d = dh.deltas(UR5E_DH)
    assert np.allclose(d["d"], np.asarray(dh.d) - np.asarray(UR5E_DH.d)) and np.allclose(d["theta"], dh.theta)


@pytest.mark.parametrize("bad", [{"theta": (0.0,) * 5}, {"d": (float("nan"),) * 6}, {"alpha": (float("inf"),) * 6}])
def test_calibrated_dh_refuses_malformed_parameters(bad: dict) -> None:
    fields = {"theta": (0.0,) * 6, "d": UR5E_DH.d, "a": UR5E_DH.a, "alpha": UR5E_DH.alpha, **bad}
    with pytest.raises(ValueError, match="6 finite numbers"):
        CalibratedDH(**fields)
