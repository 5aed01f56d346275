"""The secure profile tried as an attacker would: real router, simulator and runner processes.

:class:`SecureStack` starts, on loopback, ``mmpa router`` and ``mmpa sim`` with the secure
profile of a fresh certificate directory (``mmpa certs init``), and runs a taught task with
``mmpa run`` as the robot's runner. The checks then open sessions of their own with other
certificates (the monitor's, a stranger's signed by the same CA, another robot's, one of a
foreign CA, none) and show what each can and cannot do. Every check is a :class:`Check`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from drivers.bus import messages as protocol
from drivers.bus.certs import CertificateAuthority, common_name, init_certificates
from drivers.bus.secure import SecureProfile
from drivers.bus.session import BusConfig, BusError, close_session, free_tcp_port, open_raw, request
from drivers.interfaces import DriverError
from mmpa_bt.bench.fault_rig import Proc, mmpa_argv, start_process, write_world

ROBOT_ID = "sim"
READY_TIMEOUT_S = 60.0


@dataclass
class Check:
    """One line of the security table."""

    name: str
    passed: bool
    detail: str

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "passed": bool(self.passed), "detail": self.detail}


class StackError(RuntimeError):
    """The secure stack did not come up (the message names the process and its log)."""


def write_secure_robot(path: Path, certs_dir: Path, router: str, world: Path) -> Path:
    """``configs/robots/sim.yaml`` as a real robot reached over the secure profile."""
    from mmpa_bt.robot_config import DEFAULT_ROBOT

    robot = yaml.safe_load(DEFAULT_ROBOT.read_text())
    robot["kind"] = "real"
    robot["bus"] = {"profile": "secure", "certs": str(certs_dir), "router": router}
    robot["sim"] = {"world": str(world)}
    path.write_text("# configs/robots/sim.yaml over the secure profile (mmpa bench security)\n"
                    + yaml.safe_dump(robot, sort_keys=False))
    return path


class SecureStack:
    """Router and simulator processes in the secure profile, and client sessions by certificate."""

    def __init__(self, out: Path):
        self.out = out
        self.certs = out / "certs"
        self.router = f"tls/127.0.0.1:{free_tcp_port()}"
        self.procs: list[Proc] = []
        self.profile = SecureProfile(robot_id=ROBOT_ID, certs_dir=self.certs, router=self.router)
        self.robot_yaml = out / "robot-secure.yaml"
        self._sessions: list[Any] = []

    def __enter__(self) -> SecureStack:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        init_certificates(self.certs, ROBOT_ID)
        ca = CertificateAuthority.load(self.certs)
        # subjects the deployment does not know: signed by the same CA, or for another robot
        ca.write_pair(self.certs, "stranger", common_name("stranger", ROBOT_ID))
        ca.write_pair(self.certs, "other-runner", common_name("runner", "other_robot"))
        ca.write_pair(self.certs, "other-arm", common_name("arm", "other_robot"))
        # a foreign CA that issues a certificate with the runner's very subject
        foreign = self.out / "foreign-ca"
        foreign.mkdir(parents=True, exist_ok=True)
        rogue = CertificateAuthority.create(ROBOT_ID)
        rogue.write_pair(foreign, "runner", common_name("runner", ROBOT_ID))
        world = write_world(self.out / "world.yaml", speedup=20.0)
        write_secure_robot(self.robot_yaml, self.certs, self.router, world)
        logs = self.out / "logs"
        self.procs.append(router := start_process("router", mmpa_argv("router", "--robot", str(self.robot_yaml)), logs))
        if not router.wait_output("zenoh router ready", READY_TIMEOUT_S):
            raise StackError(f"the router did not start: {router.tail()}")
        self.procs.append(sim := start_process("sim", mmpa_argv("sim", "--robot", str(self.robot_yaml)), logs))
        if not sim.wait_output("served on", READY_TIMEOUT_S):
            raise StackError(f"the simulator did not start: {sim.tail()}")

    def open(self, cert_stem: str) -> Any:
        """A client session of the router presenting ``cert_stem`` (closed with the stack)."""
        session = open_raw(BusConfig(settings=self.profile.client_settings(cert_stem), secure=True, scouting_delay_ms=0))
        self._sessions.append(session)
        deadline = time.monotonic() + 10.0
        while not session.info.routers_zid():
            if time.monotonic() > deadline:
                raise StackError(f"the {cert_stem} session did not reach the router")
            time.sleep(0.01)
        return session

    def open_with(self, settings: dict[str, Any]) -> Any:
        """A session from raw zenoh settings (to try configurations the profile would not make)."""
        session = open_raw(BusConfig(settings=settings, scouting_delay_ms=0))
        self._sessions.append(session)
        return session

    def close(self) -> None:
        for s in reversed(self._sessions):
            close_session(s)
        self._sessions.clear()
        for p in reversed(self.procs):
            p.close()


def _truth_q(session: Any) -> list[float]:
    reply = request(session, protocol.sim_truth_key(ROBOT_ID), {}, 5.0)
    return [round(float(v), 9) for v in reply["q"]]


def _try(session: Any, key: str, payload: dict[str, Any] | None, timeout_s: float = 2.0) -> str:
    """``"reply"`` when anything answered ``key`` (a success or an error reply: either way a driver
    saw the request), else ``"no reply"``."""
    data = protocol.encode_request(payload)
    replies = list(session.get(key, payload=data, timeout=timeout_s))
    return "reply" if replies else "no reply"


def _commands(q: list[float]) -> list[tuple[str, dict[str, Any] | None]]:
    """Motion, stop, claim and configuration requests an attacker would send (well-formed)."""
    target = [q[0] + 0.3, *q[1:]]
    return [
        (protocol.key(ROBOT_ID, "arm", "claim"), {}),
        (protocol.key(ROBOT_ID, "arm", "move_joints"), {"q": [q, target], "t_s": [0.0, 2.0], "claim": "x"}),
        (protocol.key(ROBOT_ID, "arm", "stop"), {}),
        (protocol.key(ROBOT_ID, "base", "navigate"), {"T_map_mobile": [[1, 0, 0, 1], [0, 1, 0, 0], [0, 0, 1, 0],
                                                                       [0, 0, 0, 1]], "claim": "x"}),
        (protocol.robot_stop_key(ROBOT_ID), {}),
        (protocol.sim_fault_key(ROBOT_ID), {"kind": "protective_stop"}),
    ]


def check_no_certificate(stack: SecureStack) -> Check:
    """A client without a certificate, one of a foreign CA, and plain TCP cannot connect."""
    tried = {}
    base = {"mode": "client", "listen/endpoints": [], "scouting/multicast/enabled": False,
            "scouting/gossip/enabled": False}
    ca = str(stack.certs / "ca.pem")
    foreign = stack.out / "foreign-ca"
    attempts = {
        "no certificate": {**base, "connect/endpoints": [stack.router],
                           "transport/link/tls": {"root_ca_certificate": ca}},
        "foreign CA, runner's subject": {**base, "connect/endpoints": [stack.router], "transport/link/tls": {
            "root_ca_certificate": ca, "enable_mtls": True, "connect_certificate": str(foreign / "runner.pem"),
            "connect_private_key": str(foreign / "runner.key")}},
        "plain tcp": {**base, "connect/endpoints": ["tcp/" + stack.router.removeprefix("tls/")]},
    }
    for what, settings in attempts.items():
        try:
            stack.open_with(settings)
            tried[what] = "CONNECTED"
        except BusError:
            tried[what] = "refused"
    ok = all(v == "refused" for v in tried.values())
    return Check("secure: a client without a valid certificate cannot connect", ok,
                 "; ".join(f"{k}: {v}" for k, v in tried.items()))


def check_cannot_command(stack: SecureStack, runner: Any) -> list[Check]:
    """Monitor, stranger (same CA) and another robot's runner get no reply to commands; the arm stays."""
    out = []
    for stem, label in (("monitor", "the monitor"), ("stranger", "a stranger signed by the same CA"),
                        ("other-runner", "another robot's runner")):
        session = stack.open(stem)
        q0 = _truth_q(runner)
        answers = {key.split("/", 2)[2]: _try(session, key, payload) for key, payload in _commands(q0)}
        q1 = _truth_q(runner)
        replied = [k for k, v in answers.items() if v == "reply"]
        ok = not replied and q0 == q1
        out.append(Check(f"secure: {label} cannot command", ok,
                         f"{len(answers)} command requests, {len(replied)} answered ({', '.join(replied) or 'none'}); "
                         f"arm joints {'unchanged' if q0 == q1 else f'MOVED {q0} -> {q1}'}"))
    return out


