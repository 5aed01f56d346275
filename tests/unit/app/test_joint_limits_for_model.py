"""The planner's joint limits follow the robot config's arm_model (runner, teaching, bench)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from mmpa_bt.app.runner import joint_limits_for
from mmpa_bt.planning import JointLimits
from mmpa_bt.robot_config import RobotConfigError, load_robot_config

#: full-speed joint velocities (rad/s) of each model's datasheet
DEG_S = np.pi / 180.0
VELOCITY = {
    "ur3e": np.array([180, 180, 180, 360, 360, 360]) * DEG_S,
    "ur5e": np.full(6, 180.0) * DEG_S,
    "ur10e": np.array([120, 120, 180, 180, 180, 180]) * DEG_S,
}


def _robot_yaml(tmp_path: Path, arm_model: str, extra: str = "") -> Path:
    path = tmp_path / f"{arm_model}.yaml"
    path.write_text(f"robot_id: r1\nkind: real\narm_model: {arm_model}\n"
                    f"T_tcp_camera_xyzrpy: [0, 0.07, 0.03, 0, 0, 0]\n{extra}")
    return path


@pytest.mark.parametrize("arm_model", ["ur3e", "ur5e", "ur10e"])
def test_the_runner_plans_with_the_configured_models_limits(tmp_path: Path, arm_model: str) -> None:
    cfg = load_robot_config(_robot_yaml(tmp_path, arm_model))
    limits = joint_limits_for(cfg)
    assert np.allclose(limits.velocity, VELOCITY[arm_model], rtol=1e-12)
    assert np.array_equal(limits.velocity, JointLimits.for_model(arm_model).velocity)
    assert np.array_equal(limits.acceleration, np.full(6, 4.0))
    assert np.array_equal(limits.position, JointLimits.ur5e().position)


def test_a_ur10e_is_not_planned_with_ur5e_limits(tmp_path: Path) -> None:
    limits = joint_limits_for(load_robot_config(_robot_yaml(tmp_path, "ur10e")))
    assert np.all(limits.velocity[:2] < JointLimits.ur5e().velocity[:2])


def test_the_driver_caps_still_apply_on_top_of_the_model(tmp_path: Path) -> None:
    cfg = load_robot_config(_robot_yaml(tmp_path, "ur10e", "ur:\n  max_joint_speed_rad_s: 2.5\n"
                                                           "  max_joint_acc_rad_s2: 3.0\n"))
    limits = joint_limits_for(cfg)
    assert np.allclose(limits.velocity, np.minimum(VELOCITY["ur10e"], 2.5))
    assert np.allclose(limits.acceleration, 3.0)


def test_the_sim_robot_keeps_the_ur5e_limits_bit_for_bit() -> None:
    limits = joint_limits_for(load_robot_config())
    reference = JointLimits(position=JointLimits.ur5e().position, velocity=np.full(6, np.pi),
                            acceleration=np.full(6, 4.0))
    for name in ("position", "velocity", "acceleration"):
        assert getattr(limits, name).tobytes() == getattr(reference, name).tobytes()


def test_an_unknown_arm_model_names_the_file_and_the_field(tmp_path: Path) -> None:
    path = _robot_yaml(tmp_path, "ur7e")
    with pytest.raises(RobotConfigError) as err:
        load_robot_config(path)
    message = str(err.value)
    assert message.startswith(f"{path}: arm_model: ")
    assert all(model in message for model in ("'ur3e'", "'ur5e'", "'ur10e'"))


class _Planned(Exception):
    """Raised by the spy in place of the first arm move of teaching."""


def test_scripted_teaching_plans_with_the_configured_models_limits(monkeypatch) -> None:
    from drivers.sim.arm import SimArm
    from drivers.sim.base import SimBase
    from drivers.sim.camera import SimCamera
    from drivers.sim.config import load_world_config
    from drivers.sim.world import SimWorld
    from mmpa_bt.app import teach
    from mmpa_bt.app.progress import ProgressPrinter

    seen: list[JointLimits] = []

    def spy_move_to(conn, q_goal, limits, speed_scale):
        seen.append(limits)
        raise _Planned

    monkeypatch.setattr(teach, "_move_to", spy_move_to)
    world = SimWorld(load_world_config())
    conn = SimpleNamespace(world=world, clients=SimpleNamespace(arm=SimArm(world), camera=SimCamera(world),
                                                                base=SimBase(world)))
    cfg = load_robot_config().model_copy(update={"arm_model": "ur10e"})
    with pytest.raises(_Planned):
        teach.teach_scripted("t", Path("unused"), cfg, conn, printer=ProgressPrinter(quiet=True))
    assert len(seen) == 1 and np.array_equal(seen[0].velocity, JointLimits.for_model("ur10e").velocity)
