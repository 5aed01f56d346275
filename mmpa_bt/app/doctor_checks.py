"""The checks of ``mmpa doctor``: each turns what the doctor learnt from the robot (:class:`Facts`,
gathered once over the bus by mmpa_bt.app.doctor) into one table line (:class:`CheckResult`:
PASS / WARN / FAIL, what was found, what to do).

A check decides from what the drivers report, not from the robot config's ``kind``: an arm whose
state carries the UR controller's modes (drivers.ur) gets the UR checks; one that does not (the
simulator's) passes them as "simulated". WARN means "not verified or ageing, but nothing known to
be wrong": it passes unless the doctor runs strict. Units: m, mm where named, s, deg.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["CHECKS", "CheckResult", "DoctorOptions", "Facts", "Verdict"]

GIB = 1 << 30


class Verdict(str, Enum):
    PASS = "PASS"
    WARN = "WARN"
    FAIL = "FAIL"


@dataclass(frozen=True)
class CheckResult:
    """One line of the doctor's table; ``action`` says what to do (empty on PASS)."""

    name: str
    verdict: Verdict
    detail: str
    action: str = ""

    def as_dict(self) -> dict[str, str]:
        return {"check": self.name, "verdict": self.verdict.value, "detail": self.detail, "action": self.action}


@dataclass
class DoctorOptions:
    """Thresholds and where records go. ``now``: the current time (UTC), for the hand-eye age."""

    timeout_s: float = 5.0                 # how long to wait for each driver's liveliness token
    records_dir: Path = Path(".")
    min_free_bytes: int = 1 * GIB          # below: FAIL (a run's record is ~50-200 MB)
    warn_free_bytes: int = 5 * GIB         # below: WARN
    max_clock_offset_s: float = 0.1
    fail_valid_depth: float = 0.2          # fraction of pixels with depth: below FAIL, below warn_valid_depth WARN
    warn_valid_depth: float = 0.5
    max_depth_roughness: float = 0.05      # median |neighbour difference| / depth: above, the depth is noise
    kinematics_tolerance_mm: float = 0.1
    kinematics_tolerance_deg: float = 0.01
    payload_tolerance_kg: float = 0.01
    payload_cog_tolerance_m: float = 0.001
    rate_tolerance: float = 0.2            # measured stream rate within +-20 % of the configured fps
    captures: int = 2
    capture_timeout_s: float = 20.0        # deadline of each capture request (s)
    strict: bool = False
    now: Callable[[], datetime] = field(default=lambda: datetime.now(UTC))


@dataclass
class Facts:
    """What the doctor learnt, each ``*_error`` the reason a fact is missing."""

    cfg: Any                                  # the RobotConfig
    is_sim: bool
    bus_detail: str = ""
    bus_error: str | None = None
    alive: dict[str, bool] = field(default_factory=dict)
    alive_error: dict[str, str] = field(default_factory=dict)
    arm_state: Any = None
    arm_error: str | None = None
    frames: list[Any] = field(default_factory=list)
    camera_error: str | None = None
    base_pose: np.ndarray | None = None
    base_error: str | None = None
    sim_truth: dict[str, Any] | None = None
    sim_error: str | None = None
    #: (driver, offset_s = its clock - ours, uncertainty_s = half the round trip)
    clock: list[tuple[str, float, float]] = field(default_factory=list)


def _ok(name: str, detail: str) -> CheckResult:
    return CheckResult(name, Verdict.PASS, detail)


def _warn(name: str, detail: str, action: str) -> CheckResult:
    return CheckResult(name, Verdict.WARN, detail, action)


def _fail(name: str, detail: str, action: str) -> CheckResult:
    return CheckResult(name, Verdict.FAIL, detail, action)


# ---------------------------------------------------------------- configuration and bus


