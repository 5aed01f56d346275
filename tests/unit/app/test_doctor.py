"""``mmpa doctor``: every check passes against the simulated robot, and each one, broken on purpose
(through the simulator's faults, fakes served in place of a driver, a UR arm over the fake rtde, or a
config edit), reports its own FAIL (or WARN) line and exit 1."""

from __future__ import annotations

import json
import re
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from drivers.bus.serve import serve_drivers
from drivers.bus.session import loopback_pair, open_session, wait_connected
from drivers.interfaces import DriverError
from drivers.sim.arm import SimArm
from drivers.sim.base import SimBase
from drivers.sim.camera import SimCamera
from drivers.sim.config import load_world_config
from drivers.sim.world import SimWorld
from drivers.ur.config import URConfig
from drivers.ur.driver import URArm
from mmpa_bt.app.cli import app
from mmpa_bt.app.connection import sim_services
from mmpa_bt.app.doctor import DoctorReport, run_doctor, run_doctor_on
from mmpa_bt.app.doctor_checks import CHECKS, DoctorOptions, Facts, Verdict, check_config, check_navigation_server
from mmpa_bt.app.doctor_render import print_table, report_json
from mmpa_bt.kinematics import UR5E_DH, CalibratedDH, CalibratedURKinematics, URKinematics
from mmpa_bt.reasons import ErrorCode
from mmpa_bt.robot_config import CONFIGS, load_robot_config
from tests.fakes.fake_rtde import FakeRTDE, FakeURController

pytestmark = pytest.mark.slow       # every test serves a simulated robot over loopback zenoh

SIM = load_robot_config()
FAST = DoctorOptions(timeout_s=3.0, captures=2)
Q_STOW = np.array(SIM.named_poses["stow"])
UR_CFG = {"host": "ur-fake", "frequency_hz": 125.0, "freshness_s": 0.1, "watchdog_min_frequency_hz": 2.0,
          "workspace": {"min_xyz_m": [-0.9, -0.6, 0.0], "max_xyz_m": [0.4, 0.6, 1.0]},
          "max_joint_speed_rad_s": 3.0, "max_joint_acc_rad_s2": 20.0, "max_tcp_speed_m_s": 0.5, "max_tcp_acc_m_s2": 2.0}
ALL_NAMES = [c(Facts(cfg=SIM, is_sim=True), FAST).name for c in CHECKS]


def calibration(seed: int) -> CalibratedDH:
    rng = np.random.default_rng(seed)
    return CalibratedDH(theta=tuple(rng.normal(0, 1e-3, 6)), d=tuple(np.asarray(UR5E_DH.d) + rng.normal(0, 1e-3, 6)),
                        a=tuple(np.asarray(UR5E_DH.a) + rng.normal(0, 1e-3, 6)),
                        alpha=tuple(np.asarray(UR5E_DH.alpha) + rng.normal(0, 1e-3, 6)))


class TweakedCamera(SimCamera):
    """The simulated camera with knobs: pretend to be a RealSense (serial, frame numbers at ``fps``),
    blank most of the depth, report a host clock ``clock_offset_s`` off."""

    def __init__(self, world, serial: str | None = None, fps: float = 30.0, valid_fraction: float = 1.0,
                 clock_offset_s: float | None = None):
        super().__init__(world)
        self.serial, self.fps, self.valid_fraction, self.clock_offset_s = serial, fps, valid_fraction, clock_offset_s
        self.n = 0

    def capture(self):
        frame = super().capture()
        self.n += 1
        if self.serial is not None:      # a stream: frame numbers at fps, 10 frames between captures
            frame.meta.update({"source": "realsense", "device": "Intel RealSense D435", "serial": self.serial,
                               "frame_number": 10 * self.n})
            frame.stamp = 10 * self.n / self.fps
        if self.valid_fraction < 1.0:
            rows = int(frame.depth.shape[0] * (1 - self.valid_fraction))
            frame.depth[:rows] = 0.0
        if self.clock_offset_s is not None:
            frame.meta["host_time"] = time.time() + self.clock_offset_s    # as drivers.realsense
        return frame


class LostBase(SimBase):
    """A base driver that is alive but has no localisation."""

    def get_pose(self) -> np.ndarray:
        raise DriverError(ErrorCode.NAV_FAILED, "no transform map->odom received on tf yet")


