"""Guided teaching by hand (the real-robot flow), on the simulator with a recording arm."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from drivers.sim.arm import SimArm
from drivers.sim.base import SimBase
from drivers.sim.camera import SimCamera
from drivers.sim.config import load_world_config
from drivers.sim.world import SimWorld
from mmpa_bt.app.progress import ProgressPrinter
from mmpa_bt.app.teach import TeachAborted, TeachError, teach_guided
from mmpa_bt.robot_config import load_robot_config
from mmpa_bt.task.bundle import load_bundle
from tests.fakes.clock import wait_until
from tests.fakes.fake_teachable_arm import FakeTeachableArm


@pytest.fixture()
def robot():
    world = SimWorld(load_world_config(speedup=20.0))
    arm = FakeTeachableArm(SimArm(world))
    conn = SimpleNamespace(clients=SimpleNamespace(arm=arm, camera=SimCamera(world), base=SimBase(world)))
    return world, arm, conn


def _place_camera(world, arm) -> None:
    """The operator guides the camera to the demo's sampling pose (here: a joint move)."""
    from mmpa_bt.app.demos import look_at_T_map_camera
    from mmpa_bt.geometry import inv_T
    from mmpa_bt.kinematics import UR5E

    cfg = load_robot_config()
    lm = world.config.demo.sampling_camera
    T_map_camera = look_at_T_map_camera(np.asarray(lm.position), np.asarray(lm.look_at))
    T_base_tcp = inv_T(world.T_map_base()) @ T_map_camera @ inv_T(cfg.T_tcp_camera)
    q = UR5E.ik_nearest(T_base_tcp, arm.get_state().q)
    assert q is not None
    _move(arm, q, 1.0)


def _move(arm, q_goal, duration_s: float) -> None:
    q0 = arm.get_state().q
    s = np.linspace(0, 1, 11)[:, None]
    motion = arm.move_joints(q0 + s * (q_goal - q0), np.linspace(0, duration_s, 11))
    assert wait_until(lambda: arm.motion_status(motion).done, timeout_s=30)


def test_guided_teach_writes_bundle_and_task(robot, tmp_path: Path) -> None:
    world, arm, conn = robot
    prompts = []

    def operator(text: str) -> str:
        prompts.append(text)
        if len(prompts) == 1:
            _place_camera(world, arm)
        elif len(prompts) == 3:          # recording: demonstrate a small wrist turn
            q = arm.get_state().q.copy()
            q[5] += 0.5
            _move(arm, q, 2.0)
        return ""

    result = teach_guided("by_hand", tmp_path, load_robot_config(), conn, rate_hz=50.0, ask=operator,
                          printer=ProgressPrinter(quiet=True))
    assert len(prompts) == 3 and "capture the reference" in prompts[0] and "START" in prompts[1]
    assert arm.freedrive_calls == [True, False]
    bundle = load_bundle(result.bundle_dir)
    assert len(bundle.path) >= 2 and bundle.path.t[0] == 0.0
    assert abs(bundle.path.q[-1, 5] - bundle.path.q[0, 5]) > 0.3     # the wrist turn was recorded
    assert len(bundle.reference.points) > 1000
    assert result.task_file.is_file()


@pytest.mark.parametrize("abort_at", [1, 2, 3])
def test_abort_at_any_prompt_writes_nothing_and_ends_freedrive(robot, tmp_path: Path, abort_at: int) -> None:
    world, arm, conn = robot
    count = {"n": 0}

    def operator(text: str) -> str:
        count["n"] += 1
        if count["n"] == 1 and abort_at > 1:
            _place_camera(world, arm)
        if count["n"] == abort_at:
            raise KeyboardInterrupt
        return ""

    with pytest.raises(TeachAborted):
        teach_guided("aborted", tmp_path, load_robot_config(), conn, ask=operator, printer=ProgressPrinter(quiet=True))
    assert arm.freedrive_calls == [True, False]
    assert list(tmp_path.iterdir()) == []


def test_camera_that_sees_nothing_fails_cleanly(robot, tmp_path: Path, monkeypatch) -> None:
    world, arm, conn = robot
    real = SimCamera.capture

    def blind(self):
        frame = real(self)
        frame.depth[:] = 0
        return frame

    monkeypatch.setattr(SimCamera, "capture", blind)
    with pytest.raises(TeachError, match="points"):
        teach_guided("blind", tmp_path, load_robot_config(), conn, ask=lambda _t: "",
                     printer=ProgressPrinter(quiet=True))
    assert arm.freedrive_calls == [True, False]
    assert list(tmp_path.iterdir()) == []


def test_arm_without_freedrive_is_refused(tmp_path: Path) -> None:
    world = SimWorld(load_world_config())
    conn = SimpleNamespace(clients=SimpleNamespace(arm=SimArm(world), camera=SimCamera(world), base=SimBase(world)))
    with pytest.raises(TeachError, match="freedrive"):
        teach_guided("x", tmp_path, load_robot_config(), conn, ask=lambda _t: "", printer=ProgressPrinter(quiet=True))