def check_impostors(stack: SecureStack, runner: Any) -> list[Check]:
    """Queryables and tokens declared under the robot's keys by certificates that may not serve them."""
    out = []
    keys = [protocol.key(ROBOT_ID, "arm", m) for m in ("state", "move_joints", "claim")]
    sim_zid = None
    for reply in runner.get(protocol.key(ROBOT_ID, "arm", "state"), payload=b'{"v": 1}', timeout=3.0):
        if reply.ok is not None:
            sim_zid = str(reply.replier_id.zid) if reply.replier_id is not None else None
    for stem, label in (("monitor", "the monitor"), ("stranger", "a stranger"), ("other-arm", "another robot's arm"),
                        ("camera", "this robot's camera driver")):
        session = stack.open(stem)
        hits: list[str] = []

        def on_query(query: Any, hits: list[str] = hits) -> None:
            hits.append(str(query.key_expr))    # list.append is atomic
            query.reply(query.key_expr, b'{"v": 1, "ok": true, "motion_id": "impostor"}')

        queryables = [session.declare_queryable(k, on_query) for k in keys]
        token = session.liveliness().declare_token(protocol.alive_key(ROBOT_ID, "arm") + "/impostor")
        time.sleep(0.3)    # let a (wrongly) admitted declaration propagate before asking
        repliers = set()
        for _ in range(10):
            for reply in runner.get(protocol.key(ROBOT_ID, "arm", "state"), payload=b'{"v": 1}', timeout=3.0):
                if reply.ok is not None and reply.replier_id is not None:
                    repliers.add(str(reply.replier_id.zid))
        tokens = [str(r.ok.key_expr) for r in runner.liveliness().get(f"mmpa/{ROBOT_ID}/arm/**", timeout=2.0)
                  if r.ok is not None]
        impostor_tokens = [t for t in tokens if t.endswith("/impostor")]
        ok = not hits and repliers == {sim_zid} and not impostor_tokens
        out.append(Check(f"secure: an impostor arm of {label} is refused by the router", ok,
                         f"10 arm/state requests: repliers {sorted(repliers)} (the simulator is {sim_zid}); "
                         f"impostor queried {len(hits)} times; impostor tokens seen {len(impostor_tokens)}"))
        token.undeclare()
        for q in queryables:
            q.undeclare()
    return out


