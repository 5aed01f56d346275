"""A connection whose claim the drivers ended (its token lapsed on a starved machine) claims them
anew: before, the arm refuses every motion with NOT_IN_CONTROL and does not move; after
``reclaim()``, the same connection moves it again. The sim drivers over loopback zenoh."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.interfaces import DriverError, MotionState
from mmpa_bt.app.connection import SimOptions, connect_robot
from mmpa_bt.robot_config import load_robot_config

pytestmark = pytest.mark.slow


def _nudge(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.stack([q, q + np.array([0.05, 0, 0, 0, 0, 0])]), np.array([0.0, 1.0])


def test_a_connection_that_lost_its_claim_claims_again_and_moves():
    cfg = load_robot_config()
    with connect_robot(cfg, SimOptions(seed=0)) as conn:
        arm = conn.clients.arm
        q0 = np.asarray(arm.get_state().q, dtype=float)
        first = conn.claim.claim_id
        conn.claim.close()                          # as the drivers do when the claimant's token goes
        with pytest.raises(DriverError) as refused:
            arm.move_joints(*_nudge(q0))
        assert refused.value.code == "NOT_IN_CONTROL"
        assert np.allclose(conn.world.truth()["q"], q0)       # nothing moved
        conn.reclaim()
        assert conn.claim.claim_id != first
        motion_id = arm.move_joints(*_nudge(q0))
        deadline = time.monotonic() + 30.0
        while not (status := arm.motion_status(motion_id)).done and time.monotonic() < deadline:
            time.sleep(0.02)
        assert status.state == MotionState.SUCCEEDED, status
        assert conn.world.truth()["q"][0] == pytest.approx(q0[0] + 0.05, abs=1e-3)
