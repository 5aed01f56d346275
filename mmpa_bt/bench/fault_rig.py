"""Process orchestration of ``mmpa bench faults``: real processes over real zenoh, all on loopback.

One run of the bench is one :class:`Rig`::

    runner process ──tcp──▶ router process ◀──tcp── sim process (``mmpa sim --bus``) ◀──tcp── observer
    (``mmpa run``)          (zenoh "router")          listens on 127.0.0.1:Q           (this process)

- the router (``python -m mmpa_bt.bench.fault_rig router --config R.json5``) is the only link
  between the runner and the drivers, so killing or pausing it cuts that link;
- the simulated drivers run in their own process and also listen on a second port for the
  observer, whose *truth* session is connected to them directly (ground truth keeps flowing
  while the runner's link is cut); the observer's *status* session is connected to the router
  (the runner's tree status);
- a stray-token process (``fault_rig stray``) holds liveliness tokens on runner keys.

Every process gets its stdout/stderr in the run's directory (``<name>.out`` / ``<name>.err``);
:meth:`Rig.close` always resumes (SIGCONT) and then kills (SIGKILL) every process still there,
and closes every zenoh session. Times are ``time.monotonic()`` of this host (the simulator's
``wall_time`` fields are on the same clock).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from drivers.bus import messages as protocol

#: the repository root: processes run from here, so that they run this tree's code
ROOT = Path(__file__).resolve().parents[2]
LOOPBACK = "127.0.0.1"
#: zenoh link lease and keep-alives per lease of every session of the rig (as the shipped configs)
LEASE_MS = 1000
KEEP_ALIVE = 4


# ------------------------------------------------------------------------ config files

def zenoh_json5(mode: str, listen: list[int], connect: list[int], lease_ms: int = LEASE_MS) -> str:
    """A zenoh json5 config: ``mode``, listening on / connecting to 127.0.0.1 ports, scouting off."""
    cfg = {
        "mode": mode,
        "listen": {"endpoints": [f"tcp/{LOOPBACK}:{p}" for p in listen]},
        "connect": {"endpoints": [f"tcp/{LOOPBACK}:{p}" for p in connect]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": lease_ms, "keep_alive": KEEP_ALIVE}}},
    }
    return "// written by mmpa bench faults (mmpa_bt/bench/fault_rig.py)\n" + json.dumps(cfg, indent=2) + "\n"


@dataclass(frozen=True)
class RigFiles:
    """The files of one bench run (shared by its runs): world, robot config, zenoh configs."""

    world: Path
    robot: Path
    router_json5: Path
    drivers_json5: Path
    runner_json5: Path
    observer_truth_json5: Path
    observer_status_json5: Path
    router_port: int
    sim_port: int


def write_world(path: Path, speedup: float, source: Path | None = None) -> Path:
    """``configs/sim/demo_world.yaml`` with ``speedup`` (simulated s per wall s) changed."""
    from mmpa_bt.robot_config import CONFIGS

    src = source or CONFIGS / "sim" / "demo_world.yaml"
    world = yaml.safe_load(src.read_text())
    world["speedup"] = float(speedup)
    path.write_text(f"# {src.name} with speedup {speedup} (mmpa bench faults)\n" + yaml.safe_dump(world, sort_keys=False))
    return path


def write_robot_config(path: Path, bus_config: Path, world: Path) -> Path:
    """``configs/robots/sim.yaml`` as a *real* robot: its drivers are reached over ``bus_config``."""
    from mmpa_bt.robot_config import DEFAULT_ROBOT

    robot = yaml.safe_load(DEFAULT_ROBOT.read_text())
    robot["kind"] = "real"
    robot["bus"] = {"config": str(bus_config)}
    robot["sim"] = {"world": str(world)}
    path.write_text("# configs/robots/sim.yaml, kind real: drivers in another process (mmpa bench faults)\n"
                    + yaml.safe_dump(robot, sort_keys=False))
    return path


def write_rig_files(directory: Path, speedup: float, router_port: int | None = None,
                    sim_port: int | None = None) -> RigFiles:
    """Write the world, the robot config and the zenoh configs of the rig into ``directory``."""
    from drivers.bus.session import free_tcp_port

    directory.mkdir(parents=True, exist_ok=True)
    p = router_port or free_tcp_port()
    q = sim_port or free_tcp_port()
    while q == p:
        q = free_tcp_port()
    files = {
        "router_json5": zenoh_json5("router", listen=[p], connect=[]),
        "drivers_json5": zenoh_json5("peer", listen=[q], connect=[p]),
        # clients of the router: a router does not forward between the peers connected to it
        # (it takes them for a mesh that gossip would complete, and gossip is off)
        "runner_json5": zenoh_json5("client", listen=[], connect=[p]),
        "observer_truth_json5": zenoh_json5("peer", listen=[], connect=[q]),
        "observer_status_json5": zenoh_json5("client", listen=[], connect=[p]),
    }
    paths = {}
    for name, text in files.items():
        paths[name] = directory / (name.removesuffix("_json5") + ".json5")
        paths[name].write_text(text)
    world = write_world(directory / "world.yaml", speedup)
    robot = write_robot_config(directory / "robot.yaml", paths["runner_json5"], world)
    return RigFiles(world=world, robot=robot, router_port=p, sim_port=q, **paths)


# ------------------------------------------------------------------------ processes

@dataclass
class Proc:
    """A child process of the rig, with its logs and the monotonic time it was seen to exit."""

    name: str
    popen: subprocess.Popen
    stdout: Path
    stderr: Path
    started: float
    exited: float | None = None
    signals: list[tuple[float, str]] = field(default_factory=list)

    def _wait_exit_time(self) -> None:
        """Waiter thread: the exit time to the millisecond, whatever the caller's polling rate."""
        self.popen.wait()
        if self.exited is None:
            self.exited = time.monotonic()

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self) -> int | None:
        """The exit status (negative: killed by that signal) or None while it runs."""
        rc = self.popen.poll()
        if rc is not None and self.exited is None:
            self.exited = time.monotonic()
        return rc

    @property
    def alive(self) -> bool:
        return self.poll() is None

    def send(self, sig: signal.Signals) -> float:
        """Send ``sig``; returns the monotonic time just before it was sent."""
        t = time.monotonic()
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass
        self.signals.append((t, sig.name))
        return t

    def wait_exit(self, timeout_s: float) -> int | None:
        """Poll until the process exits or ``timeout_s`` passes; its status or None."""
        deadline = time.monotonic() + timeout_s
        while True:
            rc = self.poll()
            if rc is not None or time.monotonic() >= deadline:
                return rc
            time.sleep(0.01)

    def wait_output(self, text: str, timeout_s: float) -> bool:
        """Poll the stdout log until it holds ``text`` (True), the process exits or time runs out."""
        deadline = time.monotonic() + timeout_s
        while True:
            if text in _read(self.stdout):
                return True
            if self.poll() is not None or time.monotonic() >= deadline:
                return text in _read(self.stdout)
            time.sleep(0.02)

    def close(self) -> None:
        """Resume it (a stopped process cannot die otherwise) and kill it; reap it."""
        if self.poll() is None:
            for sig in (signal.SIGCONT, signal.SIGKILL):
                try:
                    os.kill(self.pid, sig)
                except ProcessLookupError:
                    break
            try:
                self.popen.wait(timeout=10)
            except subprocess.TimeoutExpired:   # pragma: no cover - SIGKILL is not refused
                pass
            self.poll()

    def tail(self, n: int = 20) -> str:
        """The last ``n`` lines of stderr (for diagnosis)."""
        return "\n".join(_read(self.stderr).splitlines()[-n:])


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except FileNotFoundError:
        return ""


