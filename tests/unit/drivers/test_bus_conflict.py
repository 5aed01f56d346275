"""Impostor-proof clients (issue 12, DESIGN.md §7): a request answered by more than one replier
is DRIVER_CONFLICT and never obeyed; a client bound to its driver (the zenoh id in the driver's
liveliness token) refuses replies from any other session; two drivers' tokens at connect are a
conflict. Real zenoh sessions on loopback: peers (the default profile) and through a router."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager

import numpy as np
import pytest
import zenoh

from drivers.bus import messages as protocol
from drivers.bus import session as bus
from drivers.bus.client import ZenohArmClient, connect_clients
from drivers.bus.control import claim_control
from drivers.bus.serve import serve_drivers
from drivers.bus.session import BusConfig, free_tcp_port, open_session, query, query_all, wait_connected
from drivers.interfaces import DriverError
from drivers.sim.arm import SimArm
from drivers.sim.base import SimBase
from drivers.sim.config import load_world_config
from drivers.sim.world import SimWorld
from mmpa_bt.reasons import ErrorCode
from tests.fakes.bus_fakes import FakeArm, Impostor
from tests.fakes.clock import wait_until

ROBOT = "r1"


def _listener(port: int) -> BusConfig:
    return BusConfig(mode="peer", listen=[f"tcp/127.0.0.1:{port}"], connect=[], scouting_delay_ms=0)


@contextmanager
def two_servers_one_runner() -> Iterator[tuple[zenoh.Session, zenoh.Session, zenoh.Session]]:
    """``(driver, impostor, runner)`` in the default loopback profile: the driver and the
    impostor each listen on a loopback port, the runner connects to both (peers do not relay
    for each other, so this is how a second replier reaches a runner without a router)."""
    p1, p2 = free_tcp_port(), free_tcp_port()
    runner_cfg = BusConfig(mode="peer", listen=[], connect=[f"tcp/127.0.0.1:{p1}", f"tcp/127.0.0.1:{p2}"],
                           scouting_delay_ms=0)
    with open_session(_listener(p1)) as driver, open_session(_listener(p2)) as impostor, \
            open_session(runner_cfg) as runner:
        assert wait_until(lambda: len(runner.info.peers_zid()) == 2, 10.0)
        yield driver, impostor, runner


@contextmanager
def through_a_router(n_clients: int) -> Iterator[tuple[zenoh.Session, list[zenoh.Session]]]:
    """``(router, clients)``: a zenoh router listening on loopback and ``n_clients`` client-mode
    sessions connected to it (the topology of the secure profile and of the fault rig)."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with ExitStack() as stack:
        router = stack.enter_context(open_session(BusConfig(mode="router", listen=[endpoint], connect=[],
                                                            scouting_delay_ms=0)))
        clients = [stack.enter_context(open_session(BusConfig(mode="client", listen=[], connect=[endpoint],
                                                              scouting_delay_ms=0)))
                   for _ in range(n_clients)]
        for c in clients:
            assert wait_connected(c, 10.0)
        yield router, clients


def _reply(text: bytes):
    def cb(q: zenoh.Query) -> None:
        with q:
            q.reply(q.key_expr, text)
    return cb


def _wait_repliers(session, key: str, n: int) -> None:
    """Until ``n`` sessions answer ``key`` (declarations propagate asynchronously)."""
    assert wait_until(lambda: len({a.replier for a in query_all(session, key, b"{}", 1.0)}) >= n, 10.0)


def zid(session: zenoh.Session) -> str:
    return str(session.zid())


# --------------------------------------------------------------------- the query itself

