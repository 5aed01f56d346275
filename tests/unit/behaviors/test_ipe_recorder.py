"""IPEIteration hands each registered capture to ``ctx.recorder`` with its poses and verdict; a
recorder that fails costs the iteration nothing; no recorder changes nothing."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from py_trees.common import Status

from behaviors import blackboard as bb
from behaviors.ipe import IPEIteration
from mmpa_bt.geometry import T_from_xyzrpy, inv_T
from mmpa_bt.ipe import Alpha
from mmpa_bt.task.nodes import IPEParams
from tests.fakes.fake_bundle import T_TCP_CAMERA
from tests.fakes.harness import fresh_blackboard_fixture, make_world, tick_until_done

fresh_blackboard = pytest.fixture(autouse=True)(fresh_blackboard_fixture)

PARAMS = IPEParams(alpha=Alpha(translation_m=0.002, rotation_deg=0.5), timeout_s=60.0)
KEYS = {"k", "q_capture", "T_base_tcp", "T_base_camera_k", "T_base_camera_0", "init_T_target_source",
        "T_target_source", "converged", "degenerate", "failure", "fitness", "dT_C", "dT_B", "verdict", "alpha",
        "max_base_offset", "search_yaw_deg", "search_views_left"}


class ListRecorder:
    def __init__(self) -> None:
        self.calls: list[tuple[Any, dict[str, Any]]] = []

    def on_iteration(self, frame: Any, data: dict[str, Any]) -> None:
        self.calls.append((frame, data))


def _world_with_recorder(**kwargs):
    w = make_world(**kwargs)
    w.ctx.recorder = ListRecorder()
    return w


def test_two_iterations_are_recorded_with_poses_estimate_and_verdict() -> None:
    w = _world_with_recorder()
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    assert tick_until_done(ipe) == Status.FAILURE
    assert tick_until_done(ipe) == Status.SUCCESS
    calls = w.ctx.recorder.calls
    assert [d["k"] for _, d in calls] == [1, 2]
    assert [d["verdict"] for _, d in calls] == ["not_converged", "converged"]
    for (frame, data), it in zip(calls, bb.get("ipe_iterations")):
        assert set(data) >= KEYS
        assert frame is w.registration.calls[data["k"] - 1]["source"]        # the frame that was registered
        np.testing.assert_allclose(data["T_base_tcp"], w.ctx.kinematics.fk(data["q_capture"]), atol=1e-12)
        np.testing.assert_allclose(data["T_base_camera_k"], np.asarray(data["T_base_tcp"]) @ T_TCP_CAMERA, atol=1e-12)
        np.testing.assert_allclose(data["dT_C"], inv_T(np.asarray(data["T_target_source"])), atol=1e-12)
        np.testing.assert_allclose(data["dT_B"], it["dT_B"], atol=1e-12)
        np.testing.assert_allclose(data["init_T_target_source"], np.eye(4))
        assert data["alpha"] == {"translation_m": 0.002, "rotation_deg": 0.5}
        assert data["max_base_offset"] == {"translation_m": 1.0, "tilt_deg": 15.0}
    # k = 1 looks from the taught view while the scene is not recognised: 2 search views left
    assert calls[0][1]["search_yaw_deg"] == 0.0 and calls[0][1]["search_views_left"] == 2
    assert calls[1][1]["search_yaw_deg"] is None and calls[1][1]["search_views_left"] is None


@pytest.mark.parametrize(("script", "verdict", "reason"), [
    (["not_converged"], "search", "IPE_NOT_CONVERGED"),
    (["degenerate"], "degenerate", "IPE_DEGENERATE"),
    ([inv_T(T_from_xyzrpy([2.0, 0.0, 0.0, 0.0, 0.0, 0.0]))], "implausible", "IPE_REGISTRATION_FAILED"),
])
def test_failed_iterations_are_recorded_with_their_verdict(script, verdict: str, reason: str) -> None:
    w = _world_with_recorder(script=script)
    assert tick_until_done(IPEIteration("ipe", w.ctx, PARAMS)) == Status.FAILURE
    assert bb.get("reason") == reason
    [(_, data)] = w.ctx.recorder.calls
    assert data["verdict"] == verdict
    assert (data["dT_C"] is None) == (verdict != "implausible")


def test_the_last_search_view_records_registration_failed() -> None:
    w = _world_with_recorder(script=["not_converged"])
    params = IPEParams(alpha=PARAMS.alpha, timeout_s=60.0, search_yaw_deg=[])
    assert tick_until_done(IPEIteration("ipe", w.ctx, params)) == Status.FAILURE
    assert bb.get("reason") == "IPE_REGISTRATION_FAILED"
    assert [d["verdict"] for _, d in w.ctx.recorder.calls] == ["registration_failed"]


def test_a_failing_recorder_costs_the_iteration_nothing() -> None:
    w = make_world()

    class Broken:
        def on_iteration(self, frame: Any, data: dict[str, Any]) -> None:
            raise OSError("disk full")

    w.ctx.recorder = Broken()
    ipe = IPEIteration("ipe", w.ctx, PARAMS)
    assert tick_until_done(ipe) == Status.FAILURE and bb.get("reason") == "IPE_NOT_CONVERGED"
    assert tick_until_done(ipe) == Status.SUCCESS
    assert [e["k"] for e in w.events_of("ipe_record_failed")] == [1, 2]
    assert "disk full" in w.events_of("ipe_record_failed")[0]["error"]
