"""``mmpa doctor --robot CFG``: check everything a run needs and say what to do (DESIGN.md §9).

The doctor reaches the drivers over the bus as the runner does (drivers.bus.client, the robot
config's bus profile; a simulated robot is started in-process first), but only reads: it claims
no control and moves nothing. It gathers the facts once (:func:`gather`: each driver's liveliness
and one request each: the arm state, ``DoctorOptions.captures`` camera captures, the base pose, the
simulator's truth) and runs every check of mmpa_bt.app.doctor_checks on them.

Exit status (:meth:`DoctorReport.exit_code`): 0 when no line FAILs (WARN passes: it marks what
could not be verified or is ageing; ``--strict`` makes a WARN fail too), 1 otherwise; a robot
config that does not load exits 2 before any check (the CLI). Clock offset: a driver that
reports its host's wall clock (the UR arm state's ``extra.host_time_s``, a RealSense frame's
``meta.host_time``) is compared with ours at the midpoint of the request, +- half its round trip.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from typing import Any

from mmpa_bt.app.doctor_checks import CHECKS, CheckResult, DoctorOptions, Facts, Verdict

__all__ = ["DoctorReport", "doctor_session", "gather", "run_doctor", "run_doctor_on"]


@dataclass
class DoctorReport:
    """The lines of one doctor run, in table order."""

    robot_id: str
    results: list[CheckResult]
    strict: bool = False

    @property
    def ok(self) -> bool:
        bad = {Verdict.FAIL, Verdict.WARN} if self.strict else {Verdict.FAIL}
        return not any(r.verdict in bad for r in self.results)

    def exit_code(self) -> int:
        return 0 if self.ok else 1

    def counts(self) -> dict[str, int]:
        return {v.value: sum(r.verdict == v for r in self.results) for v in Verdict}

    def as_dict(self) -> dict[str, Any]:
        return {"robot": self.robot_id, "ok": self.ok, "strict": self.strict, "counts": self.counts(),
                "checks": [r.as_dict() for r in self.results]}

    def result(self, name: str) -> CheckResult:
        """The line named ``name`` (KeyError when there is none)."""
        for r in self.results:
            if r.name == name:
                return r
        raise KeyError(name)


def _clock_sample(facts: Facts, driver: str, host_time: Any, t_send: float, t_recv: float) -> None:
    if isinstance(host_time, (int, float)):
        facts.clock.append((driver, float(host_time) - 0.5 * (t_send + t_recv), 0.5 * (t_recv - t_send)))


def gather(cfg: Any, session: Any, options: DoctorOptions, facts: Facts) -> Facts:
    """Fill ``facts`` from the robot's drivers on ``session`` (read-only requests; nothing raises:
    every failure lands in the matching ``*_error``)."""
    from drivers.bus import messages as protocol
    from drivers.bus.client import connect_clients
    from drivers.bus.session import request
    from drivers.interfaces import DriverError

    # requests get the robot's own deadline, a capture at least capture_timeout_s (the first one of the
    # simulator builds its scene; a RealSense may still be settling its exposure); the liveliness wait is the doctor's
    clients = connect_clients(session, cfg.robot_id, timeout_s=max(cfg.request_timeout_s, options.timeout_s))
    clients.camera.timeout_s = max(clients.camera.timeout_s, options.capture_timeout_s)
    try:
        deadline = time.monotonic() + options.timeout_s
        for c in (clients.arm, clients.camera, clients.base):
            try:
                facts.alive[c.driver] = c.wait_alive(max(0.0, deadline - time.monotonic()))
            except DriverError as exc:          # DRIVER_CONFLICT: two drivers' tokens
                facts.alive[c.driver] = False
                facts.alive_error[c.driver] = f"{exc.code}: {exc.message}"
        if facts.alive["arm"]:
            try:
                t0 = time.time()
                facts.arm_state = clients.arm.get_state()
                _clock_sample(facts, "arm", (facts.arm_state.extra or {}).get("host_time_s"), t0, time.time())
            except DriverError as exc:
                facts.arm_error = f"{exc.code}: {exc.message}"
        if facts.alive["camera"]:
            try:
                for _ in range(max(1, options.captures)):
                    t0 = time.time()
                    frame = clients.camera.capture()
                    facts.frames.append(frame)
                meta = frame.meta or {}
                _clock_sample(facts, "camera", meta.get("host_time", meta.get("host_time_s")), t0, time.time())
            except DriverError as exc:
                facts.camera_error = f"{exc.code}: {exc.message}"
        if facts.alive["base"]:
            try:
                facts.base_pose = clients.base.get_pose()
            except DriverError as exc:
                facts.base_error = f"{exc.code}: {exc.message}"
        if facts.is_sim:
            try:
                facts.sim_truth = request(session, protocol.sim_truth_key(cfg.robot_id), {}, clients.arm.timeout_s)
            except DriverError as exc:
                facts.sim_error = f"{exc.code}: {exc.message}"
    finally:
        clients.close()
    return facts


def run_doctor_on(cfg: Any, session: Any, options: DoctorOptions | None = None, bus_detail: str = "",
                  bus_error: str | None = None) -> DoctorReport:
    """Every check against the drivers reachable on ``session`` (None: the bus could not be opened,
    ``bus_error`` says why; the driver lines then fail)."""
    options = options or DoctorOptions()
    facts = Facts(cfg=cfg, is_sim=cfg.kind == "sim", bus_detail=bus_detail, bus_error=bus_error)
    if session is not None:
        gather(cfg, session, options, facts)
    else:
        for driver in ("arm", "camera", "base"):
            facts.alive[driver] = False
            facts.alive_error[driver] = "no bus session"
    return DoctorReport(cfg.robot_id, [check(facts, options) for check in CHECKS], strict=options.strict)


def _bus_profile_problem(cfg: Any) -> tuple[str, str | None]:
    """(what the robot config's bus profile is, why it cannot be used or None)."""
    from mmpa_bt.app.bus_profile import bus_config_for
    from mmpa_bt.errors import ConfigurationError

    if cfg.kind == "sim" and cfg.bus.profile == "loopback" and cfg.bus.config is None:
        return "in-process simulator over loopback zenoh (scouting off)", None
    try:
        bus_config_for(cfg, "runner")
    except ConfigurationError as exc:
        return "", str(exc)
    if cfg.bus.profile == "secure":
        return f"secure: router {cfg.bus.router}, certificates {cfg.resolve(cfg.bus.certs)}", None
    return f"loopback: {cfg.resolve(cfg.bus.config)}", None


@contextmanager
def doctor_session(cfg: Any, stack: ExitStack, timeout_s: float = 5.0) -> Iterator[tuple[Any, str, str | None]]:
    """``(session or None, bus detail, bus problem)`` for the robot: a simulated robot is started
    in-process (its drivers served on one loopback session, the doctor on another, as connect_robot
    does, without claiming control); a real one is reached with the robot config's bus profile."""
    from drivers.bus.session import BusError, loopback_pair, open_session, wait_connected
    from mmpa_bt.app.bus_profile import bus_config_for

    detail, problem = _bus_profile_problem(cfg)
    if cfg.kind == "sim":
        from drivers.sim.config import load_world_config
        from drivers.sim.world import SimWorld
        from mmpa_bt.app.connection import serve_sim_robot

        try:
            world = SimWorld(load_world_config(cfg.resolve(cfg.sim.world)))
        except Exception as exc:         # the config check names it; no drivers then
            yield None, detail, problem or f"the simulated world cannot start: {exc}"
            return
        server_cfg, client_cfg = loopback_pair()
        server = stack.enter_context(open_session(server_cfg))
        client = stack.enter_context(open_session(client_cfg))
        if not wait_connected(client, 10.0):
            yield None, detail, "loopback sessions did not connect within 10 s"
            return
        stack.enter_context(serve_sim_robot(server, cfg.robot_id, world))
        yield client, detail, problem
        return
    if problem is not None:
        yield None, detail, problem
        return
    try:
        session = stack.enter_context(open_session(bus_config_for(cfg, "runner")))
    except BusError as exc:
        yield None, detail, f"cannot open the zenoh session: {exc}"
        return
    if not wait_connected(session, timeout_s):
        # the drivers are still looked for (a peer may appear late); the profile line names the cause
        yield session, detail, f"{detail}: no zenoh router or peer reached within {timeout_s:g} s (is the router running?)"
        return
    yield session, detail + "; connected", None


def run_doctor(cfg: Any, options: DoctorOptions | None = None) -> DoctorReport:
    """``mmpa doctor``: open the robot's bus (starting a simulated robot), run every check, close."""
    options = options or DoctorOptions()
    with ExitStack() as stack, doctor_session(cfg, stack, options.timeout_s) as (session, detail, problem):
        return run_doctor_on(cfg, session, options, bus_detail=detail, bus_error=problem)