def python_argv(*args: str) -> list[str]:
    """``python -u <args>`` with this interpreter."""
    return [sys.executable, "-u", *args]


def mmpa_argv(*args: str) -> list[str]:
    """The ``mmpa`` command of this tree (``python -m mmpa_bt.app.cli``)."""
    return python_argv("-m", "mmpa_bt.app.cli", *args)


def start_process(name: str, argv: list[str], log_dir: Path) -> Proc:
    """Start ``argv`` in its own session (a Ctrl-C of the bench does not reach it), from the
    repository root, with stdout/stderr in ``log_dir/<name>.out`` / ``.err``."""
    log_dir.mkdir(parents=True, exist_ok=True)
    out, err = log_dir / f"{name}.out", log_dir / f"{name}.err"
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("COLUMNS", "160")
    with open(out, "wb") as fo, open(err, "wb") as fe:
        popen = subprocess.Popen(argv, cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stdout=fo, stderr=fe,
                                 start_new_session=True)
    (log_dir / f"{name}.cmd").write_text(" ".join(argv) + "\n")
    proc = Proc(name=name, popen=popen, stdout=out, stderr=err, started=time.monotonic())
    threading.Thread(target=proc._wait_exit_time, name=f"wait-{name}", daemon=True).start()
    return proc


# ------------------------------------------------------------------------ the observer

