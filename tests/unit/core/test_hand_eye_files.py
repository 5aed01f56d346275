"""hand_eye.json and the robot config's hand-eye update (mmpa_bt.calibration.files)."""

from __future__ import annotations

import json

import pytest

from mmpa_bt.calibration.files import CALIBRATED_COMMENT, update_robot_config_hand_eye, write_hand_eye_json
from mmpa_bt.errors import ConfigurationError
from mmpa_bt.robot_config import DEFAULT_ROBOT, load_robot_config

NEW = [0.0006123, 0.0707456, 0.0305789, 0.2012, -0.1498, 0.1203]


@pytest.fixture
def robot_yaml(tmp_path):
    p = tmp_path / "robot.yaml"
    p.write_text(DEFAULT_ROBOT.read_text())
    return p


def test_update_replaces_the_value_keeps_comments_and_a_backup(robot_yaml):
    old_text = robot_yaml.read_text()
    backup = update_robot_config_hand_eye(robot_yaml, NEW, "2026-12-17T12:00:00Z", "out/hand_eye.json")
    assert backup.read_text() == old_text
    assert backup.name.startswith("robot.yaml.bak-20261217T120000Z")
    cfg = load_robot_config(robot_yaml)
    assert cfg.T_tcp_camera_xyzrpy == pytest.approx(NEW, abs=1e-7)
    text = robot_yaml.read_text()
    assert f"{CALIBRATED_COMMENT} 2026-12-17T12:00:00Z" in text
    assert "# previous T_tcp_camera_xyzrpy: [0.0, 0.07, 0.03, 0.0, 0.0, 0.0]" in text
    # every other line is kept as it was
    kept = [line for line in old_text.splitlines() if not line.startswith("T_tcp_camera_xyzrpy")]
    assert all(line in text.splitlines() for line in kept)
    assert not [p for p in robot_yaml.parent.iterdir() if p.name.startswith(".")]   # no temporary files left


def test_a_second_update_replaces_the_first_ones_comments(robot_yaml):
    update_robot_config_hand_eye(robot_yaml, NEW, "2026-12-17T12:00:00Z", "a/hand_eye.json")
    second = [v + 0.001 for v in NEW]
    backup2 = update_robot_config_hand_eye(robot_yaml, second, "2026-12-18T08:00:00Z", "b/hand_eye.json")
    text = robot_yaml.read_text()
    assert text.count(CALIBRATED_COMMENT) == 1 and "2026-12-18T08:00:00Z" in text
    assert text.count("# previous T_tcp_camera_xyzrpy") == 1
    assert load_robot_config(robot_yaml).T_tcp_camera_xyzrpy == pytest.approx(second, abs=1e-7)
    assert CALIBRATED_COMMENT in backup2.read_text()
    # the same stamp twice: a second backup name, the first one untouched
    b3 = update_robot_config_hand_eye(robot_yaml, NEW, "2026-12-18T08:00:00Z", "c/hand_eye.json")
    assert b3 != backup2 and backup2.exists()


def test_a_block_style_value_is_refused_and_nothing_changes(robot_yaml):
    text = robot_yaml.read_text().replace("T_tcp_camera_xyzrpy: [0.0, 0.07, 0.03, 0.0, 0.0, 0.0]",
                                          "T_tcp_camera_xyzrpy:\n  - 0.0\n  - 0.07\n  - 0.03\n  - 0.0\n  - 0.0\n  - 0.0")
    robot_yaml.write_text(text)
    with pytest.raises(ConfigurationError, match="T_tcp_camera_xyzrpy"):
        update_robot_config_hand_eye(robot_yaml, NEW, "2026-12-17T12:00:00Z", "x")
    assert robot_yaml.read_text() == text
    assert len(list(robot_yaml.parent.iterdir())) == 1


def test_a_value_that_would_make_the_config_invalid_is_refused(robot_yaml):
    before = robot_yaml.read_text()
    with pytest.raises(ConfigurationError, match="invalid"):
        update_robot_config_hand_eye(robot_yaml, NEW[:5], "2026-12-17T12:00:00Z", "x")
    assert robot_yaml.read_text() == before


def test_hand_eye_json_is_written_whole(tmp_path):
    path = write_hand_eye_json(tmp_path / "out", {"T_tcp_camera": [[1.0]], "x": 1})
    assert json.loads(path.read_text()) == {"T_tcp_camera": [[1.0]], "x": 1}
    write_hand_eye_json(tmp_path / "out", {"x": 2})
    assert json.loads(path.read_text()) == {"x": 2}
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["hand_eye.json"]
