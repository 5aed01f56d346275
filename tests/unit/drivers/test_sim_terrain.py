"""The ground under the simulated base: the speed bump of Site 2' and how the base settles on it."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.interfaces import MotionState
from drivers.sim.base import SimBase
from drivers.sim.config import (
    SpeedBumpConfig,
    TerrainConfig,
    WorldConfig,
    load_world_config,
)
from drivers.sim.terrain import ground_height, settle_on_terrain
from drivers.sim.world import SimWorld
from mmpa_bt.geometry import inv_T, xyzrpy_from_T
from tests.fakes.clock import ManualClock

BUMP_ACROSS_X = TerrainConfig(speed_bump=SpeedBumpConfig(center_xy=[1.0, 0.0], yaw_deg=90.0))


def test_ground_height_is_the_triangular_prism():
    t = BUMP_ACROSS_X
    h = ground_height(t, np.array([[1.0, 0.0], [1.0875, 0.3], [1.2, 0.0], [1.0, 0.6], [0.0, 0.0]]))
    assert h == pytest.approx([0.05, 0.025, 0.0, 0.0, 0.0])
    assert np.all(ground_height(TerrainConfig(), np.random.default_rng(0).uniform(-3, 3, (50, 2))) == 0)


def test_flat_floor_gives_a_level_base():
    T = settle_on_terrain(TerrainConfig(), 0.3, -0.2, 25.0)
    assert xyzrpy_from_T(T) == pytest.approx([0.3, -0.2, 0.0, 0.0, 0.0, 25.0], abs=1e-9)
    # off the bump (well clear of it): also level
    T = settle_on_terrain(BUMP_ACROSS_X, -1.0, 0.0, 10.0)
    assert xyzrpy_from_T(T)[2:5] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)


def test_front_wheels_on_the_ridge_pitch_the_base_up():
    # front contacts at x + 0.22 = 1.0 (the ridge, 50 mm), rear ones on the floor
    T = settle_on_terrain(BUMP_ACROSS_X, 0.78, 0.0, 0.0)
    _, _, z, roll, pitch, yaw = xyzrpy_from_T(T)
    assert pitch == pytest.approx(-np.degrees(np.arctan2(0.05, 0.44)), abs=0.05)   # nose up = negative pitch
    assert z == pytest.approx(0.025, abs=1e-3) and abs(roll) < 1e-6 and abs(yaw) < 1e-6
    # every contact rests on or above the ground, none below
    contacts = np.array([[0.22, 0.2, 0], [0.22, -0.2, 0], [-0.22, 0.2, 0], [-0.22, -0.2, 0]])
    pts = contacts @ T[:3, :3].T + T[:3, 3]
    assert np.all(pts[:, 2] >= ground_height(BUMP_ACROSS_X, pts[:, :2]) - 1e-3)


def test_a_bump_under_one_side_rolls_the_base():
    along_x = TerrainConfig(speed_bump=SpeedBumpConfig(center_xy=[0.0, 0.2], yaw_deg=0.0))   # under the left wheels
    roll = xyzrpy_from_T(settle_on_terrain(along_x, 0.0, 0.0, 0.0))[3]
    assert roll == pytest.approx(np.degrees(np.arctan2(0.05, 0.40)), abs=0.05)


def test_site2p_parks_with_real_roll_pitch_and_height_changes():
    world = SimWorld(load_world_config("site2p"), clock=ManualClock())
    taught = world.T_map_mobile()
    z, pitch = xyzrpy_from_T(taught)[[2, 4]]
    assert 0.005 < z < 0.03 and -6.0 < pitch < -1.0            # taught standing on the bump
    base = SimBase(world)
    rel = []
    for _ in range(30):
        nav = base.navigate(taught)
        world._clock.advance(world.config.base.navigation_duration_s / world.config.speedup)
        assert base.navigation_status(nav).state == MotionState.SUCCEEDED
        rel.append(xyzrpy_from_T(inv_T(taught) @ world.T_map_mobile()))
        assert np.allclose(world.truth()["parking_error_xyzrpy"], rel[-1], atol=1e-9)
    rel = np.array(rel)
    # the paper's Site 2' spread: tz 5.4 mm, roll 1.26 deg, pitch 2.7 deg (std)
    assert 0.002 < rel[:, 2].std() < 0.02
    assert 0.3 < rel[:, 3].std() < 4.0 and 0.5 < rel[:, 4].std() < 5.0
    assert rel[:, 5].std() > 5.0                                 # yaw spread of the preset (14.7 deg)


def test_no_tilt_without_a_bump_under_the_wheels():
    cfg = load_world_config("site2p", terrain={"speed_bump": {"center_xy": [5.0, 5.0]}},
                            parking_error={"preset": "site2p", "terrain_residual_std": [0.0, 0.0, 0.0]})
    world = SimWorld(cfg, clock=ManualClock())
    base = SimBase(world)
    for _ in range(5):
        base.navigate(np.eye(4))
        world._clock.advance(1.0)
        e = world.truth()["parking_error_xyzrpy"]
        assert e[2:5] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)


def test_site2p_needs_a_speed_bump():
    with pytest.raises(ValidationError, match="speed_bump"):
        WorldConfig(parking_error={"preset": "site2p"})


def test_the_bump_is_in_the_scene():
    from drivers.sim.camera import render
    from drivers.sim.scene import build_scene
    from mmpa_bt.geometry import make_T
    from mmpa_bt.rgbd import Intrinsics

    cfg = load_world_config("site2p")
    scene = build_scene(cfg)
    assert scene.ids_of("speed_bump")
    K = Intrinsics(fx=300, fy=300, cx=39.5, cy=29.5, width=80, height=60)
    T = make_T(np.diag([1.0, -1.0, -1.0]), [0.30, -0.3, 1.0])   # straight down over the ridge
    frame = render(scene, T, K, None, None)
    assert frame.depth[29:31, 39:41] == pytest.approx(0.95, abs=2e-3)
