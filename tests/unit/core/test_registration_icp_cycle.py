"""ICP stops midway when its correspondences alternate between two sets (a two-state cycle)
instead of swapping the two poses until its iterations run out; a problem that converges is not
taken for a cycle.

The cycle is real: fr1/desk frames 0 and 1 (TUM RGB-D, CC BY 4.0, in ../shared/data) at the
coarsest level, from the guess IPE passes (I), swapped two poses 0.8 mm apart for 26 of the 30
iterations before the cycle test (updates of equal length, cosine -1.00).
"""

from __future__ import annotations

import numpy as np
import pytest

import mmpa_bt.registration.icp as icp_module
from mmpa_bt.bench.real_data import load_sequence
from mmpa_bt.geometry import E_R, E_t
from mmpa_bt.registration import RegistrationConfig, prepare_reference
from mmpa_bt.registration.icp import icp, twist_to_T
from mmpa_bt.registration.prepare import level_from_points
from mmpa_bt.registration.source import preprocess_source
from tests.paths import SHARED_DATA

CFG = RegistrationConfig()


def _coarse_icp(src, ref, max_iterations: int = 30):
    lv = ref.levels[0]
    return icp(src.levels[0], lv, np.eye(4), CFG.icp_distance(lv.voxel_m), max_iterations, src.colored,
               CFG.lambda_geometric, CFG.coarse_tolerance, depth_noise_per_m2=CFG.depth_noise_per_m2)


@pytest.mark.skipif(not (SHARED_DATA / "tum_fr1_desk").is_dir(), reason="needs ../shared/data")
def test_a_cycle_on_real_frames_stops_midway(monkeypatch):
    frames = load_sequence("fr1_desk", SHARED_DATA)
    ref = prepare_reference(frames[0].frame, CFG, frame=frames[0].frame)
    src = preprocess_source(frames[1].frame, ref, CFG)
    out = _coarse_icp(src, ref)
    assert out.cycled and out.converged_early
    assert out.iterations <= 8                              # measured: 5 (30 before)
    monkeypatch.setattr(icp_module, "CYCLE_COSINE", -2.0)   # no cycle test: the old behaviour
    swapping = _coarse_icp(src, ref)
    assert not swapping.cycled and swapping.iterations == 30
    one_more = _coarse_icp(src, ref, max_iterations=31)     # the other pose of the cycle
    # midway between the two poses that the old loop swapped: about 0.4 mm from each
    gap = E_t(swapping.T, one_more.T)
    assert 1e-4 < gap < 5e-3
    for T in (swapping.T, one_more.T):
        assert E_t(out.T, T) < 0.75 * gap and E_R(out.T, T) < 0.01


def test_a_converging_problem_is_not_taken_for_a_cycle():
    rng = np.random.default_rng(3)
    # three faces of a box, 0.3 m, 2 mm noise-free samples: every direction is constrained
    u, v = rng.uniform(0.0, 0.3, (2, 3000))
    faces = [np.c_[u, v, np.zeros_like(u)], np.c_[u, np.zeros_like(u), v], np.c_[np.zeros_like(u), u, v]]
    points = np.vstack(faces) + np.array([-0.15, -0.15, 0.6])
    target = level_from_points(points, None, 0.004, CFG, normals=True, gradients=False)
    T_true = twist_to_T(np.array([0.01, -0.015, 0.008, 0.004, -0.003, 0.005]))
    source = level_from_points((points - T_true[:3, 3]) @ T_true[:3, :3], None, 0.004, CFG, normals=True,
                               gradients=False)
    out = icp(source, target, np.eye(4), 0.03, 50, False, 1.0, 1e-7)
    assert out.converged_early and not out.cycled
    assert E_t(T_true, out.T) < 1e-4 and E_R(T_true, out.T) < 1e-4
