"""``calibrate_hand_eye`` in the full simulated world (the announced calibration, every error source on) with the
lens, the arm flex and the depth alignment: the bias of the plain refinement goes (zenoh loopback, in-process sim)."""

from __future__ import annotations

import numpy as np
import pytest

from mmpa_bt.app.calibrate import calibrate_hand_eye
from mmpa_bt.app.connection import SimOptions, connect_robot
from mmpa_bt.app.progress import ProgressPrinter
from mmpa_bt.bench.hand_eye import HANDEYE_WORLD, world_overrides
from mmpa_bt.robot_config import load_robot_config

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


def test_flex_and_depth_alignment_remove_the_full_worlds_bias(tmp_path):
    """10 views, seed 4: measured 2.13 mm / 0.041 deg from the true hand-eye (the plain refinement of the same
    views: 3.42 mm / 0.78 deg); the misalignment found is the world's colour-to-depth one (measured [0.84, -0.46] px,
    0.104 deg; the world's [0.8, -0.5] px, 0.1 deg)."""
    cfg = load_robot_config(None)
    with connect_robot(cfg, SimOptions(seed=4, world=HANDEYE_WORLD, extra=world_overrides("announced"))) as conn:
        world = conn.world.config
        run = calibrate_hand_eye(cfg, conn, tmp_path, n_poses=10, printer=ProgressPrinter(quiet=True),
                                 view_options={"azimuth0_deg": 53.0 * 4}, refine_intrinsics=True, refine_arm_flex=True,
                                 align_depth=True)
    r = run.report
    assert r["n_used"] >= 8
    assert r["truth_error_deg"] < 0.1 and r["truth_error_mm"] < 3.0
    c2d = r["colour_to_depth"]
    du, dv = world.camera.noise.color.misalignment_px
    assert c2d["du_px"] == pytest.approx(du, abs=0.15) and c2d["dv_px"] == pytest.approx(dv, abs=0.15)
    assert c2d["rotation_deg"] == pytest.approx(world.camera.noise.color.misalignment_deg, abs=0.03)
    flex = r["arm_flex"]
    assert flex["compliance_rad_per_nm"]["shoulder"] > 0 and flex["payload_kg"] == 0.0
    assert set(r["refined_intrinsics"]) == {"fx", "fy", "cx", "cy", "k1", "k2"}
    assert "DEPTH_EDGES_UNUSABLE" not in {w["code"] for w in r["warnings"]}
    assert np.isfinite(r["rms_px"]) and r["rms_px"] < 0.3
