"""The simulated world's ChArUco calibration board (drivers.sim.config / scene.board)."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.sim.config import CalibrationBoardConfig, load_world_config
from mmpa_bt.geometry import inv_T, make_T, rotation_angle_deg
from tests.paths import REPO

HANDEYE = REPO / "configs" / "sim" / "handeye.yaml"


def _flat(d, prefix=""):
    """(key path, value) leaves of nested dicts and lists."""
    if isinstance(d, dict):
        return [kv for k, v in d.items() for kv in _flat(v, f"{prefix}.{k}")]
    if isinstance(d, list):
        return [kv for i, v in enumerate(d) for kv in _flat(v, f"{prefix}[{i}]")]
    return [(prefix, d)]


def test_the_hand_eye_world_is_the_demo_world_with_a_board():
    """The same robot (true hand-eye, error budget, kinematics, camera) and scene: a hand-eye calibrated
    there is the demo world's (the demo file writes pi, a look-at point to 4 decimals and its Site 1 parking numbers out)."""
    he = load_world_config(HANDEYE)
    demo = load_world_config("demo")
    assert demo.calibration_board is None and he.calibration_board is not None
    a = dict(_flat(he.model_dump(exclude={"calibration_board"})))
    b = dict(_flat(demo.model_dump(exclude={"calibration_board"})))
    assert a.keys() == b.keys()
    differ = [k for k in a if k != ".parking_error.preset" and not (
        a[k] == b[k] or (isinstance(a[k], float) and np.isclose(a[k], b[k], rtol=1e-4, atol=0)))]
    assert differ == []


@pytest.mark.parametrize("field, value, match", [
    ("marker_m", 0.04, "marker_m"),
    ("dictionary", "DICT_FOO", "unknown dictionary"),
    ("center", [1.0, 2.0], "calibration_board.center"),
    ("normal", [0.0, 0.0, 0.0], "zero vector"),
    ("squares_x", 2, "squares_x"),
])
def test_a_bad_board_names_its_field(field, value, match):
    with pytest.raises(ValidationError, match=match) as exc:
        load_world_config(HANDEYE, calibration_board={"center": [0.8, -0.1, 0.503], field: value})
    assert "calibration_board" in str(exc.value)


@pytest.mark.parametrize("normal, yaw", [([0.0, 0.0, 1.0], 0.0), ([0.0, 0.0, 1.0], 30.0), ([-1.0, 0.0, 0.0], 10.0),
                                         ([0.3, -0.2, 0.9], -45.0)])
def test_board_frame_is_opencvs_placed_at_the_centre(normal, yaw):
    b = CalibrationBoardConfig(center=[0.8, -0.1, 0.6], normal=normal, yaw_deg=yaw)
    T = b.T_map_board()
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
    n = np.asarray(normal) / np.linalg.norm(normal)
    assert np.allclose(R[:, 2], -n)                       # z into the board
    w, h = b.board_spec().size_m
    assert np.allclose(T @ [w / 2, h / 2, 0.0, 1.0], [0.8, -0.1, 0.6, 1.0])


def test_the_rendered_board_is_detected_where_it_is():
    """An ideal frame of the board from 0.36 m: the detected pose within 0.2 mm and 0.1 deg of the truth
    (measured: 0.03-0.1 mm, 0.01-0.05 deg)."""
    from drivers.sim.camera import render
    from drivers.sim.scene import build_scene
    from mmpa_bt.calibration.detect import detect_board

    cfg = load_world_config(HANDEYE)
    scene = build_scene(cfg)
    assert scene.ids_of("calibration_board")
    T_map_board = cfg.calibration_board.T_map_board()
    c = np.asarray(cfg.calibration_board.center)
    p = c + np.array([-0.18, 0.05, 0.30])
    z = (c - p) / np.linalg.norm(c - p)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T_map_camera = make_T(np.stack([x, np.cross(z, x), z], axis=1), p)
    frame = render(scene, T_map_camera, cfg.camera.intrinsics())
    obs = detect_board(frame.color, frame.intrinsics, cfg.calibration_board.board_spec())
    assert obs is not None and obs.n_corners >= 20
    T_true = inv_T(T_map_camera) @ T_map_board
    assert np.linalg.norm(obs.T_camera_board[:3, 3] - T_true[:3, 3]) < 0.2e-3
    assert rotation_angle_deg(inv_T(T_true) @ obs.T_camera_board) < 0.1
    # no board in the demo world: nothing detected from the same view
    demo = build_scene(load_world_config("demo"))
    assert detect_board(render(demo, T_map_camera, cfg.camera.intrinsics()).color, frame.intrinsics,
                        cfg.calibration_board.board_spec()) is None