class Observer:
    """The bench's view of a run: ground truth and fault injection straight from the simulator
    process (``truth`` session, connected to its port Q), and the runner's tree status through
    the router (``status`` session). Node statuses are kept per path as last published."""

    def __init__(self, files: RigFiles, robot_id: str = "sim"):
        from drivers.bus import messages as protocol
        from drivers.bus.session import BusConfig, open_raw

        self.robot_id = robot_id
        self._truth_key = protocol.sim_truth_key(robot_id)
        self._fault_key = protocol.extra_key(robot_id, "sim/fault")
        self._lock = threading.Lock()
        self.nodes: dict[str, str] = {}
        self.events: list[tuple[float, dict[str, Any]]] = []
        self.truth_session = open_raw(BusConfig.from_file(files.observer_truth_json5, scouting_delay_ms=0))
        try:
            self.status_session = open_raw(BusConfig.from_file(files.observer_status_json5, scouting_delay_ms=0))
        except Exception:
            self.truth_session.close()
            raise
        self._sub = self.status_session.declare_subscriber(protocol.runner_status_key(robot_id), self._on_status)

    def _on_status(self, sample: Any) -> None:
        try:
            msg = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with self._lock:
            self.events.append((time.monotonic(), msg))
            for node in msg.get("nodes") or []:
                self.nodes[str(node.get("path"))] = str(node.get("status"))

    def node_status(self, name: str) -> str | None:
        """The last published status of the node whose path ends with ``/name`` (or is ``name``)."""
        with self._lock:
            for path, status in self.nodes.items():
                if path == name or path.endswith("/" + name):
                    return status
        return None

    def truth(self, timeout_s: float = 0.5, **request: Any) -> dict[str, Any] | None:
        """The simulator's ground truth, or None when it does not answer in time."""
        from drivers.bus.session import request as bus_request
        from drivers.interfaces import DriverError

        try:
            return bus_request(self.truth_session, self._truth_key, request, timeout_s)
        except DriverError:
            return None

    def inject(self, **fields: Any) -> dict[str, Any]:
        """A simulator fault (``mmpa/<robot>/sim/fault``); raises DriverError when refused."""
        from drivers.bus.session import request as bus_request

        return bus_request(self.truth_session, self._fault_key, fields, 2.0)

    def liveliness_present(self, key_expr: str, timeout_s: float = 0.5) -> list[str]:
        """Tokens matching ``key_expr`` seen through the router now."""
        import zenoh

        try:
            replies = self.status_session.liveliness().get(key_expr, timeout=timeout_s)
            return [str(r.ok.key_expr) for r in replies if r.ok is not None]
        except zenoh.ZError:
            return []

    def close(self) -> None:
        for undeclare in (self._sub.undeclare,):
            try:
                undeclare()
            except Exception:
                pass
        for s in (self.status_session, self.truth_session):
            _close_bounded(s)


def _close_bounded(session: Any, timeout_s: float = 5.0) -> None:
    """Close a zenoh session on a helper thread; give up waiting after ``timeout_s`` (a hung peer)."""
    t = threading.Thread(target=lambda: _quiet(session.close), daemon=True)
    t.start()
    t.join(timeout_s)


def _quiet(fn: Callable[[], Any]) -> None:
    try:
        fn()
    except Exception:
        pass


# ------------------------------------------------------------------------ the rig

class RigError(RuntimeError):
    """A process of the rig did not come up; the message points at its logs."""