def check_config(f: Facts, o: DoctorOptions) -> CheckResult:
    """The driver sections of a real robot (each driver's own validator), the world of a simulated one."""
    name, cfg = "robot config", f.cfg
    problems: list[str] = []
    if cfg.kind == "real":
        from drivers.nav2.config import Nav2Config
        from drivers.realsense.config import RealSenseConfig
        from drivers.ur.config import ur_config_from_robot_config

        for section, validate in (("ur", lambda: ur_config_from_robot_config(cfg)),
                                  ("realsense", lambda: RealSenseConfig.from_section(cfg.realsense, cfg.source)),
                                  ("nav2", lambda: Nav2Config.from_section(cfg.nav2, cfg.source))):
            try:
                validate()
            except Exception as exc:       # each validator raises its own ConfigurationError
                problems.append(str(exc).splitlines()[0] if str(exc) else f"{section}: {type(exc).__name__}")
    else:
        from drivers.sim.config import load_world_config

        try:
            load_world_config(cfg.resolve(cfg.sim.world))
        except Exception as exc:
            problems.append(f"sim.world: {exc}")
    if problems:
        return _fail(name, "; ".join(problems), "fix the named fields of the robot config")
    return _ok(name, f"{cfg.source or 'embedded'} ({cfg.kind}, {cfg.arm_model})")


def check_bus(f: Facts, o: DoctorOptions) -> CheckResult:
    if f.bus_error is not None:
        return _fail("zenoh profile", f.bus_error, "start the zenoh router (zenohd, rmw_zenohd or mmpa router) or fix "
                                                   "bus.* in the robot config (README, 'Deploying on a network')")
    return _ok("zenoh profile", f.bus_detail)


def _driver_check(driver: str) -> Callable[[Facts, DoctorOptions], CheckResult]:
    def check(f: Facts, o: DoctorOptions) -> CheckResult:
        name = f"{driver} driver"
        if not f.alive.get(driver, False):
            why = f.alive_error.get(driver, f"no liveliness token within {o.timeout_s:g} s")
            how = "check the simulator's drivers" if f.is_sim else f"start it on the robot PC: mmpa driver {driver} --robot CFG"
            return _fail(name, why, how)
        error = {"arm": f.arm_error, "camera": f.camera_error, "base": f.base_error}[driver]
        if error is not None:
            return _fail(name, f"alive, but its request failed: {error}", "see the driver's log")
        return _ok(name, "alive; answered " + {"arm": "state", "camera": "capture", "base": "pose"}[driver])
    return check


# ---------------------------------------------------------------- arm


def _ur_extra(f: Facts) -> dict[str, Any] | None:
    """The UR controller's fields of the arm state, or None (no state, or a simulated arm)."""
    if f.arm_state is None:
        return None
    extra = f.arm_state.extra or {}
    return extra if "robot_mode_name" in extra else None


def _no_arm(name: str, f: Facts) -> CheckResult | None:
    if f.arm_state is None:
        return _fail(name, f"no arm state ({f.arm_error or 'arm driver not alive'})", "see the arm driver line")
    return None


def check_robot_mode(f: Facts, o: DoctorOptions) -> CheckResult:
    name = "arm robot mode"
    if (r := _no_arm(name, f)) is not None:
        return r
    ur = _ur_extra(f)
    if ur is None:
        return _ok(name, "simulated arm (no controller modes)")
    if ur["robot_mode_name"] != "RUNNING":
        return _fail(name, f"robot mode {ur['robot_mode_name']}", "power on and release the brakes on the pendant")
    return _ok(name, "RUNNING")


def check_safety_mode(f: Facts, o: DoctorOptions) -> CheckResult:
    name = "arm safety mode"
    if (r := _no_arm(name, f)) is not None:
        return r
    ur = _ur_extra(f)
    if ur is None:
        faults = (f.sim_truth or {}).get("faults", {})
        if faults.get("protective_stop"):
            return _fail(name, "simulated protective stop active", "clear it: sim/fault {clear: true}")
        if f.is_sim and f.sim_truth is None:
            return _warn(name, f"simulated arm; its faults could not be read ({f.sim_error})", "check the simulator")
        return _ok(name, "simulated arm: no protective stop")
    stops = [what for what, key in (("protective stop", "protective_stopped"), ("emergency stop", "emergency_stopped"))
             if ur.get(key)]
    if ur.get("safety_mode_name") != "NORMAL" or stops:
        return _fail(name, f"safety mode {ur.get('safety_mode_name')}" + (f" ({', '.join(stops)})" if stops else ""),
                     "clear the stop on the pendant (unlock protective stop / release the e-stop)")
    return _ok(name, "NORMAL, no protective or emergency stop")