def check_monitor_reads(stack: SecureStack, status_seen: int) -> Check:
    monitor = stack.open("monitor")
    state = _try(monitor, protocol.key(ROBOT_ID, "arm", "state"), {})
    tokens = [str(r.ok.key_expr) for r in monitor.liveliness().get(f"mmpa/{ROBOT_ID}/**", timeout=2.0) if r.ok is not None]
    ok = status_seen > 0 and state == "reply" and bool(tokens)
    return Check("secure: a monitor can read status", ok,
                 f"{status_seen} runner/status messages received during the run; arm/state: {state}; "
                 f"{len(tokens)} liveliness tokens visible")


@contextmanager
def status_listener(stack: SecureStack) -> Iterator[Callable[[], int]]:
    """The monitor's subscription to ``runner/status``; yields a counter of the messages seen."""
    monitor = stack.open("monitor")
    seen: list[int] = []
    sub = monitor.declare_subscriber(protocol.runner_status_key(ROBOT_ID), lambda s: seen.append(len(s.payload.to_bytes())))
    try:
        yield lambda: len(seen)
    finally:
        sub.undeclare()


def check_run(stack: SecureStack, task: Path, timeout_s: float = 300.0) -> tuple[Check, int]:
    """``mmpa run TASK`` as the robot's runner over the secure profile; returns the check and the
    number of status messages the monitor saw meanwhile."""
    with status_listener(stack) as count:
        proc = start_process("runner", mmpa_argv("run", str(task), "--robot", str(stack.robot_yaml),
                                                 "--out", str(stack.out / "run"), "--quiet"), stack.out / "logs")
        stack.procs.append(proc)
        code = proc.wait_exit(timeout_s)
        seen = count()
    report_path = stack.out / "run" / "report.json"
    report = json.loads(report_path.read_text()) if report_path.is_file() else {}
    ok = code == 0 and report.get("status") == "success"
    detail = f"mmpa run exit {code}, status {report.get('status')!r}" + (
        f", reason {report.get('reason')}: {report.get('reason_message')}" if report.get("reason") else "")
    if not ok:
        detail += f" | {proc.tail(5)}"
    return Check("secure: the robot's runner completes a task", ok, detail), seen