@contextmanager
def robot(world: SimWorld | None = None, arm=True, camera=True, base=True) -> Iterator[tuple]:
    """The simulated robot served over loopback zenoh; ``arm`` / ``camera`` / ``base``: True for the
    simulator's driver, False for none, or a driver object. Yields (the doctor's session, world)."""
    world = world or SimWorld(load_world_config(SIM.resolve(SIM.sim.world), seed=0))
    server_cfg, client_cfg = loopback_pair()
    with ExitStack() as st:
        server = st.enter_context(open_session(server_cfg))
        client = st.enter_context(open_session(client_cfg))
        assert wait_connected(client, 10.0)
        drivers = {"arm": SimArm(world) if arm is True else arm or None,
                   "base": SimBase(world) if base is True else base or None}
        st.enter_context(serve_drivers(server, SIM.robot_id, extra=sim_services(world), **drivers))
        cam = SimCamera(world) if camera is True else camera or None
        if cam is not None:
            st.enter_context(serve_drivers(server, SIM.robot_id, camera=cam))
        yield client, world


def doctor(session, cfg=SIM, options: DoctorOptions = FAST) -> DoctorReport:
    return run_doctor_on(cfg, session, options, bus_detail="test loopback")


def failing(report: DoctorReport, verdict: Verdict = Verdict.FAIL) -> list[str]:
    return [r.name for r in report.results if r.verdict == verdict]


# ---------------------------------------------------------------- all pass


