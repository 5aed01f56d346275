"""The colour image's misalignment against depth from the board's edge (mmpa_bt.calibration.colour_depth)."""

from __future__ import annotations

import numpy as np
import pytest

from mmpa_bt.calibration.colour_depth import (
    MIN_EDGE_SAMPLES,
    BoardOutline,
    ColourDepthMisalignment,
    EdgeSamples,
    board_edge_samples,
    fit_misalignment,
    observation_in_depth,
)
from mmpa_bt.calibration.detect import BoardObservation, project, solve_board_pose
from mmpa_bt.geometry import inv_T, rotation_angle_deg

from .test_hand_eye_solve import SPEC, X_TRUE, Y_TRUE, K, _corners, _views

OUTLINE = BoardOutline(margin_m=0.01, thickness_m=0.003)
#: the colour image against depth: shifted (0.8, -0.5) px, rotated 0.1 deg about the centre
TRUE_WARP = ColourDepthMisalignment(du=0.8, dv=-0.5, rotation_deg=0.1, sigma=(0.0, 0.0, 0.0), n_samples=0, rms_px=0.0)


def _colour_pixels(uv_depth: np.ndarray, w: ColourDepthMisalignment) -> np.ndarray:
    c = np.array([K.cx, K.cy])
    th = np.radians(w.rotation_deg)
    r = uv_depth - c
    return uv_depth + np.array([w.du, w.dv]) + th * np.stack([r[:, 1], -r[:, 0]], axis=1)


def _depth_image(T_camera_board: np.ndarray, outline: BoardOutline, rng: np.random.Generator, noise_m: float) -> np.ndarray:
    """Ray-cast depth (m) of the board's top face (its outline) on a table ``thickness`` below it."""
    v, u = np.mgrid[0:K.height, 0:K.width].astype(float)
    r = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1)
    R, o = T_camera_board[:3, :3], T_camera_board[:3, 3]
    n = R[:, 2]

    def hit(h: float) -> tuple[np.ndarray, np.ndarray]:
        s = (n @ o + h) / (r @ n)
        p_board = (s[..., None] * r - o) @ R
        return s, p_board

    z_top, p = hit(0.0)
    z_table, _ = hit(outline.thickness_m)
    w, h = SPEC.size_m
    m = outline.margin_m
    on_board = (p[..., 0] >= -m) & (p[..., 0] <= w + m) & (p[..., 1] >= -m) & (p[..., 1] <= h + m)
    z = np.where(on_board, z_top, z_table)
    return z + rng.normal(0.0, noise_m, z.shape)


def _views_seen(n: int, warp: ColourDepthMisalignment, outline: BoardOutline = OUTLINE, seed: int = 0):
    rng = np.random.default_rng(seed)
    P = _corners()
    out = []
    for A in _views(n):
        T_cb = inv_T(X_TRUE) @ inv_T(A) @ Y_TRUE
        uv_colour = _colour_pixels(project(K, T_cb, P), warp) + rng.normal(0.0, 0.1, (len(P), 2))
        T, rms = solve_board_pose(P, uv_colour, K)
        obs = BoardObservation(np.arange(len(P)), uv_colour, P, T, rms)
        out.append((obs, _depth_image(T_cb, outline, rng, 0.0003), T_cb))
    return out


def test_the_warp_is_recovered_from_the_board_edges_and_the_corners_moved_into_depth():
    """10 views, 0.3 mm depth noise, 0.1 px corner noise: the warp comes back within 0.08 px and 0.015 deg
    (measured 0.035 px / 0.007 deg off), and the board poses of the moved corners are the depth camera's."""
    seen = _views_seen(10, TRUE_WARP)
    samples = EdgeSamples.concat([board_edge_samples(depth, obs, SPEC, OUTLINE) for obs, depth, _ in seen])
    mis = fit_misalignment(samples, K)
    assert mis is not None and mis.n_samples > 1000
    assert mis.du == pytest.approx(0.8, abs=0.08) and mis.dv == pytest.approx(-0.5, abs=0.08)
    assert mis.rotation_deg == pytest.approx(0.1, abs=0.015)
    # board poses against the depth camera's: 0.127 deg off on average from the colour corners, 0.048 deg
    # from the moved ones (PnP noise), the rotation about the optical axis 0.098 -> 0.009 deg
    before = [rotation_angle_deg(inv_T(T_true) @ obs.T_camera_board) for obs, _, T_true in seen]
    moved = [observation_in_depth(obs, mis, K) for obs, _, _ in seen]
    after = [rotation_angle_deg(inv_T(T_true) @ m.T_camera_board) for m, (_, _, T_true) in zip(moved, seen)]
    assert np.mean(before) > 0.08 and np.mean(after) < 0.1
    assert np.mean(after) < np.mean(before) / 2
    assert np.allclose(moved[0].image_points, mis.depth_pixels(seen[0][0].image_points, K))
    d = mis.to_dict()
    assert set(d) == {"du_px", "dv_px", "rotation_deg", "sigma", "n_samples", "rms_px"}


def test_depth_pixels_invert_the_warp():
    uv = np.array([[0.0, 0.0], [639.0, 479.0], [320.0, 100.0]])
    back = TRUE_WARP.depth_pixels(_colour_pixels(uv, TRUE_WARP), K)
    assert np.allclose(back, uv, atol=1e-4)


def test_no_step_in_depth_gives_no_estimate():
    """A board flush with its surface (no depth step): few edge samples (noise; measured 56), no misalignment."""
    seen = _views_seen(3, TRUE_WARP, outline=BoardOutline(0.01, 1e-6))
    samples = EdgeSamples.concat([board_edge_samples(depth, obs, SPEC, OUTLINE) for obs, depth, _ in seen])
    assert len(samples.d) < MIN_EDGE_SAMPLES
    assert fit_misalignment(samples, K) is None
    assert fit_misalignment(EdgeSamples.concat([]), K) is None


def test_bad_inputs():
    with pytest.raises(ValueError, match="thickness_m"):
        BoardOutline(0.01, 0.0)
    with pytest.raises(ValueError, match="margin_m"):
        BoardOutline(-0.01, 0.003)
    obs, depth, _ = _views_seen(1, TRUE_WARP)[0]
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        board_edge_samples(depth[..., None], obs, SPEC, OUTLINE)
