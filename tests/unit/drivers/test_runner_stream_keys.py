"""The keys of the runner's stream (drivers.bus.messages): values, validation, and that no
runner token pattern matches them."""

from __future__ import annotations

import pytest
import zenoh

from drivers.bus import messages as p


def test_stream_keys() -> None:
    assert p.runner_status_key("ur5e_1") == "mmpa/ur5e_1/runner/status"
    assert p.runner_snapshot_key("ur5e_1") == "mmpa/ur5e_1/runner/snapshot"
    assert p.runner_images_key("ur5e_1") == "mmpa/ur5e_1/runner/images"


@pytest.mark.parametrize("robot", ["", "a/b", "r*", "r$", "a b", "x?y", "**"])
@pytest.mark.parametrize("helper", [p.runner_snapshot_key, p.runner_images_key])
def test_bad_robot_id(helper, robot: str) -> None:
    with pytest.raises(ValueError, match="robot id"):
        helper(robot)


@pytest.mark.parametrize("helper", [p.runner_status_key, p.runner_snapshot_key, p.runner_images_key])
def test_no_token_pattern_matches_a_stream_key(helper) -> None:
    """Drivers supervise ``runner/*/alive``; a monitor's subscriptions must not look like tokens."""
    key = zenoh.KeyExpr(helper("r"))
    assert not zenoh.KeyExpr(p.runner_alive_pattern("r")).intersects(key)
    assert zenoh.KeyExpr("mmpa/r/runner/**").intersects(key)      # the secure profile's runner/** rules cover it
