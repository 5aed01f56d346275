"""Colour moved onto depth: a capture whose colour image is displaced against its depth (colour and
depth exposed apart on a moving camera; fr1/plant, TUM RGB-D, CC BY 4.0, in ../shared/data) is
measured from its own outlines and corrected, for frames and coloured clouds alike; a capture the
measure cannot read keeps its colours.

Figures quoted beside the cases were measured on these frames (quiet machine); tolerances about 2x.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mmpa_bt.bench.real_data import load_sequence
from mmpa_bt.geometry import E_R, E_t, inv_T
from mmpa_bt.registration import PreparedReference, RegistrationConfig, prepare_reference, register
from mmpa_bt.registration.color_alignment import (
    NOT_MEASURED,
    align_cloud_colors,
    align_frame,
    aligned_input,
    estimate_color_shift,
)
from mmpa_bt.rgbd import frame_points, frame_to_cloud
from tests.paths import SHARED_DATA

pytestmark = pytest.mark.skipif(not (SHARED_DATA / "tum_fr1_plant").is_dir(), reason="needs ../shared/data")

CFG = RegistrationConfig()


@pytest.fixture(scope="module")
def plant():
    return load_sequence("fr1_plant", SHARED_DATA)


@pytest.fixture(scope="module")
def desk():
    return load_sequence("fr1_desk", SHARED_DATA)


def _moved(frame, du: float, dv: float):
    """``frame`` with its colour displaced so that colour pixel (u + du, v + dv) shows depth pixel (u, v)."""
    import cv2

    M = np.float32([[1, 0, du], [0, 1, dv]])
    h, w = frame.color.shape[:2]
    color = cv2.warpAffine(frame.color, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return dataclasses.replace(frame, color=color)


def test_a_known_displacement_is_measured(plant):
    """fr1/plant frame 3 reads (1.1, -1.4) px by itself; moved by (+6, -3) more, it reads that much more."""
    frame = plant[3].frame
    before = estimate_color_shift(frame.color, frame.depth, CFG)
    after = estimate_color_shift(_moved(frame, 6.0, -3.0).color, frame.depth, CFG)
    assert after.applied and after.correlation >= CFG.color_alignment_min_correlation
    moved_by = np.subtract(after.shift_px, before.shift_px)
    assert np.allclose(moved_by, [6.0, -3.0], atol=0.6)


def test_an_ambiguous_measure_is_not_applied(desk):
    """fr1/desk frame 1 (blurred, seen from above): shifts 25 px apart correlate alike (0.24 / 0.22): no shift."""
    frame = desk[1].frame
    same, alignment = align_frame(frame, CFG)
    assert same is frame and not alignment.applied and alignment.reason.startswith("ambiguous")


def test_a_displaced_real_capture_is_corrected_and_then_reads_aligned(plant):
    """fr1/plant frame 7: the camera turns fast; its colour sits (15, 6) px off its depth outlines."""
    frame = plant[7].frame
    aligned, alignment = align_frame(frame, CFG)
    assert alignment.applied
    assert np.hypot(*alignment.shift_px) > 8.0                               # measured 15.9 px
    assert alignment.correlation > alignment.zero_correlation + 0.1         # measured 0.31 against 0.13
    assert aligned is not frame and np.array_equal(aligned.depth, frame.depth)
    assert not np.array_equal(aligned.color, frame.color)
    assert aligned.meta["color_alignment"]["applied"] is True
    again = estimate_color_shift(aligned.color, aligned.depth, CFG)
    assert np.hypot(*again.shift_px) < 1.0


def test_a_cloud_is_corrected_like_its_frame(plant):
    frame = plant[4].frame
    _, by_frame = align_frame(frame, CFG)
    points, colors = frame_points(frame)
    new_colors, by_cloud = align_cloud_colors(points, colors, CFG)
    assert by_frame.applied and by_cloud.applied
    # measured (4.7, -4.8) px on the frame, (3.1, -3.8) on the cloud's rendering (holes and the pure-shift
    # model differ a little): within 2.5 px; over plant's ten frames they differ by at most 1.6 px
    assert np.allclose(by_cloud.shift_px, by_frame.shift_px, atol=2.5)
    assert new_colors.shape == colors.shape and not np.allclose(new_colors, colors)
    assert new_colors.min() >= 0.0 and new_colors.max() <= 1.0
    cloud = frame_to_cloud(frame)
    out, alignment = aligned_input(cloud, CFG)
    assert alignment.applied and out is not cloud and len(out.points) == len(cloud.points)
    assert np.array_equal(np.asarray(out.points), np.asarray(cloud.points))


def test_what_cannot_be_measured_keeps_its_colours(plant):
    frame = plant[2].frame
    grey = dataclasses.replace(frame, color=np.full_like(frame.color, 128))        # no colour edges at all
    same, alignment = align_frame(grey, CFG)
    assert same is grey and not alignment.applied
    no_depth = dataclasses.replace(frame, depth=np.zeros_like(frame.depth))
    same, alignment = align_frame(no_depth, CFG)
    assert same is no_depth and not alignment.applied and "valid depth" in alignment.reason
    off = CFG.model_copy(update={"align_color": False})
    same, alignment = align_frame(frame, off)
    assert same is frame and alignment == NOT_MEASURED
    colorless = frame_to_cloud(frame)
    colorless.colors = type(colorless.colors)()
    same, alignment = aligned_input(colorless, CFG)
    assert same is colorless and alignment == NOT_MEASURED


def test_unreadable_outlines_are_not_corrected():
    """Colour that does not follow the depth outlines (noise) gives no shift: it is not applied."""
    rng = np.random.default_rng(0)
    depth = np.ones((240, 320), np.float32)
    depth[60:180, 80:240] = 0.8                                         # one box in front of a wall
    color = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
    alignment = estimate_color_shift(color, depth, CFG)
    assert not alignment.applied and "do not correlate" in alignment.reason


def test_a_fast_turning_pair_is_right_once_colour_sits_on_depth(plant):
    """fr1/plant 6 -> 7 (8.5 deg, 7 cm, IPE-like): colour 7 and 16 px off depth made geometry and colour
    disagree by 13 mm / 0.04 and the pose (27 mm off) was refused; aligned, it is accepted 19 mm off
    (the paper's pipeline: 35 mm), and without the alignment it is still refused."""
    T_gt = inv_T(plant[6].T_world_cam) @ plant[7].T_world_cam
    ref = prepare_reference(plant[6].frame, CFG)
    assert ref.color_alignment is not None and ref.color_alignment["applied"]          # both are recorded
    assert PreparedReference.from_arrays(ref.to_arrays()).color_alignment == ref.color_alignment
    result = register(plant[7].frame, ref, config=CFG)
    assert result.color_alignment is not None and result.color_alignment["applied"]
    assert result.converged, result.failure
    assert E_t(T_gt, result.T_target_source) < 0.035 and E_R(T_gt, result.T_target_source) < 0.07
    assert E_t(T_gt, result.T_target_source) <= result.uncertainty.bound_t_m
    off = CFG.model_copy(update={"align_color": False})
    unaligned = register(plant[7].frame, prepare_reference(plant[6].frame, off), config=off)
    assert not unaligned.converged and unaligned.failure.startswith("uncertain")