def check_remote_control(f: Facts, o: DoctorOptions) -> CheckResult:
    name = "arm remote control"
    if (r := _no_arm(name, f)) is not None:
        return r
    ur = _ur_extra(f)
    if ur is None:
        return _ok(name, "simulated arm")
    if ur.get("remote_control") is not True:
        return _fail(name, "the ur_rtde control script is not running or an RTDE interface is down",
                     "enable remote control on the pendant, then restart the arm driver")
    return _ok(name, "RTDE control script running")


def check_payload(f: Facts, o: DoctorOptions) -> CheckResult:
    name = "arm payload"
    if (r := _no_arm(name, f)) is not None:
        return r
    ur = _ur_extra(f)
    if ur is None:
        return _ok(name, "simulated arm (no payload setting)")
    want_kg = (f.cfg.ur or {}).get("payload_kg")
    want_cog = (f.cfg.ur or {}).get("payload_cog_m")
    have_kg, have_cog = ur.get("payload_kg"), ur.get("payload_cog_m")
    if have_kg is None:
        return _warn(name, "the controller's payload cannot be read (ur_rtde getPayload)", "update ur_rtde (>= 1.5.6)")
    if want_kg is None:
        return _warn(name, f"controller payload {have_kg:.3f} kg, not checked: ur.payload_kg is not set",
                     "set ur.payload_kg (and payload_cog_m) to the tool's mass")
    if abs(have_kg - float(want_kg)) > o.payload_tolerance_kg:
        return _fail(name, f"controller payload {have_kg:.3f} kg, configured {float(want_kg):.3f} kg",
                     "restart the arm driver (it sets the payload) or fix ur.payload_kg")
    if want_cog is not None and (have_cog is None or
                                 np.max(np.abs(np.asarray(have_cog) - np.asarray(want_cog))) > o.payload_cog_tolerance_m):
        return _fail(name, f"controller CoG {have_cog} m, configured {want_cog} m",
                     "restart the arm driver (it sets the payload) or fix ur.payload_cog_m")
    return _ok(name, f"{have_kg:.3f} kg" + (f", CoG {np.round(have_cog, 4).tolist()} m" if have_cog is not None else ""))


def check_tcp(f: Facts, o: DoctorOptions) -> CheckResult:
    name = "arm TCP"
    if (r := _no_arm(name, f)) is not None:
        return r
    ur = _ur_extra(f)
    if ur is None:
        return _ok(name, "simulated arm: tcp = flange")
    offset = ur.get("tcp_offset")
    if offset is None or len(offset) != 6 or max(abs(float(v)) for v in offset) > 1e-9:
        return _fail(name, f"TCP offset {offset}, expected the flange [0]*6 (poses are flange poses)",
                     "restart the arm driver (it sets the TCP to the flange); check no pendant program changes it")
    return _ok(name, "flange (offset 0)")


def check_kinematics(f: Facts, o: DoctorOptions) -> CheckResult:
    """The model planning uses (mmpa_bt.app.arm_kinematics) reproduces the arm's reported flange pose."""
    from mmpa_bt.app.arm_kinematics import ArmKinematicsError, kinematics_from_state_extra
    from mmpa_bt.geometry import rotation_angle_deg

    name = "arm kinematics"
    if (r := _no_arm(name, f)) is not None:
        return r
    state = f.arm_state
    announced = (state.extra or {}).get("kinematics") or {}
    try:
        kin = kinematics_from_state_extra(state.extra, f.cfg.arm_model)
    except ArmKinematicsError as exc:
        return _fail(name, str(exc), "restart the arm driver")
    T = kin.fk(state.q)
    e_mm = float(np.linalg.norm(T[:3, 3] - state.T_base_tcp[:3, 3]) * 1000.0)
    e_deg = float(rotation_angle_deg(T[:3, :3].T @ state.T_base_tcp[:3, :3]))
    source = announced.get("source", "nominal")
    beyond = e_mm > o.kinematics_tolerance_mm or e_deg > o.kinematics_tolerance_deg
    measured = f"{e_mm:.4f} mm / {e_deg:.5f} deg from the reported flange pose"
    if _ur_extra(f) is not None and source != "controller":
        # the operator chose nominal DH: the controller's own (calibrated) pose differs by the arm's calibration
        return _warn(name, f"nominal {f.cfg.arm_model} DH: {measured}",
                     "set ur.kinematics: controller (the arm's own calibration)")
    if beyond:
        return _fail(name, f"{source} model vs the arm's reported flange pose: {e_mm:.3f} mm / {e_deg:.4f} deg "
                           f"(tolerance {o.kinematics_tolerance_mm:g} mm / {o.kinematics_tolerance_deg:g} deg)",
                     "restart the arm driver (the controller's calibration or TCP may have changed)")
    fp = f", calibration {announced['fingerprint']}" if "fingerprint" in announced else ""
    what = "controller's calibrated DH" if source == "controller" else f"nominal {f.cfg.arm_model} DH (simulated arm)"
    return _ok(name, f"{what}{fp}: {measured}")