def test_two_repliers_are_a_conflict_naming_both_and_no_reply_is_returned():
    with two_servers_one_runner() as (driver, impostor, runner):
        qs = [driver.declare_queryable("t/x", _reply(b"real")), impostor.declare_queryable("t/x", _reply(b"fake"))]
        _wait_repliers(runner, "t/x", 2)
        with pytest.raises(DriverError) as e:
            query(runner, "t/x", b"{}", timeout_s=5.0)
        assert e.value.code == ErrorCode.DRIVER_CONFLICT
        assert zid(driver) in e.value.message and zid(impostor) in e.value.message
        assert "no reply obeyed" in e.value.message
        # bound to the driver: still a conflict (the impostor's reply is never obeyed)
        with pytest.raises(DriverError) as e:
            query(runner, "t/x", b"{}", timeout_s=5.0, replier=zid(driver))
        assert e.value.code == ErrorCode.DRIVER_CONFLICT
        # a broadcast sees both
        assert sorted(a.payload for a in query_all(runner, "t/x", b"{}", 5.0)) == [b"fake", b"real"]
        for q in qs:
            q.undeclare()


def test_a_reply_from_another_session_than_the_bound_one_is_refused(sessions):
    server, client = sessions
    qa = server.declare_queryable("t/x", _reply(b"fake"))
    _wait_repliers(client, "t/x", 1)
    assert query(client, "t/x", b"{}", 5.0, replier=zid(server)) == b"fake"
    with pytest.raises(DriverError) as e:
        query(client, "t/x", b"{}", 5.0, replier="feedc0de")
    assert e.value.code == ErrorCode.DRIVER_CONFLICT
    assert f"reply from zenoh session {zid(server)}, bound to zenoh session feedc0de" in e.value.message
    qa.undeclare()


def test_two_queryables_of_one_session_are_a_conflict(sessions):
    server, client = sessions
    qs = [server.declare_queryable("t/x", _reply(b"a")), server.declare_queryable("t/x", _reply(b"b"))]
    assert wait_until(lambda: len(query_all(client, "t/x", b"{}", 1.0)) == 2, 10.0)
    with pytest.raises(DriverError) as e:
        query(client, "t/x", b"{}", 5.0)
    assert e.value.code == ErrorCode.DRIVER_CONFLICT and "2 replies from" in e.value.message
    for q in qs:
        q.undeclare()


def test_a_silent_second_queryable_costs_the_timeout_then_the_one_reply_is_used():
    with two_servers_one_runner() as (driver, impostor, runner):
        held: list[zenoh.Query] = []      # the impostor holds its queries: zenoh ends them at the timeout
        qs = [driver.declare_queryable("t/x", _reply(b"real")), impostor.declare_queryable("t/x", held.append)]
        assert wait_until(lambda: (query_all(runner, "t/x", b"{}", 0.2), len(held))[1] > 0, 10.0)
        held.clear()
        t0 = time.monotonic()
        assert query(runner, "t/x", b"{}", timeout_s=0.3, replier=zid(driver)) == b"real"
        assert time.monotonic() - t0 >= 0.25
        held.clear()
        for q in qs:
            q.undeclare()


def test_through_a_router_the_replier_is_the_driver_not_the_router():
    with through_a_router(3) as (router, (driver, impostor, runner)):
        qa = driver.declare_queryable("t/x", _reply(b"real"))
        _wait_repliers(runner, "t/x", 1)
        (answer,) = query_all(runner, "t/x", b"{}", 5.0)
        assert answer.replier == zid(driver) != zid(router)
        assert query(runner, "t/x", b"{}", 5.0, replier=zid(driver)) == b"real"
        qi = impostor.declare_queryable("t/x", _reply(b"fake"))
        _wait_repliers(runner, "t/x", 2)
        with pytest.raises(DriverError) as e:
            query(runner, "t/x", b"{}", 5.0, replier=zid(driver))
        assert e.value.code == ErrorCode.DRIVER_CONFLICT and zid(impostor) in e.value.message
        assert zid(router) not in e.value.message
        qa.undeclare()
        qi.undeclare()


# ------------------------------------------------------------------- binding at connect

