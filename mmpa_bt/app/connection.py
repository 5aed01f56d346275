"""A connection to a robot's drivers over zenoh: the simulated robot in-process, or a real one.

For a robot config of kind ``sim`` the simulated world and its arm, camera and base
drivers are started in this process and served on a loopback zenoh session; the
runner reaches them through a second session, exactly as it reaches real drivers.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mmpa_bt.errors import DriverFault
from mmpa_bt.robot_config import RobotConfig


class RobotConnectionError(DriverFault, RuntimeError):
    """The drivers could not be reached (not alive within the timeout)."""


@dataclass
class SimOptions:
    """Overrides for the simulated world: seed, a fixed parking error [x, y, yaw]
    (m, m, deg) instead of a drawn one, real-time motion, a world config file.

    ``monitor_connect``: loopback endpoints of monitors that the runner's in-process session
    also connects to (``mmpa monitor`` listens on ``tcp/127.0.0.1:7448`` for a simulated robot);
    zenoh retries in the background, so a monitor may start before or after the run."""

    seed: int | None = None
    parking_error_xy_yaw: tuple[float, float, float] | None = None
    realtime: bool = False
    world: Path | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    monitor_connect: tuple[str, ...] = ()

    def world_overrides(self) -> dict[str, Any]:
        over: dict[str, Any] = dict(self.extra)
        if self.seed is not None:
            over["seed"] = self.seed
        if self.realtime:
            over["speedup"] = 1.0
        return over


@dataclass
class RobotConnection:
    """What the runner and the teach command use: the clients and, in simulation, truth."""

    robot_id: str
    clients: Any                     # drivers.interfaces.Clients (arm, camera, base)
    session: Any                     # the runner's zenoh session
    timeout_s: float
    is_sim: bool
    world: Any = None                # the in-process SimWorld, when simulated
    claim: Any = None                # drivers.bus.control.ControlClaim: this connection's hold on arm + base

    def reclaim(self) -> None:
        """Claim the arm and the base anew after the drivers ended this connection's claim (its
        liveliness token lapsed, e.g. a process starved past the zenoh lease): the old claim is
        closed, a new one made and the clients use it. A motion that was stopped stays stopped.
        Raises ``NotInControl`` when another runner holds them meanwhile."""
        from drivers.bus.control import claim_control

        if self.claim is not None:
            self.claim.close()
        self.claim = claim_control(self.session, self.robot_id, drivers=("arm", "base"), timeout_s=self.timeout_s)
        self.clients.use_claim(self.claim.claim_id)

    def truth(self, **request: Any) -> dict[str, Any] | None:
        """Ground truth from the simulator over the bus (None on a real robot)."""
        if not self.is_sim:
            return None
        from drivers.bus import messages as protocol
        from drivers.bus.session import request as bus_request

        return bus_request(self.session, protocol.sim_truth_key(self.robot_id), request, self.timeout_s)


def _sim_world(cfg: RobotConfig, sim: SimOptions):
    from drivers.sim.config import load_world_config
    from drivers.sim.world import SimWorld

    world_path = sim.world or cfg.resolve(cfg.sim.world)
    overrides = sim.world_overrides()
    world_cfg = load_world_config(world_path, **overrides)
    if sim.parking_error_xy_yaw is not None:
        pe = world_cfg.parking_error.model_copy(update={"fixed_xy_yaw": [float(v) for v in sim.parking_error_xy_yaw]})
        world_cfg = world_cfg.model_copy(update={"parking_error": pe})
    if world_cfg.robot_id != cfg.robot_id:
        raise ValueError(f"{world_path}: robot_id {world_cfg.robot_id!r} differs from the robot config's {cfg.robot_id!r}")
    return SimWorld(world_cfg)


def sim_services(world) -> dict[str, Any]:
    """The simulator's extra bus services: ``sim/truth`` and ``sim/fault`` (fault injection:
    ``protective_stop``, ``fail_stop``, ``camera_garbage``, ``clear``; a bad field is BAD_REQUEST)."""
    from drivers.bus.messages import ProtocolError

    def inject(req: dict[str, Any]) -> dict[str, Any]:
        try:
            return world.inject_fault(**req)
        except (TypeError, ValueError) as exc:
            raise ProtocolError(f"sim/fault: {exc}") from None

    return {"sim/truth": lambda req: world.truth(**req), "sim/fault": inject}


@contextmanager
def serve_sim_robot(session, robot_id: str, world, deadman_s: float | None = None) -> Iterator[None]:
    """Serve the simulated arm, base, truth and fault injection, and (on a server of its own, so
    that a render never holds up arm calls) the camera of ``world`` on ``session`` until exit."""
    from drivers.bus.serve import serve_drivers
    from drivers.sim.arm import SimArm
    from drivers.sim.base import SimBase
    from drivers.sim.camera import SimCamera

    timing = {} if deadman_s is None else {"deadman_s": deadman_s}
    with serve_drivers(session, robot_id, arm=SimArm(world), base=SimBase(world), extra=sim_services(world), **timing), \
            serve_drivers(session, robot_id, camera=SimCamera(world)):
        yield


#: how often the runner's session retries a monitor endpoint nobody listens on yet (ms)
MONITOR_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}


@contextmanager
def _open_sim_sessions(monitor_connect: tuple[str, ...]) -> Iterator[tuple[Any, Any]]:
    """The simulator's server session and the runner's session (connected to it, and to the
    monitors' loopback endpoints), both closed on exit. Raises BusConfigError for a monitor endpoint
    beyond loopback, BusError when the pair does not connect."""
    from drivers.bus.session import BusConfigError, BusError, is_loopback_endpoint, loopback_pair, open_session, wait_connected

    outside = [ep for ep in monitor_connect if not is_loopback_endpoint(ep)]
    if outside:
        raise BusConfigError(f"monitor endpoint(s) {', '.join(outside)}: a simulated run connects to monitors on loopback only")
    server_cfg, client_cfg = loopback_pair()
    if monitor_connect:
        client_cfg = client_cfg.model_copy(update={"connect": [*(client_cfg.connect or []), *monitor_connect],
                                                   "settings": {"connect/retry": MONITOR_RETRY}})
    with open_session(server_cfg) as server, open_session(client_cfg) as client:
        if not wait_connected(client, 10.0):
            raise BusError("loopback sessions did not connect within 10.0 s")
        yield server, client


@contextmanager
def connect_robot(cfg: RobotConfig, sim: SimOptions | None = None) -> Iterator[RobotConnection]:
    """Reach the robot's drivers (in simulation start them first) and claim control of the
    arm and the base. Everything is released and closed on exit. Raises
    ``RobotConnectionError`` when a driver is not alive, ``drivers.bus.control.NotInControl``
    when another runner holds the robot."""
    from drivers.bus.client import connect_clients
    from drivers.bus.control import claim_control
    from drivers.bus.session import open_session

    timeout_s = cfg.request_timeout_s
    with ExitStack() as stack:
        world = None
        if cfg.kind == "sim":
            sim = sim or SimOptions()
            world = _sim_world(cfg, sim)
            server, session = stack.enter_context(_open_sim_sessions(sim.monitor_connect))
            stack.enter_context(serve_sim_robot(server, cfg.robot_id, world))
        else:
            from mmpa_bt.app.bus_profile import bus_config_for

            session = stack.enter_context(open_session(bus_config_for(cfg, "runner")))
        clients = connect_clients(session, cfg.robot_id, timeout_s=timeout_s)
        stack.callback(clients.close)
        missing = clients.wait_alive(timeout_s)
        if missing:
            raise RobotConnectionError(f"driver(s) not alive within {timeout_s:.1f} s: {', '.join(missing)} "
                                       f"(robot {cfg.robot_id!r}; are the drivers running?)")
        # exclusive control of the moving drivers (NotInControl when another runner holds
        # them); released first on exit, before the clients and sessions close
        conn = RobotConnection(robot_id=cfg.robot_id, clients=clients, session=session, timeout_s=timeout_s,
                               is_sim=world is not None, world=world,
                               claim=claim_control(session, cfg.robot_id, drivers=("arm", "base"), timeout_s=timeout_s))
        stack.callback(lambda: conn.claim.close())         # the claim of the moment (reclaim() replaces it)
        clients.use_claim(conn.claim.claim_id)
        yield conn