def check_listen_refused(out: Path) -> Check:
    """``mmpa sim --listen tcp/0.0.0.0:PORT`` without the secure profile exits 2 and names the endpoint."""
    endpoint = f"tcp/0.0.0.0:{free_tcp_port()}"
    proc = start_process("sim-listen-any", mmpa_argv("sim", "--listen", endpoint), out / "logs")
    code = proc.wait_exit(60.0)
    if code is None:
        proc.close()
    err = proc.stderr.read_text() if proc.stderr.is_file() else ""
    lines = [x for x in err.splitlines() if x.strip()]
    ok = code == 2 and len(lines) == 1 and endpoint in lines[0] and "Traceback" not in err
    return Check("loopback: --listen beyond loopback without the secure profile is refused", ok,
                 f"exit {code}: {lines[0] if lines else '(no message)'}")


def _impostor_arm(session: Any, hits: list[str]) -> list[Any]:
    """Queryables answering ``arm/state`` and ``arm/move_joints`` as a fake arm would."""
    from mmpa_bt.geometry import T_from_xyzrpy

    state = {"q": [0.3, -1.0, 1.0, -1.0, -1.0, 0.3], "moving": False, "stamp": 0.0, "extra": {},
             "T_base_tcp": T_from_xyzrpy([0.4, 0.0, 0.3, 180.0, 0.0, 0.0]).tolist()}
    fields = {"state": state, "move_joints": {"motion_id": "impostor-motion"}}

    def answer(query: Any, method: str) -> None:
        hits.append(method)
        query.reply(query.key_expr, protocol.encode_ok(fields[method]))

    return [session.declare_queryable(protocol.key(ROBOT_ID, "arm", m), lambda q, m=m: answer(q, m)) for m in fields]


def check_loopback_conflict() -> list[Check]:
    """The default real topology (every process a client of one loopback router, no TLS): an
    impostor arm beside the simulated one gives DRIVER_CONFLICT, and the arm does not move on its word."""
    from drivers.bus.client import connect_clients
    from drivers.bus.control import claim_control
    from drivers.bus.session import open_session
    from mmpa_bt.app.connection import SimOptions, _sim_world, serve_sim_robot
    from mmpa_bt.robot_config import load_robot_config

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"

    def client() -> BusConfig:
        return BusConfig(mode="client", listen=[], connect=[endpoint], scouting_delay_ms=0)

    checks = []
    world = _sim_world(load_robot_config(), SimOptions(seed=0))
    with open_session(BusConfig(mode="router", listen=[endpoint], connect=[], scouting_delay_ms=0)), \
            open_session(client()) as drivers, open_session(client()) as runner, open_session(client()) as stranger, \
            serve_sim_robot(drivers, ROBOT_ID, world):
        clients = connect_clients(runner, ROBOT_ID, timeout_s=3.0)
        try:
            missing = clients.wait_alive(10.0)
            if missing:
                raise StackError(f"loopback drivers not alive: {missing}")
            with claim_control(runner, ROBOT_ID, drivers=("arm", "base"), timeout_s=3.0) as claim:
                clients.use_claim(claim.claim_id)
                hits: list[str] = []
                impostor = _impostor_arm(stranger, hits)
                deadline = time.monotonic() + 5.0
                while len(bus_repliers(runner, protocol.key(ROBOT_ID, "arm", "state"))) < 2 \
                        and time.monotonic() < deadline:
                    time.sleep(0.02)
                q0 = world.truth()["q"]
                hits.clear()
                outcomes = {}
                for what, call in (("arm/state", clients.arm.get_state),
                                   ("arm/move_joints", lambda: clients.arm.move_joints(
                                       [list(q0), [q0[0] + 0.3, *q0[1:]]], [0.0, 2.0]))):
                    try:
                        call()
                        outcomes[what] = "OBEYED"
                    except DriverError as exc:
                        outcomes[what] = str(exc.code)
                q1 = world.truth()["q"]
                moved = max(abs(a - b) for a, b in zip(q0, q1))
                for qa in impostor:
                    qa.undeclare()
        finally:
            clients.close()
    ok = all(v == "DRIVER_CONFLICT" for v in outcomes.values()) and moved < 0.01
    checks.append(Check("loopback: two repliers give DRIVER_CONFLICT, never a motion on the impostor's word", ok,
                        "; ".join(f"{k}: {v}" for k, v in outcomes.items())
                        + f"; impostor asked {len(hits)} times; true joints moved {moved * 1000:.1f} mrad "
                          f"(the runner's own request also reached the real arm, which was stopped at once)"))
    return checks


def bus_repliers(session: Any, key: str) -> set[str]:
    """The zenoh ids of the sessions that answer ``key`` now."""
    return {str(r.replier_id.zid) for r in session.get(key, payload=protocol.encode_request({}), timeout=2.0)
            if r.replier_id is not None}