def test_the_simulated_robot_passes_every_check_through_the_command() -> None:
    result = CliRunner().invoke(app, ["doctor", "--json", "--timeout", "10"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.output)
    assert out["ok"] is True and out["counts"] == {"PASS": len(CHECKS), "WARN": 0, "FAIL": 0}
    assert [c["check"] for c in out["checks"]] == ALL_NAMES
    by_name = {c["check"]: c for c in out["checks"]}
    assert "100% valid" in by_name["camera depth"]["detail"]
    assert "simulator's true hand-eye is" in by_name["hand-eye"]["detail"]


def test_the_table_has_one_line_per_check_with_its_verdict() -> None:
    from rich.console import Console

    with robot() as (session, _):
        report = doctor(session)
    assert report.exit_code() == 0 and not failing(report) and not failing(report, Verdict.WARN)
    console = Console(record=True, width=200)
    print_table(report, console)
    text = console.export_text()
    for name in ALL_NAMES:
        assert any(line.startswith(f"│ {name} ") and "PASS" in line for line in text.splitlines()), name
    assert f"ready: {len(CHECKS)} pass, 0 warn, 0 fail" in text
    assert json.loads(report_json(report))["ok"] is True


# ---------------------------------------------------------------- each check broken


@pytest.mark.parametrize("driver", ["arm", "camera", "base"])
def test_a_driver_that_is_not_served_fails_its_line(driver: str) -> None:
    with robot(**{driver: False}) as (session, _):
        report = doctor(session, options=DoctorOptions(timeout_s=1.0))
    assert report.exit_code() == 1
    assert report.result(f"{driver} driver").verdict == Verdict.FAIL
    assert "no liveliness token within 1 s" in report.result(f"{driver} driver").detail
    expected = {"arm": {"arm driver", "arm robot mode", "arm safety mode", "arm remote control", "arm payload", "arm TCP",
                        "arm kinematics"},
                "camera": {"camera driver", "camera device", "camera stream rate", "camera depth"},
                "base": {"base driver", "base localisation", "navigation server"}}[driver]
    assert set(failing(report)) == expected


def test_simulated_protective_stop_fails_the_safety_line() -> None:
    with robot() as (session, world):
        world.inject_fault(protective_stop=True)
        report = doctor(session)
    assert failing(report) == ["arm safety mode"] and report.exit_code() == 1
    assert "protective stop" in report.result("arm safety mode").detail


def test_garbage_depth_fails_the_depth_line() -> None:
    with robot() as (session, world):
        world.inject_fault(camera_garbage=True)
        report = doctor(session)
    assert failing(report) == ["camera depth"] and "the depth is noise" in report.result("camera depth").detail


def test_too_little_valid_depth_fails_the_depth_line_and_some_warns() -> None:
    world = SimWorld(load_world_config(SIM.resolve(SIM.sim.world), seed=0))
    with robot(world, camera=TweakedCamera(world, valid_fraction=0.1)) as (session, _):
        report = doctor(session)
    assert failing(report) == ["camera depth"] and "10% valid" in report.result("camera depth").detail
    with robot(world, camera=TweakedCamera(world, valid_fraction=0.35)) as (session, _):
        report = doctor(session)
    assert failing(report, Verdict.WARN) == ["camera depth"] and report.exit_code() == 0
    assert DoctorReport(report.robot_id, report.results, strict=True).exit_code() == 1


def test_wrong_camera_serial_and_a_slow_stream_fail_their_lines() -> None:
    cfg = SIM.model_copy(update={"realsense": {"serial": "135122071234", "fps": 30}})
    world = SimWorld(load_world_config(SIM.resolve(SIM.sim.world), seed=0))
    with robot(world, camera=TweakedCamera(world, serial="999999999999", fps=6.0)) as (session, _):
        report = doctor(session, cfg)
    assert failing(report) == ["camera device", "camera stream rate"]
    assert "serial 999999999999, configured 135122071234" in report.result("camera device").detail
    assert "6.0 frames/s, configured 30" in report.result("camera stream rate").detail
    with robot(world, camera=TweakedCamera(world, serial="135122071234", fps=30.0)) as (session, _):
        report = doctor(session, cfg)
    assert not failing(report) and "30.0 frames/s" in report.result("camera stream rate").detail


def test_a_clock_half_a_second_off_fails_the_clock_line() -> None:
    world = SimWorld(load_world_config(SIM.resolve(SIM.sim.world), seed=0))
    with robot(world, camera=TweakedCamera(world, clock_offset_s=0.5)) as (session, _):
        report = doctor(session)
    assert failing(report) == ["clock offset"]
    m = re.search(r"camera \+([\d.]+) ms \(\+-([\d.]+)\)", report.result("clock offset").detail)
    offset_ms, uncertainty_ms = float(m.group(1)), float(m.group(2))
    assert abs(offset_ms - 500.0) <= uncertainty_ms + 5.0       # the true offset lies within the stated bound
    with robot(world, camera=TweakedCamera(world, clock_offset_s=0.0)) as (session, _):
        report = doctor(session)
    assert report.result("clock offset").verdict == Verdict.PASS


def test_lost_localisation_fails_the_localisation_line() -> None:
    world = SimWorld(load_world_config(SIM.resolve(SIM.sim.world), seed=0))
    with robot(world, base=LostBase(world)) as (session, _):
        report = doctor(session)
    assert failing(report) == ["base driver", "base localisation"]
    assert "no transform map->odom" in report.result("base localisation").detail


def test_too_little_disk_space_fails_the_disk_line(tmp_path: Path) -> None:
    with robot() as (session, _):
        report = doctor(session, options=DoctorOptions(timeout_s=3.0, records_dir=tmp_path / "runs",
                                                       min_free_bytes=1 << 60, warn_free_bytes=1 << 61))
    assert failing(report) == ["disk space"] and f"at {tmp_path}" in report.result("disk space").detail


# ---------------------------------------------------------------- config edits


def _sim_config_copy(tmp_path: Path, **changes) -> Path:
    raw = yaml.safe_load((CONFIGS / "robots" / "sim.yaml").read_text())
    raw["sim"]["world"] = str(SIM.resolve(SIM.sim.world))
    raw.update(changes)
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_a_missing_world_fails_the_config_line(tmp_path: Path) -> None:
    cfg = load_robot_config(_sim_config_copy(tmp_path, sim={"world": "no_such_world.yaml"}))
    report = run_doctor(cfg, DoctorOptions(timeout_s=1.0))
    assert report.result("robot config").verdict == Verdict.FAIL and "no_such_world.yaml" in report.result("robot config").detail
    assert report.result("zenoh profile").verdict == Verdict.FAIL and report.exit_code() == 1


def test_a_missing_zenoh_config_fails_the_profile_line(tmp_path: Path) -> None:
    cfg = load_robot_config(_sim_config_copy(tmp_path, bus={"config": "missing.json5"}))
    report = run_doctor(cfg, DoctorOptions(timeout_s=3.0))
    assert failing(report) == ["zenoh profile"] and "bus.config" in report.result("zenoh profile").detail


def test_hand_eye_json_that_differs_from_the_config_fails(tmp_path: Path) -> None:
    cfg = load_robot_config(_sim_config_copy(tmp_path))
    (tmp_path / "hand_eye.json").write_text(json.dumps({"T_tcp_camera_xyzrpy": [0.0, 0.0712, 0.03, 0, 0, 0],
                                                        "calibrated_at": "2026-12-01T10:00:00+00:00"}))
    with robot() as (session, _):
        report = doctor(session, cfg)
    assert failing(report) == ["hand-eye"] and "differs from T_tcp_camera_xyzrpy by 1.20 mm" in report.result("hand-eye").detail


def test_hand_eye_age_from_its_json_and_an_old_one_warns(tmp_path: Path) -> None:
    cfg = load_robot_config(_sim_config_copy(tmp_path))
    (tmp_path / "hand_eye.json").write_text(json.dumps({"T_tcp_camera_xyzrpy": SIM.T_tcp_camera_xyzrpy,
                                                        "calibrated_at": "2026-12-01T10:00:00+00:00"}))
    now = datetime(2026, 12, 17, tzinfo=UTC)
    with robot() as (session, _):
        report = doctor(session, cfg, DoctorOptions(timeout_s=3.0, now=lambda: now))
        assert report.result("hand-eye").verdict == Verdict.PASS and "16 days ago, hand_eye.json" in report.result("hand-eye").detail
        old = cfg.model_copy(update={"hand_eye": cfg.hand_eye.model_copy(update={"max_age_days": 10})})
        report = doctor(session, old, DoctorOptions(timeout_s=3.0, now=lambda: now))
    assert failing(report, Verdict.WARN) == ["hand-eye"] and report.exit_code() == 0
    assert DoctorReport(report.robot_id, report.results, strict=True).exit_code() == 1


def test_hand_eye_age_from_the_calibrate_commands_config_comment(tmp_path: Path) -> None:
    from mmpa_bt.app.doctor_checks import check_hand_eye

    path = _sim_config_copy(tmp_path)
    text = path.read_text().replace("T_tcp_camera_xyzrpy:", "# hand-eye calibrated 2026-11-02T08:00:00+00:00 from "
                                    "out/hand_eye.json\n# previous T_tcp_camera_xyzrpy: [0, 0, 0, 0, 0, 0]\n"
                                    "T_tcp_camera_xyzrpy:", 1)
    path.write_text(text)
    cfg = load_robot_config(path)
    r = check_hand_eye(Facts(cfg=cfg, is_sim=True), DoctorOptions(now=lambda: datetime(2026, 12, 17, tzinfo=UTC)))
    assert r.verdict == Verdict.PASS and "2026-11-02 (45 days ago, robot config comment)" in r.detail


def test_unknown_hand_eye_age_of_a_real_robot_warns() -> None:
    real = load_robot_config(CONFIGS / "robots" / "ur5e_d435_nav2.yaml")
    from mmpa_bt.app.doctor_checks import check_hand_eye

    r = check_hand_eye(Facts(cfg=real, is_sim=False), FAST)
    assert r.verdict == Verdict.WARN and "age unknown" in r.detail and "mmpa calibrate hand-eye" in r.action


def test_real_robot_config_checks_without_a_robot() -> None:
    real = load_robot_config(CONFIGS / "robots" / "ur5e_d435_nav2.yaml")
    assert check_config(Facts(cfg=real, is_sim=False), FAST).verdict == Verdict.PASS
    bad = real.model_copy(update={"ur": {**real.ur, "max_tcp_speed_m_s": -1}})
    r = check_config(Facts(cfg=bad, is_sim=False), FAST)
    assert r.verdict == Verdict.FAIL and "ur.max_tcp_speed_m_s" in r.detail
    nav = check_navigation_server(Facts(cfg=real, is_sim=False, alive={"base": True}), FAST)
    assert nav.verdict == Verdict.WARN and "liveliness_key" in nav.detail


def test_the_command_exits_2_for_a_config_that_does_not_load(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot_id: x\n")
    assert CliRunner().invoke(app, ["doctor", "--robot", str(bad)]).exit_code == 2


# ---------------------------------------------------------------- a UR arm (ur_rtde fakes) in place of the sim arm


@contextmanager
def ur_arm(true: CalibratedDH | None = None, announced: CalibratedDH | None = None, **ur) -> Iterator[tuple]:
    """A URArm over the fake rtde: the controller's TRUE model ``true`` (calibrated), the driver's
    ``announced`` calibrated model (None: nominal kinematics). Yields (arm, fake controller)."""
    true = true or calibration(1)
    fake = FakeRTDE(FakeURController(q=Q_STOW, kinematics=CalibratedURKinematics(UR5E_DH, true)))
    kin = CalibratedURKinematics(UR5E_DH, announced, source="controller test") if announced is not None \
        else URKinematics(UR5E_DH)
    arm = URArm(URConfig(**{**UR_CFG, **ur}), kin, control_factory=fake.control_factory,
                receive_factory=fake.receive_factory)
    try:
        arm.verify_kinematics()
        yield arm, fake.controller
    finally:
        arm.close()


def ur_report(arm, cfg=SIM) -> DoctorReport:
    world = SimWorld(load_world_config(SIM.resolve(SIM.sim.world), seed=0))
    with robot(world, arm=arm) as (session, _):
        return doctor(session, cfg)


def test_a_healthy_calibrated_ur_arm_passes_every_arm_line() -> None:
    cal = calibration(1)
    cfg = SIM.model_copy(update={"ur": {**UR_CFG, "payload_kg": 0.0}})
    with ur_arm(cal, cal) as (arm, _):
        report = ur_report(arm, cfg)
    assert not failing(report) and not failing(report, Verdict.WARN), report.as_dict()
    assert report.result("arm robot mode").detail == "RUNNING"
    assert "controller's calibrated DH" in report.result("arm kinematics").detail
    assert "arm" in report.result("clock offset").detail           # the UR state carries host_time_s


def test_ur_robot_mode_safety_and_remote_control_fail_their_lines() -> None:
    cal = calibration(1)
    with ur_arm(cal, cal) as (arm, c):
        c.set_mode(robot_mode=3)                      # POWER_OFF
        report = ur_report(arm)
        assert "arm robot mode" in failing(report) and "POWER_OFF" in report.result("arm robot mode").detail
        c.set_mode(robot_mode=7)
        c.protective_stop()
        report = ur_report(arm)
        assert "arm safety mode" in failing(report) and "PROTECTIVE_STOP" in report.result("arm safety mode").detail
    with ur_arm(cal, cal) as (arm, c):
        c.set_mode(program_running=False)
        report = ur_report(arm)
    assert "arm remote control" in failing(report)


def test_ur_payload_other_than_configured_fails_and_unset_warns() -> None:
    cal = calibration(1)
    with ur_arm(cal, cal) as (arm, _):
        report = ur_report(arm, SIM.model_copy(update={"ur": {**UR_CFG, "payload_kg": 1.5}}))
        assert failing(report) == ["arm payload"] and "0.000 kg, configured 1.500 kg" in report.result("arm payload").detail
        report = ur_report(arm, SIM.model_copy(update={"ur": dict(UR_CFG)}))
    assert failing(report, Verdict.WARN) == ["arm payload"] and report.exit_code() == 0


def test_a_tcp_changed_on_the_pendant_fails_the_tcp_line() -> None:
    cal = calibration(1)
    cfg = SIM.model_copy(update={"ur": {**UR_CFG, "payload_kg": 0.0}})
    with ur_arm(cal, cal) as (arm, c):
        c.tcp_offset = [0.0, 0.0, 0.12, 0.0, 0.0, 0.0]
        report = ur_report(arm, cfg)
    assert failing(report) == ["arm TCP"] and "0.12" in report.result("arm TCP").detail


def test_a_changed_controller_calibration_fails_the_kinematics_line() -> None:
    cal = calibration(1)
    cfg = SIM.model_copy(update={"ur": {**UR_CFG, "payload_kg": 0.0}})
    with ur_arm(cal, cal) as (arm, c):
        c.kin = CalibratedURKinematics(UR5E_DH, calibration(2))       # recalibrated since the driver started
        report = ur_report(arm, cfg)
    assert failing(report) == ["arm kinematics"]
    assert "controller model vs the arm's reported flange pose" in report.result("arm kinematics").detail


def test_nominal_kinematics_on_a_ur_warn() -> None:
    cfg = SIM.model_copy(update={"ur": {**UR_CFG, "payload_kg": 0.0}})
    with ur_arm(calibration(1), None) as (arm, _):
        report = ur_report(arm, cfg)
    assert failing(report, Verdict.WARN) == ["arm kinematics"] and report.exit_code() == 0
    assert "set ur.kinematics: controller" in report.result("arm kinematics").action