# ---------------------------------------------------------------- camera


def _no_frame(name: str, f: Facts) -> CheckResult | None:
    if not f.frames:
        return _fail(name, f"no capture ({f.camera_error or 'camera driver not alive'})", "see the camera driver line")
    return None


def check_camera_device(f: Facts, o: DoctorOptions) -> CheckResult:
    name = "camera device"
    if (r := _no_frame(name, f)) is not None:
        return r
    meta = f.frames[-1].meta or {}
    if meta.get("source") == "sim":
        return _ok(name, "simulated camera")
    want = (f.cfg.realsense or {}).get("serial")
    have = meta.get("serial")
    if want is None:
        return _warn(name, f"{meta.get('device', 'camera')} serial {have}: realsense.serial not set (any device is used)",
                     f"set realsense.serial: \"{have}\"")
    if str(have) != str(want):
        return _fail(name, f"serial {have}, configured {want}", "attach the configured camera or fix realsense.serial")
    return _ok(name, f"{meta.get('device', 'camera')} serial {have}")


def check_camera_rate(f: Facts, o: DoctorOptions) -> CheckResult:
    name = "camera stream rate"
    if (r := _no_frame(name, f)) is not None:
        return r
    if (f.frames[-1].meta or {}).get("source") == "sim":
        return _ok(name, "simulated camera (captures on demand)")
    want = float((f.cfg.realsense or {}).get("fps", 30))
    numbered = [fr for fr in f.frames if isinstance((fr.meta or {}).get("frame_number"), (int, float))]
    if len(numbered) < 2 or numbered[-1].stamp <= numbered[0].stamp:
        return _warn(name, "not measurable (fewer than 2 numbered frames)", "check the camera driver")
    rate = (numbered[-1].meta["frame_number"] - numbered[0].meta["frame_number"]) / (numbered[-1].stamp - numbered[0].stamp)
    if abs(rate - want) > o.rate_tolerance * want:
        return _fail(name, f"{rate:.1f} frames/s, configured {want:g}",
                     "use a USB 3 port and cable (rs-enumerate-devices shows the link), reduce the resolution")
    return _ok(name, f"{rate:.1f} frames/s (configured {want:g})")


def depth_statistics(depth: np.ndarray) -> tuple[float, float, float]:
    """(fraction of pixels with depth, median depth m, median |horizontal neighbour difference| / depth)."""
    d = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(d) & (d > 0)
    fraction = float(valid.mean()) if d.size else 0.0
    if not valid.any():
        return fraction, float("nan"), float("nan")
    pair = valid[:, 1:] & valid[:, :-1]
    rough = float(np.median(np.abs(d[:, 1:] - d[:, :-1])[pair] / d[:, 1:][pair])) if pair.any() else float("nan")
    return fraction, float(np.median(d[valid])), rough


def check_depth(f: Facts, o: DoctorOptions) -> CheckResult:
    name = "camera depth"
    if (r := _no_frame(name, f)) is not None:
        return r
    fraction, median_m, rough = depth_statistics(f.frames[-1].depth)
    rs = f.cfg.realsense or {}
    lo, hi = float(rs.get("depth_min_m", 0.1)), float(rs.get("depth_max_m", 10.0))
    detail = f"{fraction:.0%} valid, median {median_m:.3f} m, roughness {rough:.3f}"
    if fraction < o.fail_valid_depth:
        return _fail(name, detail, "clean the lens, check the projector (emitter) is on, point at a textured scene")
    if not lo <= median_m <= hi:
        return _fail(name, detail + f" (outside {lo:g}..{hi:g} m)", "check the depth range settings and the scene")
    if not rough <= o.max_depth_roughness:
        return _fail(name, detail + f" (> {o.max_depth_roughness:g}: the depth is noise, not a surface)",
                     "restart the camera driver; check the camera and its depth settings")
    if fraction < o.warn_valid_depth:
        return _warn(name, detail, "point the camera at the work area; check lighting and the emitter")
    return _ok(name, detail)