def test_the_client_binds_to_the_session_in_the_drivers_token(sessions):
    server, client = sessions
    with serve_drivers(server, ROBOT, arm=FakeArm()) as served, ZenohArmClient(client, ROBOT) as arm:
        assert arm.wait_alive(10.0)
        assert arm.bound_id == served.session_id == zid(server)
        assert served.token_declared("arm")
        assert bus.live_tokens(client, protocol.alive_pattern(ROBOT, "arm")) == {
            protocol.driver_alive_key(ROBOT, "arm", zid(server))}
        arm.get_state()


def test_two_drivers_tokens_at_connect_are_a_conflict():
    with two_servers_one_runner() as (driver, impostor, runner):
        with serve_drivers(driver, ROBOT, arm=FakeArm()):
            fake = Impostor(impostor, ROBOT, token=True)
            pattern = protocol.alive_pattern(ROBOT, "arm")
            assert wait_until(lambda: len(bus.live_tokens(runner, pattern)) == 2, 10.0)
            with ZenohArmClient(runner, ROBOT) as arm, pytest.raises(DriverError) as e:
                arm.wait_alive(10.0)
            assert e.value.code == ErrorCode.DRIVER_CONFLICT
            assert zid(driver) in e.value.message and zid(impostor) in e.value.message
            assert arm.bound_id is None
            with connect_clients(runner, ROBOT) as clients, pytest.raises(DriverError) as e:
                clients.arm.get_state()        # the first request binds: the same refusal
            assert e.value.code == ErrorCode.DRIVER_CONFLICT
            fake.close()


def test_an_impostor_alone_after_binding_is_refused():
    """The bound driver's token stays but its queryable is gone; an impostor (with a token of its
    own, declared after binding) answers alone: its reply is refused, never obeyed."""
    with two_servers_one_runner() as (driver, impostor, runner):
        token = bus.AliveToken(driver, protocol.driver_alive_key(ROBOT, "arm", zid(driver)))
        with ZenohArmClient(runner, ROBOT) as arm:
            assert arm.wait_alive(10.0) and arm.bound_id == zid(driver)
            fake = Impostor(impostor, ROBOT, token=True)
            _wait_repliers(runner, protocol.key(ROBOT, "arm", "state"), 1)
            with pytest.raises(DriverError) as e:
                arm.get_state()
            assert e.value.code == ErrorCode.DRIVER_CONFLICT
            assert f"reply from zenoh session {zid(impostor)}, bound to zenoh session {zid(driver)}" in e.value.message
            assert "state" in fake.hits and arm.bound_id == zid(driver)
            fake.close()
        token.close()


def test_a_bound_client_whose_driver_went_never_asks_the_impostor_that_came():
    with two_servers_one_runner() as (driver, impostor, runner):
        served = serve_drivers(driver, ROBOT, arm=FakeArm())
        with ZenohArmClient(runner, ROBOT) as arm:
            assert arm.wait_alive(10.0)
            arm.get_state()
            served.close()
            fake = Impostor(impostor, ROBOT, token=True)
            assert wait_until(lambda: arm._watcher.present == {
                protocol.driver_alive_key(ROBOT, "arm", zid(impostor))}, 10.0)
            assert not arm.is_alive() and not arm.wait_alive(0.05)
            with pytest.raises(DriverError) as e:
                arm.get_state()
            assert e.value.code == ErrorCode.DRIVER_LOST and fake.hits == []
            fake.close()


def test_a_forged_token_naming_the_driver_does_not_make_the_forger_obeyed():
    """Tokens are only names: a stranger declaring ``alive/<the driver's id>`` still answers with
    its own zenoh id, which the client refuses."""
    with two_servers_one_runner() as (driver, impostor, runner):
        with serve_drivers(driver, ROBOT, arm=FakeArm()):
            forged = bus.AliveToken(impostor, protocol.driver_alive_key(ROBOT, "arm", zid(driver)))
            fake = Impostor(impostor, ROBOT)
            _wait_repliers(runner, protocol.key(ROBOT, "arm", "state"), 2)
            with ZenohArmClient(runner, ROBOT) as arm:
                assert arm.wait_alive(10.0) and arm.bound_id == zid(driver)
                with pytest.raises(DriverError) as e:
                    arm.get_state()
                assert e.value.code == ErrorCode.DRIVER_CONFLICT
            fake.close()
            forged.close()


