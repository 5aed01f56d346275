"""Registration on real RGB-D pairs (TUM RGB-D, CC BY 4.0, in ../shared/data): right poses are
accepted with a bound that covers their error, and poses that are off (5+ cm, seen from two
cues that disagree) are refused, never silently accepted.

Tolerances are about 2x the figures measured by ``mmpa bench registration --suite real``
(quoted beside each case); the motion-capture truth itself is good to a few millimetres here.
"""

from __future__ import annotations

import numpy as np
import pytest

from mmpa_bt.bench.real_data import load_sequence
from mmpa_bt.geometry import E_R, E_t, inv_T
from mmpa_bt.registration import RegistrationConfig, prepare_reference, register
from tests.paths import SHARED_DATA

pytestmark = pytest.mark.skipif(not (SHARED_DATA / "tum_fr1_desk").is_dir(), reason="needs ../shared/data")

CFG = RegistrationConfig()


@pytest.fixture(scope="module")
def sequences():
    return {name: load_sequence(name, SHARED_DATA) for name in ("fr1_desk", "fr1_plant", "fr3_teddy")}


def _register(sequences, name: str, target: int, source: int, init: np.ndarray | None = None):
    frames = sequences[name]
    ref = prepare_reference(frames[target].frame, CFG, frame=frames[target].frame)
    result = register(frames[source].frame, ref, init_T_target_source=init, config=CFG)
    T_gt = inv_T(frames[target].T_world_cam) @ frames[source].T_world_cam
    return result, T_gt


# (sequence, target, source, E_t bound m): measured E_t 2.2 / 6.8 / 11.6 / 3.5 mm
ACCEPTED = [("fr1_desk", 0, 1, 0.005), ("fr1_desk", 1, 4, 0.014), ("fr1_desk", 0, 5, 0.024),
            ("fr3_teddy", 0, 2, 0.008)]


@pytest.mark.parametrize(("name", "target", "source", "max_E_t"), ACCEPTED)
def test_right_poses_are_accepted_within_their_bound(sequences, name, target, source, max_E_t):
    result, T_gt = _register(sequences, name, target, source)
    assert result.converged, result.failure
    error = E_t(T_gt, result.T_target_source)
    assert error < max_E_t
    assert E_R(T_gt, result.T_target_source) < 0.05
    u = result.uncertainty
    assert u is not None and error <= u.bound_t_m and u.bound_t_m <= CFG.max_error_t_m


# fr1/plant at 15-25 deg: ours lands 77 / 135 mm off (the paper's pipeline 53 mm / 1.6 m)
@pytest.mark.parametrize(("target", "source"), [(4, 6), (5, 7)])
def test_poses_that_are_off_are_refused(sequences, target, source):
    result, T_gt = _register(sequences, "fr1_plant", target, source)
    assert not result.converged
    assert result.failure.startswith(("uncertain", "low overlap"))
    if result.T_target_source is not None:      # it is off indeed: the refusal was not for nothing
        assert E_t(T_gt, result.T_target_source) > 0.03


def test_the_bound_grows_where_geometry_and_colour_disagree(sequences):
    off, _ = _register(sequences, "fr1_plant", 4, 6)
    right, _ = _register(sequences, "fr1_desk", 0, 1)
    assert off.uncertainty is not None and right.uncertainty is not None
    # measured: 59 mm against 5.6 mm
    assert off.uncertainty.disagreement_t_m > 0.03 > 0.012 > right.uncertainty.disagreement_t_m
    assert "geometry and colour disagree" in (off.failure or "") or off.failure.startswith("low overlap")


def test_the_guess_ipe_gives_does_not_change_a_right_answer(sequences):
    without, T_gt = _register(sequences, "fr1_desk", 2, 3)
    guessed, _ = _register(sequences, "fr1_desk", 2, 3, init=np.eye(4))
    assert without.converged and guessed.converged
    assert guessed.global_method is None                 # the guess was accepted: no global stage
    assert E_t(without.T_target_source, guessed.T_target_source) < 0.002
    assert E_t(T_gt, guessed.T_target_source) < 0.007   # measured 3.1 mm


# fr3/teddy at 5-10 deg: (target, source, E_t bound m); measured by the real suite 4.8 / 8.6 / 14.5 mm
# (the paper's pipeline 67 / 82 / 82 mm off there, and claiming it)
ARBITRATED = [(12, 16, 0.015), (12, 17, 0.02), (10, 15, 0.03)]


@pytest.mark.parametrize(("target", "source", "max_E_t"), ARBITRATED)
def test_the_target_image_decides_between_methods_that_disagree(sequences, target, source, max_E_t):
    """FGR + ICP settle 5-9 cm off with a fitness above 0.9, while the image stage's estimate,
    refined, stays near the truth. Seen from the taught camera, the wrong pose's points miss the
    taught depth and its intensities no longer line up: the image estimate wins and is accepted
    (before the cross-check the wrong one was: a silent error)."""
    result, T_gt = _register(sequences, "fr3_teddy", target, source)
    assert result.converged, result.failure
    assert result.global_method == "image"
    a = result.arbitration
    assert a is not None and a["methods"] == ["fgr", "image"] and a["winner"] == "image"
    assert a["correlation"][1] - a["correlation"][0] > 0.05            # measured 0.06-0.14
    assert E_t(T_gt, result.T_target_source) < max_E_t


def test_without_a_clear_winner_disagreeing_methods_are_refused(sequences):
    """The same pair with the arbitration's margin out of reach: the disagreement stays in the
    bound and the pose is refused, never accepted."""
    cfg = CFG.model_copy(update={"arbitration_min_correlation_gain": 0.9})
    frames = sequences["fr3_teddy"]
    ref = prepare_reference(frames[12].frame, cfg)
    result = register(frames[16].frame, ref, config=cfg)
    assert not result.converged and result.failure.startswith("uncertain")
    assert result.uncertainty.cross_checked_by == "image"
    assert result.uncertainty.method_disagreement_t_m > 0.03          # measured 58 mm
    assert result.arbitration is not None and result.arbitration["winner"] is None


def test_small_corrections_of_the_guess_skip_the_cross_check():
    from mmpa_bt.geometry import T_from_xyzrpy
    from mmpa_bt.registration.corroborate import small_correction

    near = T_from_xyzrpy([0.005, 0.0, 0.0, 0.0, 0.0, 1.0])            # degrees
    far = T_from_xyzrpy([0.0, 0.0, 0.0, 0.0, 0.0, 3.0])
    assert small_correction(np.eye(4), near, CFG)
    assert not small_correction(np.eye(4), far, CFG)
    assert not small_correction(None, near, CFG)                     # no guess: always cross-checked