# ---------------------------------------------------------------- base


def check_localisation(f: Facts, o: DoctorOptions) -> CheckResult:
    from mmpa_bt.geometry import is_rigid

    name = "base localisation"
    if f.base_pose is None:
        return _fail(name, f"no pose ({f.base_error or 'base driver not alive'})",
                     "start Nav2's localisation (amcl) and set an initial pose")
    T = f.base_pose
    if not is_rigid(T, tol=1e-6):
        return _fail(name, "the pose is not a rigid transform", "check the localisation's output")
    yaw = math.degrees(math.atan2(T[1, 0], T[0, 0]))
    return _ok(name, f"T_map_mobile x {T[0, 3]:.3f} m, y {T[1, 3]:.3f} m, yaw {yaw:.1f} deg")


def check_navigation_server(f: Facts, o: DoctorOptions) -> CheckResult:
    name = "navigation server"
    if not f.alive.get("base", False):
        return _fail(name, "base driver not alive", "start Nav2 and the base driver (mmpa driver base)")
    if f.cfg.kind == "sim":
        return _ok(name, "simulated base")
    nav2 = f.cfg.nav2 or {}
    if not nav2.get("liveliness_key"):
        return _warn(name, "the base driver is alive; Nav2's action server presence is not watched (nav2.liveliness_key "
                           "not set)", "set nav2.liveliness_key to the bridge's liveliness token of Nav2")
    return _ok(name, f"Nav2 {nav2.get('action_name', 'navigate_to_pose')} present (liveliness)")


# ---------------------------------------------------------------- clock, hand-eye, disk


def check_clock(f: Facts, o: DoctorOptions) -> CheckResult:
    name = "clock offset"
    if not f.clock:
        if f.is_sim:
            return _ok(name, "in-process simulator: one clock")
        if not (f.arm_state is not None or f.frames):
            return _warn(name, "not measured: neither the arm nor the camera answered", "see the driver lines")
        return _warn(name, "no driver reported its host clock", "update the drivers (UR state host_time_s, "
                                                                   "RealSense meta host_time)")
    worst = max(f.clock, key=lambda c: abs(c[1]) - c[2])
    text = ", ".join(f"{d} {off * 1000:+.1f} ms (+-{unc * 1000:.1f})" for d, off, unc in f.clock)
    if abs(worst[1]) - worst[2] > o.max_clock_offset_s:
        return _fail(name, text + f"; more than {o.max_clock_offset_s * 1000:g} ms",
                     "synchronise the hosts' clocks (chrony / NTP)")
    return _ok(name, text)


def _parse_time(value: Any) -> datetime | None:
    if isinstance(value, (int, float)) and math.isfinite(value):
        return datetime.fromtimestamp(float(value), UTC)
    if isinstance(value, str):
        try:
            t = datetime.fromisoformat(value)
        except ValueError:
            return None
        return t if t.tzinfo is not None else t.replace(tzinfo=UTC)
    return None


def _hand_eye_file(cfg: Any) -> Path | None:
    if cfg.hand_eye.file is not None:
        return cfg.resolve(cfg.hand_eye.file)
    if cfg.source is not None and (Path(cfg.source).parent / "hand_eye.json").is_file():
        return Path(cfg.source).parent / "hand_eye.json"
    return None


def _config_comment_time(cfg: Any) -> datetime | None:
    """The time of the robot config's ``# hand-eye calibrated <ISO time> ...`` comment (written by
    ``mmpa calibrate hand-eye --update-config``, mmpa_bt.calibration.files), the last one."""
    if cfg.source is None:
        return None
    try:
        lines = Path(cfg.source).read_text().splitlines()
    except OSError:
        return None
    marker = "# hand-eye calibrated "
    stamps = [ln[len(marker):].split()[0] for ln in lines if ln.startswith(marker) and ln[len(marker):].split()]
    return _parse_time(stamps[-1]) if stamps else None


def _file_T(data: dict[str, Any]) -> np.ndarray | None:
    from mmpa_bt.geometry import T_from_xyzrpy

    T = data.get("T_tcp_camera")
    if T is not None and np.asarray(T, dtype=float).shape == (4, 4):
        return np.asarray(T, dtype=float)
    v = data.get("T_tcp_camera_xyzrpy")
    if v is not None and len(v) == 6:
        return T_from_xyzrpy(v)
    return None