# ------------------------------------------- the simulated arm and an impostor (issue 12 Show)

@pytest.fixture(params=["peers", "router"])
def sim_with_impostor(request):
    """The simulated arm and base served on one session, a runner bound to them and holding the
    claim, and an impostor answering ``arm/state`` and ``arm/move_joints`` that the runner reaches:
    in the default loopback profile (peers) and through a router."""
    with ExitStack() as stack:
        if request.param == "peers":
            driver, impostor, runner = stack.enter_context(two_servers_one_runner())
        else:
            _router, (driver, impostor, runner) = stack.enter_context(through_a_router(3))
        world = SimWorld(load_world_config(None, seed=0))
        stack.enter_context(serve_drivers(driver, ROBOT, arm=SimArm(world), base=SimBase(world)))
        clients = stack.enter_context(connect_clients(runner, ROBOT, timeout_s=5.0))
        assert clients.arm.wait_alive(10.0) and clients.base.wait_alive(10.0)
        claim = stack.enter_context(claim_control(runner, ROBOT, timeout_s=5.0))
        clients.use_claim(claim.claim_id)
        assert clients.arm.get_state() is not None      # bound, no impostor yet
        fake = Impostor(impostor, ROBOT)
        stack.callback(fake.close)
        _wait_repliers(runner, protocol.key(ROBOT, "arm", "state"), 2)
        yield world, clients, fake, zid(driver), zid(impostor)


def test_two_repliers_give_driver_conflict_and_the_arm_never_moves_on_the_impostors_word(sim_with_impostor):
    world, clients, fake, driver_id, impostor_id = sim_with_impostor
    q0 = world.q_true().copy()
    starts0 = len(world.truth()["motion_starts_wall"])
    with pytest.raises(DriverError) as e:
        clients.arm.get_state()
    assert e.value.code == ErrorCode.DRIVER_CONFLICT
    assert driver_id in e.value.message and impostor_id in e.value.message
    # a runner's step (read the state, then move from it) stops at the read: nothing is commanded
    with pytest.raises(DriverError) as e:
        q = clients.arm.get_state().q
        clients.arm.move_joints(np.stack([q, q + 0.2]), np.array([0.0, 1.0]))
    assert e.value.code == ErrorCode.DRIVER_CONFLICT
    assert np.array_equal(world.q_true(), q0) and len(world.truth()["motion_starts_wall"]) == starts0
    assert "state" in fake.hits and "move_joints" not in fake.hits


def test_a_move_answered_twice_is_refused_and_the_real_arm_is_stopped(sim_with_impostor):
    world, clients, fake, _driver_id, _impostor_id = sim_with_impostor
    q0 = world.q().copy()
    goal = q0 + np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(DriverError) as e:       # never the impostor's motion id
        clients.arm.move_joints(np.stack([q0, goal]), np.array([0.0, 2.0]))
    assert e.value.code == ErrorCode.DRIVER_CONFLICT and "stop sent to arm/stop" in e.value.message
    # the command reached the real arm too (it is the runner's own): it was stopped at once
    assert wait_until(lambda: not world.truth()["arm_moving"], 5.0)
    (motion,) = world.truth()["motions"].values()
    assert motion["end_cause"] == "stopped"
    assert np.max(np.abs(world.q_true() - goal)) > 0.4


def test_once_the_impostor_leaves_the_bound_driver_is_obeyed_again(sim_with_impostor):
    world, clients, fake, driver_id, _impostor_id = sim_with_impostor
    fake.close()
    assert wait_until(lambda: _state_or_none(clients.arm) is not None, 10.0)
    assert clients.arm.bound_id == driver_id
    assert np.allclose(clients.arm.get_state().q, world.q())


def _state_or_none(arm):
    try:
        return arm.get_state()
    except DriverError:
        return None
