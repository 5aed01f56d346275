"""The target's own image as judge between two estimates (mmpa_bt.registration.reprojection),
on a synthetic textured scene whose truth is exact: the right pose scores higher than a pose
a few centimetres off, the view survives a round trip through the prepared reference's
arrays, and arbitration picks a winner only with a clear margin."""

from __future__ import annotations

import numpy as np
import pytest

from mmpa_bt.geometry import T_from_xyzrpy
from mmpa_bt.registration import RegistrationConfig, prepare_reference
from mmpa_bt.registration.prepare import PreparedReference
from mmpa_bt.registration.reprojection import (
    ReprojectionScore,
    ReprojectionView,
    arbitrate,
    reprojection_score,
    view_of_frame,
)
from mmpa_bt.rgbd import Intrinsics, RGBDFrame, frame_points

CFG = RegistrationConfig()
K = Intrinsics(fx=320.0, fy=320.0, cx=160.0, cy=120.0, width=320, height=240)


def _textured_frame() -> RGBDFrame:
    """A slanted wall (1.0-1.4 m) with a box in front of it, painted with smooth noise."""
    v, u = np.mgrid[0:K.height, 0:K.width].astype(float)
    depth = 1.0 + 0.4 * u / K.width
    box = (u > 120) & (u < 200) & (v > 80) & (v < 160)
    depth[box] = 0.8
    rng = np.random.default_rng(3)
    noise = rng.random((K.height // 8 + 1, K.width // 8 + 1))
    grey = np.kron(noise, np.ones((8, 8)))[:K.height, :K.width]
    color = (np.stack([grey, 0.5 * grey + 0.25, 1.0 - grey], axis=2) * 255).astype(np.uint8)
    return RGBDFrame(color=color, depth=depth.astype(np.float32), intrinsics=K)


@pytest.fixture(scope="module")
def scene():
    frame = _textured_frame()
    points, colors = frame_points(frame)
    return frame, points, colors.mean(axis=1) / (255.0 if colors.max() > 1.0 else 1.0)


def test_the_view_of_a_frame_is_downsampled_with_its_intrinsics():
    frame = _textured_frame()
    view = view_of_frame(frame, max_width=100)            # 320 px -> every 4th pixel
    assert view.depth.shape == (60, 80) and view.intensity.shape == (60, 80)
    assert view.intrinsics.width == 80 and view.intrinsics.fx == pytest.approx(80.0)
    assert view.intensity.min() >= 0.0 and view.intensity.max() <= 1.0
    assert view_of_frame(frame, max_width=320).depth.shape == (240, 320)


def test_the_right_pose_scores_higher_than_a_pose_that_is_off(scene):
    frame, points, intensity = scene
    view = view_of_frame(frame, 320)
    right = reprojection_score(points, intensity, np.eye(4), view, CFG, voxel_m=0.005)
    off = reprojection_score(points, intensity, T_from_xyzrpy([0.03, 0.0, 0.0, 0.0, 0.0, 1.0]), view, CFG,
                             voxel_m=0.005)
    assert right.agreement > 0.99 and right.correlation > 0.99
    assert off.correlation < right.correlation - 0.1
    assert arbitrate(off, right, CFG) == 1 and arbitrate(right, off, CFG) == 0


def test_a_pose_that_sees_nothing_scores_zero(scene):
    frame, points, intensity = scene
    behind = T_from_xyzrpy([0.0, 0.0, -5.0, 0.0, 0.0, 0.0])            # every point behind the camera
    s = reprojection_score(points, intensity, behind, view_of_frame(frame, 320), CFG, voxel_m=0.005)
    assert s == ReprojectionScore(0.0, 0.0, 0)


def test_arbitration_needs_a_clear_margin_in_both_cues():
    a = ReprojectionScore(agreement=0.90, correlation=0.90, points=5000)
    assert arbitrate(a, ReprojectionScore(0.90, 0.88, 5000), CFG) is None            # correlation too close
    assert arbitrate(a, ReprojectionScore(0.95, 0.80, 5000), CFG) is None            # depth prefers the other
    assert arbitrate(a, ReprojectionScore(0.91, 0.80, 5000), CFG) == 0
    assert arbitrate(ReprojectionScore(0.90, 0.95, 10), a, CFG) is None             # too few points to judge


def test_the_prepared_reference_keeps_its_view_through_its_arrays():
    frame = _textured_frame()
    prep = prepare_reference(frame, CFG)
    assert prep.view is not None and prep.view.depth.shape[1] <= CFG.reprojection_view_width
    back = PreparedReference.from_arrays(prep.to_arrays())
    assert back.view is not None
    np.testing.assert_array_equal(back.view.depth, prep.view.depth)
    assert back.view.intrinsics == prep.view.intrinsics


def test_a_view_whose_image_does_not_match_its_intrinsics_is_refused():
    arrays = view_of_frame(_textured_frame(), 320).to_arrays()
    arrays["depth"] = arrays["depth"][:10]
    with pytest.raises(ValueError, match="reprojection view"):
        ReprojectionView.from_arrays(arrays)