def check_hand_eye(f: Facts, o: DoctorOptions) -> CheckResult:
    """Age of the hand-eye: robot config ``hand_eye.calibrated_at``, else its ``# hand-eye calibrated
    <time>`` comment, else the hand_eye.json's ``calibrated_at`` / ``created``; a hand_eye.json whose
    ``T_tcp_camera`` differs from the config's fails."""
    import json

    from mmpa_bt.geometry import rotation_angle_deg

    name, cfg = "hand-eye", f.cfg
    when, where = cfg.hand_eye.calibrated_at, "robot config"
    if when is None:
        when, where = _config_comment_time(cfg), "robot config comment"
    path = _hand_eye_file(cfg)
    if path is not None:
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            return _fail(name, f"{path}: cannot be read: {exc}", "run mmpa calibrate hand-eye again or fix hand_eye.file")
        T = _file_T(data) if isinstance(data, dict) else None
        if T is not None:
            d_mm = float(np.linalg.norm(T[:3, 3] - cfg.T_tcp_camera[:3, 3]) * 1000)
            d_deg = float(rotation_angle_deg(T[:3, :3].T @ cfg.T_tcp_camera[:3, :3]))
            if d_mm > 0.1 or d_deg > 0.01:
                return _fail(name, f"{path.name} differs from T_tcp_camera_xyzrpy by {d_mm:.2f} mm / {d_deg:.3f} deg",
                             "copy the calibrated T_tcp_camera into the robot config (or recalibrate)")
        if when is None and isinstance(data, dict):
            when = next((t for t in (_parse_time(data.get(k)) for k in ("calibrated_at", "created")) if t), None)
            where = path.name
    if when is None:
        if f.is_sim:
            truth = (f.sim_truth or {}).get("T_tcp_camera_true")
            extra = ""
            if truth is not None:
                Tt = np.asarray(truth, dtype=float)
                extra = (f"; the simulator's true hand-eye is {np.linalg.norm(Tt[:3, 3] - cfg.T_tcp_camera[:3, 3]) * 1000:.1f}"
                         f" mm / {rotation_angle_deg(Tt[:3, :3].T @ cfg.T_tcp_camera[:3, :3]):.2f} deg away")
            return _ok(name, "simulated mount (it cannot drift)" + extra)
        return _warn(name, "age unknown (no hand_eye.calibrated_at, no hand_eye.json)",
                     "mmpa calibrate hand-eye --robot CFG --out DIR, or set hand_eye.calibrated_at")
    when = when if when.tzinfo is not None else when.replace(tzinfo=UTC)
    age_days = (o.now() - when).total_seconds() / 86400.0
    detail = f"calibrated {when.date().isoformat()} ({age_days:.0f} days ago, {where})"
    if age_days > cfg.hand_eye.max_age_days:
        return _warn(name, detail + f", older than {cfg.hand_eye.max_age_days:g} days",
                     "recalibrate: mmpa calibrate hand-eye --robot CFG --out DIR")
    return _ok(name, detail)


def check_disk(f: Facts, o: DoctorOptions) -> CheckResult:
    name = "disk space"
    where = Path(o.records_dir).resolve()
    while not where.exists() and where != where.parent:
        where = where.parent
    free = shutil.disk_usage(where).free
    detail = f"{free / GIB:.1f} GiB free at {where}"
    if free < o.min_free_bytes:
        return _fail(name, detail + f" (< {o.min_free_bytes / GIB:g} GiB)", "free space or write records elsewhere (--out)")
    if free < o.warn_free_bytes:
        return _warn(name, detail + f" (< {o.warn_free_bytes / GIB:g} GiB)", "free space before long series of runs")
    return _ok(name, detail)


#: every check, in table order
CHECKS: tuple[Callable[[Facts, DoctorOptions], CheckResult], ...] = (
    check_config, check_bus, _driver_check("arm"), _driver_check("camera"), _driver_check("base"),
    check_robot_mode, check_safety_mode, check_remote_control, check_payload, check_tcp, check_kinematics,
    check_camera_device, check_camera_rate, check_depth, check_localisation, check_navigation_server,
    check_clock, check_hand_eye, check_disk,
)
