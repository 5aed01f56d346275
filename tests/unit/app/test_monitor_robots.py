"""Which robots a monitor shows: the default, robot configs, a robot list file, and its errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from mmpa_bt.app.monitor.robots import load_monitored
from mmpa_bt.robot_config import DEFAULT_ROBOT, RobotConfigError

LISTEN = "tcp/127.0.0.1:17999"


def robot_file(d: Path, robot_id: str) -> Path:
    p = d / f"{robot_id}.yaml"
    p.write_text(DEFAULT_ROBOT.read_text().replace("robot_id: sim", f"robot_id: {robot_id}")
                 .replace("../sim/demo_world.yaml", str(DEFAULT_ROBOT.parent.parent / "sim" / "demo_world.yaml")))
    return p


def test_default_is_the_embedded_simulated_robot_on_the_listen_endpoint() -> None:
    (robot,) = load_monitored(None, LISTEN)
    assert robot.robot_id == "sim" and robot.bus.listen == [LISTEN] and robot.bus.connect == []
    assert not robot.bus.multicast_scouting and not robot.bus.gossip_scouting


def test_a_robot_list_and_repeated_options(tmp_path: Path) -> None:
    a, b = robot_file(tmp_path, "cell_a"), robot_file(tmp_path, "cell_b")
    sub = tmp_path / "lists"
    sub.mkdir()
    listing = sub / "site.yaml"
    listing.write_text("robots: [../cell_a.yaml, ../cell_b.yaml]\n")
    assert [r.robot_id for r in load_monitored([listing], LISTEN)] == ["cell_a", "cell_b"]
    robots = load_monitored([b, a], LISTEN)
    assert [r.robot_id for r in robots] == ["cell_b", "cell_a"]
    assert robots[0].bus == robots[1].bus          # simulated robots share the one listening session


@pytest.mark.parametrize("text, match", [("robots: []\n", "non-empty list"), ("robots: [1, 2]\n", "non-empty list"),
                                         ("robots: [nowhere.yaml]\n", "not found")])
def test_bad_robot_lists_are_named(tmp_path: Path, text: str, match: str) -> None:
    listing = tmp_path / "site.yaml"
    listing.write_text(text)
    with pytest.raises(RobotConfigError, match=match):
        load_monitored([listing], LISTEN)


def test_the_same_robot_twice_is_refused(tmp_path: Path) -> None:
    a = robot_file(tmp_path, "cell_a")
    with pytest.raises(RobotConfigError, match="robot_id 'cell_a' is also"):
        load_monitored([a, a], LISTEN)
