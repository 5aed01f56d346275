"""IPEIteration against the fakes: one iteration per run, every failure reason, preemption."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from py_trees.common import Status
from scipy.spatial.transform import Rotation

from behaviors import blackboard as bb
from behaviors.ipe import IPEIteration
from mmpa_bt.geometry import T_from_xyzrpy, inv_T, make_T
from mmpa_bt.ipe import Alpha
from mmpa_bt.task.nodes import BaseOffsetLimits, IPEParams
from tests.fakes.fake_bundle import T_TCP_CAMERA
from tests.fakes.fake_camera import FakeCamera
from tests.fakes.harness import fresh_blackboard_fixture, make_world, tick_until_done, tick_while

fresh_blackboard = pytest.fixture(autouse=True)(fresh_blackboard_fixture)

PARAMS = IPEParams(alpha=Alpha(translation_m=0.002, rotation_deg=0.5), timeout_s=60.0)


def _fk_final(world, motion_index: int = -1) -> np.ndarray:
    return world.ctx.kinematics.fk(world.arm.accepted_moves[motion_index].q[-1])


def test_first_iteration_goes_to_the_taught_pose_and_estimates_the_offset():
    w = make_world()
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    assert tick_until_done(ipe) == Status.FAILURE          # parked 3 cm off: not converged yet
    assert bb.get("reason") == "IPE_NOT_CONVERGED"
    assert bb.get("last_failure")["reason"] == "IPE_NOT_CONVERGED"
    # k = 1 starts from the identity: the TCP goal is the taught sampling pose
    np.testing.assert_allclose(_fk_final(w), w.ctx.bundle.T_base_tcp_sampling, atol=1e-9)
    iterations = bb.get("ipe_iterations")
    assert [it["k"] for it in iterations] == [1]
    rec = iterations[0]
    assert set(rec) >= {"k", "dT_C", "fitness", "inlier_rmse", "register_s", "dT_B"}
    assert len(rec["dT_C"]) == 6 and np.asarray(rec["dT_B"]).shape == (4, 4)
    # the exact registration gives the exact base offset
    np.testing.assert_allclose(bb.get("dT_B"), w.registration.dT_B_true, atol=1e-9)
    assert bb.get("ipe_converged") is False
    motions = bb.get("motions")
    assert [m["purpose"] for m in motions] == ["ipe"]
    assert motions[0]["id"] == w.arm.accepted_moves[0].id
    # registered the capture against the taught reference with the configured parameters
    call = w.registration.calls[0]
    assert call["target"] is w.ctx.bundle.reference and call["config"] is w.ctx.registration_config
    event = w.events_of("ipe_iteration")[0]
    assert event["k"] == 1 and event["converged"] is False
    assert event["translation_m"] == pytest.approx(rec["translation_m"]) and event["translation_m"] > 0.002
    assert event["alpha"] == {"translation_m": 0.002, "rotation_deg": 0.5}
    assert {"dT_C", "rotation_deg", "fitness", "register_s"} <= set(event)


def test_second_iteration_moves_by_the_estimate_and_converges():
    w = make_world()
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    assert tick_until_done(ipe) == Status.FAILURE
    dT_B = bb.get("dT_B")
    assert tick_until_done(ipe) == Status.SUCCESS
    # TCP goal of k = 2: dT_B @ T_base_camera_0 @ inv(T_tcp_camera)
    np.testing.assert_allclose(_fk_final(w), dT_B @ w.ctx.bundle.T_base_tcp_sampling, atol=1e-9)
    iterations = bb.get("ipe_iterations")
    assert [it["k"] for it in iterations] == [1, 2]
    assert iterations[1]["translation_m"] < 1e-9 and iterations[1]["rotation_deg"] < 1e-6
    assert bb.get("ipe_converged") is True
    np.testing.assert_allclose(bb.get("dT_B"), w.registration.dT_B_true, atol=1e-9)
    assert len(w.arm.accepted_moves) == 2
    # the iteration's own failure reason was recorded; the second success does not clear it
    # (clearing a retried reason is the retry decorator's job)
    assert bb.get("reason") == "IPE_NOT_CONVERGED"


def test_goal_uses_the_hand_eye_believed_now():
    w = make_world(dT_B_true=np.eye(4))
    believed = make_T(t=[0.0, 0.06, 0.035])          # differs from the one used at teaching
    w.ctx.T_tcp_camera = believed
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    tick_until_done(ipe)
    T_base_camera_0 = w.ctx.bundle.T_base_tcp_sampling @ T_TCP_CAMERA   # taught camera pose
    np.testing.assert_allclose(_fk_final(w), T_base_camera_0 @ inv_T(believed), atol=1e-9)


def test_unreachable_sampling_pose_fails_without_any_motion():
    w = make_world()
    w.ctx.bundle.T_base_tcp_sampling = make_T(t=[2.0, 0.0, 0.4])
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    assert tick_until_done(ipe) == Status.FAILURE
    assert bb.get("reason") == "IPE_UNREACHABLE"
    assert "iteration 1" in bb.get("reason_message")
    assert w.arm.move_calls == [] and bb.get("motions") == []
    assert w.camera.captures == 0


def test_estimate_that_leaves_the_workspace_is_unreachable_at_the_next_iteration():
    w = make_world(dT_B_true=T_from_xyzrpy([1.5, 0.0, 0.0, 0.0, 0.0, 0.0]))
    params = IPEParams(alpha=PARAMS.alpha, max_base_offset=BaseOffsetLimits(translation_m=2.0))
    ipe = IPEIteration("ipe", w.ctx, params)
    assert tick_until_done(ipe) == Status.FAILURE
    assert bb.get("reason") == "IPE_NOT_CONVERGED"
    assert tick_until_done(ipe) == Status.FAILURE
    assert bb.get("last_failure")["reason"] == "IPE_UNREACHABLE"
    assert len(w.arm.move_calls) == 1                 # only the first iteration moved
    assert len(bb.get("ipe_iterations")) == 1


def test_empty_frame_is_a_sensor_fault():
    w = make_world()
    w.camera.return_empty()
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    assert tick_until_done(ipe) == Status.FAILURE
    assert bb.get("reason") == "SENSOR_FAULT"
    assert w.registration.calls == []
    assert bb.get("ipe_iterations") == [] and bb.get("dT_B") is None


@pytest.mark.parametrize("code, reason", [("USB_RESET", "SENSOR_FAULT"), ("TIMEOUT", "TIMEOUT"),
                                          ("DRIVER_LOST", "DRIVER_LOST")])
def test_camera_errors_map_to_reasons(code, reason):
    w = make_world()
    w.camera.raise_on_capture(code, "capture failed")
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    assert tick_until_done(ipe) == Status.FAILURE
    assert bb.get("reason") == reason
    assert "capture failed" in bb.get("reason_message")


NO_SEARCH = IPEParams(alpha=PARAMS.alpha, search_yaw_deg=[])


def test_registration_failure_is_reported_with_its_cause():
    w = make_world(script=["not_converged"])
    ipe = IPEIteration("ipe", w.ctx, NO_SEARCH)
    assert tick_until_done(ipe) == Status.FAILURE
    assert bb.get("reason") == "IPE_REGISTRATION_FAILED"
    assert "fitness 0.05 below the minimum" in bb.get("reason_message")
    assert bb.get("ipe_iterations") == [] and bb.get("dT_B") is None


@pytest.mark.parametrize("dT_B_true_xyzrpy, what", [
    ([0.05, 0.0, 0.0, 25.0, 0.0, 0.0], "tilted by 25.0 deg"),
    ([0.0, 0.0, 0.0, 0.0, -18.0, 10.0], "tilted by 18.0 deg"),
    ([0.9, 0.6, 0.0, 0.0, 0.0, 0.0], "1.082 m from where it was taught"),
])
def test_an_implausible_base_offset_fails_before_the_arm_moves_on_it(dT_B_true_xyzrpy, what):
    """A registration that says the base is tilted 25 deg or 1 m away is not believed."""
    w = make_world(dT_B_true=T_from_xyzrpy(dT_B_true_xyzrpy))
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    assert tick_until_done(ipe) == Status.FAILURE
    assert bb.get("reason") == "IPE_REGISTRATION_FAILED"
    assert "implausible estimate" in bb.get("reason_message") and what in bb.get("reason_message")
    assert bb.get("ipe_iterations") == [] and bb.get("dT_B") is None
    assert len(w.arm.move_calls) == 1                  # only the move to the taught sampling pose


def test_the_base_offset_limits_are_parameters():
    w = make_world(dT_B_true=T_from_xyzrpy([0.05, 0.0, 0.0, 25.0, 0.0, 0.0]))
    params = IPEParams(alpha=PARAMS.alpha, max_base_offset=BaseOffsetLimits(tilt_deg=30.0))
    ipe = IPEIteration("ipe", w.ctx, params)
    assert tick_until_done(ipe) == Status.FAILURE
    assert bb.get("reason") == "IPE_NOT_CONVERGED"     # believed: within the operator's limits
    assert len(bb.get("ipe_iterations")) == 1


def test_degenerate_registration():
    w = make_world(script=["degenerate"])
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    assert tick_until_done(ipe) == Status.FAILURE
    assert bb.get("reason") == "IPE_DEGENERATE"
    assert bb.get("dT_B") is None
    assert bb.get("ipe_search") == []                  # a view that cannot constrain the pose: no search


# ------------------------------------------------------------------ search views


def _turned(yaw_deg: float) -> np.ndarray:
    return make_T(Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix())


def test_a_scene_not_recognised_from_the_taught_view_is_searched_for_turned_views():
    """The base turned far: the taught view fails, the view turned +25 deg about the arm base
    recognises the scene, and IPE goes on from that estimate."""
    w = make_world(script=["not_converged"])
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    assert tick_until_done(ipe) == Status.FAILURE
    assert bb.get("reason") == "IPE_NOT_CONVERGED"              # retryable: there is a next view
    assert "scene not recognised from the taught view" in bb.get("reason_message")
    assert "next: the view turned +25 deg" in bb.get("reason_message")
    (searched,) = bb.get("ipe_search")
    assert searched["k"] == 1 and searched["yaw_deg"] == 0.0 and "fitness" in searched["failure"]
    assert bb.get("dT_B") is None and bb.get("ipe_iterations") == []
    assert w.events_of("ipe_search")[0]["next_yaw_deg"] == 25.0

    assert tick_until_done(ipe) == Status.FAILURE                # k = 2: recognised, not yet within alpha
    np.testing.assert_allclose(_fk_final(w), _turned(25.0) @ w.ctx.bundle.T_base_tcp_sampling, atol=1e-9)
    (it,) = bb.get("ipe_iterations")
    assert it["k"] == 2
    np.testing.assert_allclose(bb.get("dT_B"), w.registration.dT_B_true, atol=1e-9)
    assert tick_until_done(ipe) == Status.SUCCESS                # k = 3 from the estimate
    assert [i["k"] for i in bb.get("ipe_iterations")] == [2, 3]
    assert len(w.arm.accepted_moves) == 3


def test_after_the_last_search_view_the_scene_is_not_recognised():
    w = make_world(script=["not_converged"] * 3)
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    assert tick_until_done(ipe) == Status.FAILURE
    assert tick_until_done(ipe) == Status.FAILURE
    np.testing.assert_allclose(_fk_final(w), _turned(25.0) @ w.ctx.bundle.T_base_tcp_sampling, atol=1e-9)
    assert tick_until_done(ipe) == Status.FAILURE
    np.testing.assert_allclose(_fk_final(w), _turned(-25.0) @ w.ctx.bundle.T_base_tcp_sampling, atol=1e-9)
    assert bb.get("last_failure")["reason"] == "IPE_REGISTRATION_FAILED"
    assert "any search view: +0, +25, -25 deg" in bb.get("last_failure")["message"]
    assert [s["yaw_deg"] for s in bb.get("ipe_search")] == [0.0, 25.0, -25.0]
    assert [s["k"] for s in bb.get("ipe_search")] == [1, 2, 3]
    assert bb.get("dT_B") is None


def test_the_search_never_starts_once_the_scene_was_recognised():
    w = make_world(script=["exact", "not_converged"])
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    assert tick_until_done(ipe) == Status.FAILURE and bb.get("reason") == "IPE_NOT_CONVERGED"
    assert tick_until_done(ipe) == Status.FAILURE
    assert bb.get("last_failure")["reason"] == "IPE_REGISTRATION_FAILED"
    assert bb.get("ipe_search") == []


@pytest.mark.parametrize("angles", [[0.0], [120.0], [25.0, -95.0]])
def test_search_angles_are_checked(angles):
    with pytest.raises(ValueError, match="search angles"):
        IPEParams(search_yaw_deg=angles)


def test_dead_camera_fails_before_moving():
    w = make_world()
    w.camera.drop()
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    assert tick_until_done(ipe) == Status.FAILURE
    assert bb.get("reason") == "DRIVER_LOST"
    assert w.arm.move_calls == []


def test_arm_lost_during_the_move():
    w = make_world(arm_polls=None)
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    ipe.tick_once()
    assert ipe.status == Status.RUNNING
    w.arm.drop()
    ipe.tick_once()
    assert ipe.status == Status.FAILURE
    assert bb.get("reason") == "DRIVER_LOST"


def test_refused_move_maps_to_execution_fault():
    w = make_world()
    w.arm.refuse_next_move("BUSY", "a motion is already running")
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    assert tick_until_done(ipe) == Status.FAILURE
    assert bb.get("reason") == "EXECUTION_FAULT"
    assert "BUSY" in bb.get("reason_message")
    assert bb.get("motions") == []


def test_failed_move_is_execution_fault():
    w = make_world()
    w.arm.fail_motion(0, "PROTECTIVE_STOP", "collision detected")
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    assert tick_until_done(ipe) == Status.FAILURE
    assert bb.get("reason") == "EXECUTION_FAULT"
    assert "collision detected" in bb.get("reason_message")
    assert w.camera.captures == 0


def test_timeout_during_the_move_stops_the_arm():
    w = make_world(arm_polls=None, fake_clock=True)
    ipe = IPEIteration("ipe", w.ctx, IPEParams(timeout_s=10.0))
    ipe.tick_once()
    w.clock.advance(11.0)
    ipe.tick_once()
    assert ipe.status == Status.FAILURE
    assert bb.get("reason") == "TIMEOUT"
    assert w.arm.stop_calls == [w.arm.accepted_moves[0].id]


def _gated_world(**kw):
    gate = threading.Event()
    return make_world(camera=FakeCamera(gate=gate), **kw), gate


def test_timeout_during_registration_abandons_the_worker():
    w, gate = _gated_world(fake_clock=True)
    ipe = IPEIteration("ipe", w.ctx, IPEParams(timeout_s=10.0))
    try:
        tick_while(ipe, lambda: any(e.get("state") == "registering" for e in w.events_of("ipe")))
        assert ipe.status == Status.RUNNING
        ipe.tick_once()
        assert ipe.status == Status.RUNNING       # ticks do not block on the capture
        w.clock.advance(11.0)
        ipe.tick_once()
        assert ipe.status == Status.FAILURE
        assert bb.get("reason") == "TIMEOUT"
        assert w.arm.stop_calls == []               # the arm was not moving
    finally:
        gate.set()


def test_preemption_during_the_move_stops_the_arm():
    w = make_world(arm_polls=None)
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    ipe.tick_once()
    ipe.tick_once()
    assert ipe.status == Status.RUNNING
    ipe.stop(Status.INVALID)
    assert w.arm.stop_calls == [w.arm.accepted_moves[0].id]
    assert bb.get("reason") is None


def test_preemption_during_registration_discards_its_result():
    w, gate = _gated_world()
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    try:
        tick_while(ipe, lambda: any(e.get("state") == "registering" for e in w.events_of("ipe")))
        ipe.stop(Status.INVALID)
        assert w.arm.stop_calls == []
    finally:
        gate.set()
    deadline = time.monotonic() + 10.0
    while any(t.name.startswith("ipe-1") for t in threading.enumerate()) and time.monotonic() < deadline:
        time.sleep(0.005)
    assert not any(t.name.startswith("ipe-1") for t in threading.enumerate())
    assert len(w.registration.calls) == 1          # the abandoned worker ran to its end...
    assert bb.get("ipe_iterations") == [] and bb.get("dT_B") is None   # ...but nothing was applied
    assert ipe.status == Status.INVALID