class Rig:
    """Router + simulator + observer of one run (a context manager); runners started on demand.
    ``seed``: the simulator's seed (parking error, sensor noise) for this run."""

    def __init__(self, files: RigFiles, run_dir: Path, robot_id: str = "sim", seed: int | None = None):
        self.files = files
        self.seed = seed
        self.run_dir = run_dir
        self.robot_id = robot_id
        self.router: Proc | None = None
        self.sim: Proc | None = None
        self.observer: Observer | None = None
        self.procs: list[Proc] = []

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _start(self, name: str, argv: list[str]) -> Proc:
        p = start_process(name, argv, self.run_dir)
        self.procs.append(p)
        return p

    def start(self, timeout_s: float = 30.0) -> None:
        """Start the router and the simulator; return when the observer sees both (the simulator's
        truth directly, its drivers' tokens through the router)."""
        self.router = self._start("router", python_argv("-m", "mmpa_bt.bench.fault_rig", "router",
                                                        "--config", str(self.files.router_json5)))
        if not self.router.wait_output(ROUTER_READY, timeout_s):
            raise RigError(f"the zenoh router did not start (see {self.router.stderr})")
        seed = [] if self.seed is None else ["--seed", str(self.seed)]
        self.sim = self._start("sim", mmpa_argv("sim", "--world", str(self.files.world),
                                                "--bus", str(self.files.drivers_json5), *seed))
        self.observer = Observer(self.files, self.robot_id)
        deadline = time.monotonic() + timeout_s
        while True:
            if self.sim.poll() is not None:
                raise RigError(f"mmpa sim exited with {self.sim.poll()} (see {self.sim.stderr}): {self.sim.tail(5)}")
            if (self.observer.truth(timeout_s=0.5) is not None
                    and self.observer.liveliness_present(protocol.alive_pattern(self.robot_id, "arm"))
                    and self.observer.liveliness_present(protocol.alive_pattern(self.robot_id, "camera"))):
                return
            if time.monotonic() >= deadline:
                raise RigError(f"the simulator was not reachable within {timeout_s:.0f} s (see {self.sim.stderr})")
            time.sleep(0.05)

    def start_runner(self, name: str, task: Path) -> Proc:
        """``mmpa run TASK --robot ROBOT.yaml --out RUN_DIR/<name>`` (not quiet: its progress
        lines, with their times, go to ``<name>.out`` for diagnosis)."""
        return self._start(name, mmpa_argv("run", str(task), "--robot", str(self.files.robot),
                                           "--out", str(self.run_dir / name)))

    def start_stray(self, keys: list[str], timeout_s: float = 15.0) -> Proc:
        """A process holding liveliness tokens on ``keys`` (through the router); returns when they are seen."""
        args = ["-m", "mmpa_bt.bench.fault_rig", "stray", "--config", str(self.files.runner_json5)]
        for k in keys:
            args += ["--key", k]
        p = self._start("stray", python_argv(*args))
        deadline = time.monotonic() + timeout_s
        assert self.observer is not None
        while True:
            seen = set()
            for k in keys:
                seen.update(self.observer.liveliness_present(k))
            if set(keys) <= seen:
                return p
            if p.poll() is not None or time.monotonic() >= deadline:
                raise RigError(f"the stray token process did not declare {keys} (see {p.stderr})")
            time.sleep(0.05)

    def close(self) -> None:
        """Resume and kill every process still running; close the observer's sessions."""
        for p in reversed(self.procs):
            p.close()
        if self.observer is not None:
            self.observer.close()
            self.observer = None


# ------------------------------------------------------------------------ entry points

ROUTER_READY = "zenoh router ready"
STRAY_READY = "stray tokens declared"


def _wait_for_termination() -> None:
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: done.set())
    while not done.wait(1.0):
        pass


def router_main(config: Path) -> int:
    """A zenoh router (mode "router") on the endpoints of ``config`` until SIGTERM/SIGINT."""
    from drivers.bus.session import BusConfig, open_session

    with open_session(BusConfig.from_file(config, mode="router")):
        print(f"{ROUTER_READY} ({config})", flush=True)
        _wait_for_termination()
    return 0


def stray_main(config: Path, keys: list[str]) -> int:
    """A session that holds liveliness tokens on ``keys`` until SIGTERM/SIGINT (or SIGKILL)."""
    from drivers.bus.session import BusConfig, declare_alive, open_session

    with open_session(BusConfig.from_file(config)) as session:
        tokens = [declare_alive(session, k) for k in keys]
        print(f"{STRAY_READY}: {', '.join(keys)}", flush=True)
        _wait_for_termination()
        for t in tokens:
            t.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mmpa_bt.bench.fault_rig", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("router", help="a zenoh router on the endpoints of a json5 config")
    r.add_argument("--config", type=Path, required=True)
    s = sub.add_parser("stray", help="hold liveliness tokens on the given keys")
    s.add_argument("--config", type=Path, required=True)
    s.add_argument("--key", action="append", required=True)
    a = parser.parse_args(argv)
    if a.cmd == "router":
        return router_main(a.config)
    return stray_main(a.config, a.key)


if __name__ == "__main__":
    sys.exit(main())
