"""``mmpa calibrate hand-eye`` end to end against the simulated robot (zenoh loopback, in-process sim)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from mmpa_bt.app.calibrate import CalibrateError, calibrate_hand_eye
from mmpa_bt.app.cli import app
from mmpa_bt.app.connection import SimOptions, connect_robot
from mmpa_bt.app.progress import ProgressPrinter
from mmpa_bt.bench.hand_eye import HANDEYE_WORLD, world_overrides
from mmpa_bt.calibration.checks import HandEyeCalibrationError
from mmpa_bt.robot_config import DEFAULT_ROBOT, load_robot_config

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]
runner = CliRunner()


def _robot_config(tmp_path: Path, world: Path = HANDEYE_WORLD) -> Path:
    """A copy of the simulated robot's config whose world is ``world``."""
    raw = DEFAULT_ROBOT.read_text().replace("world: ../sim/demo_world.yaml", f"world: {world}")
    p = tmp_path / "robot.yaml"
    p.write_text(raw)
    return p


def test_sensor_world_calibration_is_within_tolerance(tmp_path):
    """6 views with the sensor noise on: measured 0.13-0.32 mm, 0.03-0.08 deg at 5 views (bench, 5 seeds)."""
    cfg = load_robot_config(None)
    with connect_robot(cfg, SimOptions(seed=11, world=HANDEYE_WORLD, extra=world_overrides("sensor"))) as conn:
        run = calibrate_hand_eye(cfg, conn, tmp_path, n_poses=6, printer=ProgressPrinter(quiet=True))
        starts = conn.truth(include_motions=False)["motion_starts_wall"]
        q_end = conn.clients.arm.get_state().q
    r = run.report
    assert r["n_used"] >= 5
    assert r["truth_error_mm"] < 0.6 and r["truth_error_deg"] < 0.15
    assert r["truth"]["believed_error_mm"] > 1.0        # the robot config's value was off by ~1 mm
    assert 0.01 < r["uncertainty"]["translation_mm"] < 0.5
    assert {w["code"] for w in r["warnings"]} >= {"TOO_FEW_POSES"}
    assert len(starts) == 6 + 1                         # one move per view and one back
    assert np.allclose(q_end, cfg.named_poses["stow"], atol=1e-6)
    on_disk = json.loads((tmp_path / "hand_eye.json").read_text())
    assert on_disk["T_tcp_camera"] == r["T_tcp_camera"] and len(on_disk["poses"]) == 6


def test_cli_calibrates_and_updates_the_robot_config(tmp_path):
    robot = _robot_config(tmp_path)
    before = robot.read_text()
    res = runner.invoke(app, ["calibrate", "hand-eye", "--robot", str(robot), "--out", str(tmp_path / "he"),
                              "--poses", "5", "--methods", "tsai", "--methods", "park", "--update-config", "--seed", "3"])
    assert res.exit_code == 0, res.output
    assert "T_tcp_camera" in res.output and "simulation truth" in res.output and "TOO_FEW_POSES" in res.output
    report = json.loads((tmp_path / "he" / "hand_eye.json").read_text())
    assert set(report["methods"]) == {"TSAI", "PARK"}
    assert {"truth_error_mm", "truth_error_deg", "T_tcp_camera", "uncertainty", "poses"} <= report.keys()
    cfg = load_robot_config(robot)
    assert cfg.T_tcp_camera_xyzrpy == pytest.approx(report["T_tcp_camera_xyzrpy"], abs=1e-5)   # 0.1 um, 1e-5 deg written
    backups = list(tmp_path.glob("robot.yaml.bak-*"))
    assert len(backups) == 1 and backups[0].read_text() == before


def test_a_world_without_a_board_fails_and_changes_nothing(tmp_path):
    robot = _robot_config(tmp_path, world=HANDEYE_WORLD.parent / "demo_world.yaml")
    before = robot.read_text()
    res = runner.invoke(app, ["calibrate", "hand-eye", "--robot", str(robot), "--out", str(tmp_path / "he"),
                              "--update-config"])
    assert res.exit_code == 1
    assert "no calibration_board" in res.output
    assert robot.read_text() == before and not (tmp_path / "he").exists()


def test_a_board_out_of_reach_moves_nothing(tmp_path):
    cfg = load_robot_config(None)
    board = {**yaml.safe_load(HANDEYE_WORLD.read_text())["calibration_board"], "center": [3.0, 0.0, 0.503]}
    with connect_robot(cfg, SimOptions(world=HANDEYE_WORLD, extra={"calibration_board": board})) as conn:
        with pytest.raises(CalibrateError, match="only 0 reachable"):
            calibrate_hand_eye(cfg, conn, tmp_path, n_poses=5, printer=ProgressPrinter(quiet=True))
        assert conn.truth(include_motions=False)["motion_starts_wall"] == []


def test_a_camera_that_never_sees_the_board_is_not_enough_poses(tmp_path):
    cfg = load_robot_config(None)
    with connect_robot(cfg, SimOptions(world=HANDEYE_WORLD)) as conn:
        conn.world.inject_fault(camera_garbage=True)
        with pytest.raises(HandEyeCalibrationError) as exc:
            calibrate_hand_eye(cfg, conn, tmp_path, n_poses=3, printer=ProgressPrinter(quiet=True))
        assert exc.value.code == "NOT_ENOUGH_POSES"
        assert np.allclose(conn.clients.arm.get_state().q, cfg.named_poses["stow"], atol=1e-6)   # back at the start
    assert not (tmp_path / "hand_eye.json").exists()
