"""Control of served drivers (drivers.bus.control, DESIGN.md §7): one claimant, its own
token, the deadman, stop before everything, bounded requests, a driver's token withdrawn
while it is not alive."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from drivers.bus import messages as protocol
from drivers.bus import session as bus
from drivers.bus.bounds import MotionBounds
from drivers.bus.client import connect_clients
from drivers.bus.control import ControlClaim, NotInControl, claim_control
from drivers.bus.serve import serve_drivers
from drivers.bus.session import AliveToken, RunnerPresence
from drivers.interfaces import DriverError, MotionState
from mmpa_bt.geometry import T_from_xyzrpy
from tests.fakes.bus_fakes import FakeArm, FakeBase
from tests.fakes.clock import wait_until

ROBOT = "r1"
DEADMAN_S = 0.25


class Robot:
    """Fake arm and base served on the server session (real clock), with a deadman."""

    def __init__(self, server_session, **kwargs):
        self.arm = FakeArm()
        self.base = FakeBase(duration_s=30.0)
        self.server = serve_drivers(server_session, ROBOT, arm=self.arm, base=self.base, deadman_s=DEADMAN_S, **kwargs)

    def close(self):
        self.server.close()


class Runner:
    """A runner on its own zenoh session: clients, and (optionally) the claim."""

    def __init__(self, cfg, claim: bool = True):
        self.session = bus.open_raw(cfg)
        assert bus.wait_connected(self.session, 10.0)
        self.clients = connect_clients(self.session, ROBOT, timeout_s=5.0)
        assert self.clients.arm.wait_alive(10.0) and self.clients.base.wait_alive(10.0)   # no camera here
        self.claim: ControlClaim | None = None
        if claim:
            self.claim = claim_control(self.session, ROBOT, timeout_s=5.0)
            self.clients.use_claim(self.claim.claim_id)

    def start_arm_motion(self, duration_s: float = 30.0) -> str:
        q0 = self.clients.arm.get_state().q
        return self.clients.arm.move_joints(np.stack([q0, q0 + 0.2]), np.array([0.0, duration_s]))

    def close(self):
        if self.claim is not None:
            self.claim.close()
        self.clients.close()
        bus.close_session(self.session)


@pytest.fixture
def robot(sessions):
    r = Robot(sessions[0])
    yield r
    r.close()


@pytest.fixture
def runner_cfg(configs):
    return configs[1]


@pytest.fixture
def runner(robot, runner_cfg):
    r = Runner(runner_cfg)
    yield r
    r.close()


# ---------------------------------------------------------------------------- claim

def test_claimant_moves_and_a_second_runner_is_refused(robot, runner, runner_cfg):
    motion_id = runner.start_arm_motion()
    assert robot.arm.motion_status(motion_id).state == MotionState.RUNNING
    other = Runner(runner_cfg, claim=False)
    try:
        with pytest.raises(NotInControl) as e:
            claim_control(other.session, ROBOT, timeout_s=5.0)
        assert e.value.code == "NOT_IN_CONTROL"
        assert f"runner session {runner.claim.session_id}" in e.value.message
        assert robot.arm.motion_status(motion_id).state == MotionState.RUNNING    # the claimant goes on
        assert robot.server.gate.claimant.session == runner.claim.session_id
    finally:
        other.close()


def test_motion_without_the_claim_is_refused_and_the_driver_not_called(robot, runner, runner_cfg):
    stranger = Runner(runner_cfg, claim=False)
    try:
        calls_before = list(robot.arm.calls)
        for start in (lambda: stranger.start_arm_motion(),
                      lambda: stranger.clients.base.navigate(T_from_xyzrpy([1, 0, 0, 0, 0, 0]))):
            with pytest.raises(DriverError) as e:
                start()
            assert e.value.code == "NOT_IN_CONTROL"
        stranger.clients.use_claim("0123456789abcdef")          # a made-up claim id
        with pytest.raises(DriverError) as e:
            stranger.start_arm_motion()
        assert e.value.code == "NOT_IN_CONTROL" and "another claim id" in e.value.message
        assert "move_joints" not in robot.arm.calls[len(calls_before):]
        assert "navigate" not in robot.base.calls
        stranger.clients.arm.stop()            # stop needs no claim: anyone may stop
        assert robot.arm.stop_count == 1
    finally:
        stranger.close()


def test_nobody_in_control_refuses_motion(robot, runner_cfg):
    r = Runner(runner_cfg, claim=False)
    try:
        with pytest.raises(DriverError) as e:
            r.start_arm_motion()
        assert e.value.code == "NOT_IN_CONTROL" and "nobody holds" in e.value.message
    finally:
        r.close()


def test_claim_needs_the_sessions_own_token(robot, sessions):
    _, client = sessions
    # the driver's token is declared after its queryables: once seen here, claim is served
    with bus.LivelinessWatcher(client, protocol.alive_pattern(ROBOT, "arm")) as arm_token:
        assert arm_token.wait_alive(5.0)
    with pytest.raises(DriverError) as e:
        bus.request(client, protocol.key(ROBOT, "arm", "claim"),
                    {"session": "feedc0de", "claim_id": "x1"}, timeout_s=5.0)
    assert e.value.code == "NOT_IN_CONTROL" and "runner/feedc0de/alive" in e.value.message
    assert robot.server.gate.claimant is None


def test_release_frees_the_robot_for_the_next_runner(robot, runner, runner_cfg):
    runner.start_arm_motion()
    runner.claim.close()
    runner.claim = None
    assert wait_until(lambda: robot.arm.stop_count >= 1)          # released: its motion stopped
    assert robot.server.gate.claimant is None
    nxt = Runner(runner_cfg)
    try:
        assert robot.server.gate.claimant.session == nxt.claim.session_id
        nxt.start_arm_motion()
    finally:
        nxt.close()


def test_release_by_a_stranger_is_refused(robot, runner, sessions):
    with pytest.raises(DriverError) as e:
        bus.request(sessions[1], protocol.key(ROBOT, "arm", "release"), {"claim_id": "nope"}, timeout_s=5.0)
    assert e.value.code == "NOT_IN_CONTROL"
    assert robot.server.gate.claimant.session == runner.claim.session_id


# ------------------------------------------------------------------ runner loss

def test_claimants_token_loss_stops_the_arm_despite_stray_tokens(robot, runner, sessions):
    """Any other token (an old-style runner token, another session's) must not keep a lost
    runner's motions going: supervision follows the claimant's own token."""
    _, other = sessions
    strays = [AliveToken(other, f"mmpa/{ROBOT}/runner/alive"), RunnerPresence(other, ROBOT)]
    try:
        motion_id = runner.start_arm_motion()
        nav_id = runner.clients.base.navigate(T_from_xyzrpy([2.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
        runner.claim._token.close()                   # the runner's token goes (its process died)
        assert wait_until(lambda: robot.arm.stop_count == 1 and robot.base.cancelled == [nav_id], 5.0)
        assert robot.arm.motion_status(motion_id).state == MotionState.STOPPED
        assert robot.server.gate.claimant is None      # and the claim with it
        with pytest.raises(DriverError) as e:          # a resumed runner may not move again
            runner.start_arm_motion()
        assert e.value.code == "NOT_IN_CONTROL"
    finally:
        for t in strays:
            t.close()


def test_runner_session_crash_stops_the_arm(robot, runner):
    runner.start_arm_motion()
    t0 = time.monotonic()
    runner.session.close()                    # the whole runner session goes at once
    assert wait_until(lambda: robot.arm.stop_count == 1, 5.0)
    assert time.monotonic() - t0 < 2.0


# --------------------------------------------------------------------- deadman

def _manual_claim(session) -> tuple[RunnerPresence, str]:
    """A claim without a heartbeat: a runner that hangs right after claiming."""
    presence = RunnerPresence(session, ROBOT)
    claim_id = "deadbeef00000001"
    bus.request(session, protocol.key(ROBOT, "arm", "claim"), {"session": presence.session_id, "claim_id": claim_id},
                timeout_s=5.0)
    return presence, claim_id


def test_deadman_stops_a_motion_when_the_heartbeat_stops(robot, runner_cfg):
    r = Runner(runner_cfg, claim=False)
    presence, claim_id = _manual_claim(r.session)
    try:
        r.clients.use_claim(claim_id)
        t_start = time.monotonic()
        motion_id = r.start_arm_motion()
        assert wait_until(lambda: robot.arm.stop_count == 1, 5.0)
        latency = time.monotonic() - t_start
        assert DEADMAN_S * 0.9 <= latency < DEADMAN_S + 0.5, latency
        assert robot.arm.motion_status(motion_id).state == MotionState.STOPPED
        assert robot.server.gate.deadman_stops == 1
        assert robot.server.gate.claimant is not None       # a hang is not a loss: the claim stays
    finally:
        presence.close()
        r.close()


def test_deadman_leaves_an_arm_at_rest_alone(robot, runner_cfg):
    """A late heartbeat after the motion ended (the runner computing, e.g. registering) stops nothing."""
    r = Runner(runner_cfg, claim=False)
    presence, claim_id = _manual_claim(r.session)
    try:
        r.clients.use_claim(claim_id)
        motion_id = r.start_arm_motion(duration_s=0.05)
        assert wait_until(lambda: robot.arm.motion_status(motion_id).done, 5.0)
        assert not wait_until(lambda: robot.arm.stop_count > 0, 3 * DEADMAN_S)
        assert robot.server.gate.deadman_stops == 0
        assert robot.arm.motion_status(motion_id).state == MotionState.SUCCEEDED
    finally:
        presence.close()
        r.close()


def test_heartbeat_keeps_a_motion_going(robot, runner):
    motion_id = runner.start_arm_motion(duration_s=1.0)
    assert wait_until(lambda: robot.arm.motion_status(motion_id).state != MotionState.RUNNING, 5.0)
    assert robot.arm.motion_status(motion_id).state == MotionState.SUCCEEDED
    assert robot.arm.stop_count == 0 and robot.server.gate.deadman_stops == 0


def test_deadman_window_must_be_positive(sessions):
    with pytest.raises(ValueError, match="deadman_s"):
        serve_drivers(sessions[0], ROBOT, arm=FakeArm(), deadman_s=0.0)


# ------------------------------------------------------------------- stop first

def test_stop_does_not_wait_behind_a_slow_call(robot, runner):
    runner.start_arm_motion()
    release = threading.Event()
    real_get_state = robot.arm.get_state

    def slow_get_state():
        release.wait(10.0)
        return real_get_state()

    robot.arm.get_state = slow_get_state            # holds the arm's queue and the server lock
    busy = threading.Thread(target=runner.clients.arm.get_state, daemon=True)     # answered once released
    busy.start()
    try:
        t0 = time.monotonic()
        runner.clients.arm.stop()
        assert time.monotonic() - t0 < 1.0
        assert robot.arm.stop_count == 1
    finally:
        release.set()
        busy.join(10.0)


def test_empty_stop_payload_stops_everything(robot, runner, sessions):
    _, other = sessions
    runner.start_arm_motion()
    nav_id = runner.clients.base.navigate(T_from_xyzrpy([2.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    bus.query(other, protocol.key(ROBOT, "arm", "stop"), b"", timeout_s=5.0)      # no JSON at all
    assert robot.arm.stop_count == 1
    bus.query(other, protocol.robot_stop_key(ROBOT), b"", timeout_s=5.0)
    assert robot.arm.stop_count == 2 and robot.base.cancelled == [nav_id]
    with pytest.raises(DriverError) as e:         # not a free-for-all: a motion still needs a valid request
        bus.query(other, protocol.key(ROBOT, "arm", "move_joints"), b"", timeout_s=5.0)
    assert e.value.code == "BAD_REQUEST"


def test_failed_stop_is_replied_as_a_failure(robot, runner):
    runner.start_arm_motion()
    robot.arm.fail_next = DriverError("EXECUTION_FAULT", "stop command failed (test)")
    with pytest.raises(DriverError) as e:
        runner.clients.arm.stop()
    assert e.value.code == "EXECUTION_FAULT" and "stop command failed" in e.value.message


# ---------------------------------------------------------------------- bounds

@pytest.mark.parametrize("q_t, match", [
    ((np.zeros((2, 6)), np.array([0.0, 1e300])), "max_motion_s"),
    ((np.zeros((20_001, 6)), np.linspace(0.0, 100.0, 20_001)), "max_joint_waypoints"),
])
def test_unbounded_joint_motions_are_refused(robot, runner, q_t, match):
    with pytest.raises(DriverError) as e:
        runner.clients.arm.move_joints(*q_t)
    assert e.value.code == "OUT_OF_BOUNDS" and match in e.value.message
    assert "move_joints" not in robot.arm.calls


def test_oversized_request_is_refused_before_parsing(sessions):
    server, client = sessions
    r = Robot(server, bounds=MotionBounds(max_request_bytes=10_000))
    try:
        clients = connect_clients(client, ROBOT, timeout_s=5.0)
        assert clients.arm.wait_alive(10.0)
        with claim_control(client, ROBOT, timeout_s=5.0) as claim:
            clients.use_claim(claim.claim_id)
            with pytest.raises(DriverError) as e:
                clients.arm.move_joints(np.zeros((500, 6)), np.linspace(0.0, 10.0, 500))
            assert e.value.code == "OUT_OF_BOUNDS" and "max_request_bytes = 10000" in e.value.message
        clients.close()
        assert "move_joints" not in r.arm.calls
    finally:
        r.close()


@pytest.mark.parametrize("goal, match", [
    ([1e6, 0.0, 0.0, 0.0, 0.0, 0.0], "max_goal_distance_m"),
    ([1.0, 0.0, 0.0, 90.0, 0.0, 0.0], "max_goal_tilt_deg"),
    ([1.0, 0.0, 0.0, 0.0, 8.0, 30.0], "max_goal_tilt_deg"),
    ([1.0, 0.0, 0.5, 0.0, 0.0, 0.0], "max_goal_z_m"),
])
def test_unbounded_base_goals_are_refused(robot, runner, goal, match):
    with pytest.raises(DriverError) as e:
        runner.clients.base.navigate(T_from_xyzrpy(goal))
    assert e.value.code == "OUT_OF_BOUNDS" and match in e.value.message
    assert "navigate" not in robot.base.calls


# ------------------------------------------------------------------ driver health

def test_token_withdrawn_while_the_driver_is_not_alive(robot, runner):
    robot.arm.alive = False
    assert wait_until(lambda: not runner.clients.arm.is_alive(), 5.0)
    with pytest.raises(DriverError) as e:
        runner.clients.arm.get_state()
    assert e.value.code == "DRIVER_LOST"
    assert runner.clients.base.is_alive()          # only that driver's token
    robot.arm.alive = True
    assert wait_until(lambda: runner.clients.arm.is_alive(), 5.0)
    assert runner.clients.arm.get_state().q.shape == (6,)
