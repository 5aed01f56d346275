"""Corroboration of low-overlap registrations (mmpa_bt.registration.corroborate).

A partial view (the base turned by 25-35 deg on Site 2') can be fitted well in the wrong
place. Below ``confident_overlap`` a pose is kept only when two independent methods
(init, FGR, image) reach it after refinement; runs of FGR with other seeds do not count
as a second method.
"""

from __future__ import annotations

import numpy as np
import pytest

o3d = pytest.importorskip("open3d")

from mmpa_bt.geometry import E_t, T_from_xyzrpy, inv_T  # noqa: E402
from mmpa_bt.registration import Candidate, Method, RegistrationConfig, register  # noqa: E402
from mmpa_bt.registration.corroborate import corroborated  # noqa: E402
from tests.unit.core.test_registration import _assert_accurate, workbench  # noqa: E402,F401  (fixture)

POINTS = np.random.default_rng(0).uniform(-0.3, 0.3, (500, 3)) + [0.0, 0.0, 0.9]


def _candidate(name):
    method, _, retry = name.partition("#")
    return Candidate(Method(method), int(retry or 0))


def _refined(**poses):
    return {_candidate(name): (T_from_xyzrpy(xyzrpy), None) for name, xyzrpy in poses.items()}


def _overlap(_T):
    return 0.3


def test_two_methods_that_agree_corroborate_each_other():
    refined = _refined(fgr=[0.10, 0, 0, 0, 0, 20], image=[0.1005, 0, 0, 0, 0, 20.05], init=[0, 0, 0, 0, 0, 0])
    chosen, groups = corroborated(refined, POINTS, 0.005, _overlap)
    assert chosen.name in ("fgr", "image")
    assert groups == ["fgr", "image"]


def test_seeds_of_one_method_are_not_a_second_opinion():
    refined = _refined(**{"fgr": [0.3, 0, 0, 0, 0, 5], "fgr#1": [0.3, 0, 0, 0, 0, 5], "init": [0, 0, 0, 0, 0, 0]})
    assert corroborated(refined, POINTS, 0.005, _overlap) == (None, [])


def test_disagreeing_methods_corroborate_nothing():
    refined = _refined(fgr=[0.3, 0, 0, 0, 0, 5], image=[0.1, 0, 0, 0, 0, 20], init=[0, 0, 0, 0, 0, 0])
    assert corroborated(refined, POINTS, 0.005, _overlap) == (None, [])


def test_a_rotation_that_moves_the_points_is_a_disagreement():
    # same translation, 2 deg apart: points 0.9 m away move by ~3 cm
    refined = _refined(fgr=[0.1, 0, 0, 0, 0, 20], image=[0.1, 0, 0, 0, 2, 20])
    assert corroborated(refined, POINTS, 0.005, _overlap) == (None, [])


def test_the_corroborated_pose_with_the_best_overlap_wins():
    refined = _refined(fgr=[0.1, 0, 0, 0, 0, 20], image=[0.1, 0, 0, 0, 0, 20], init=[0.5, 0, 0, 0, 0, 0],
                       **{"fgr#1": [0.5, 0, 0, 0, 0, 0]})
    overlaps = {0.1: 0.25, 0.5: 0.4}
    chosen, groups = corroborated(refined, POINTS, 0.005, lambda T: overlaps[round(float(T[0, 3]), 1)])
    assert chosen.name in ("init", "fgr#1") and groups == ["fgr", "init"]


def test_forced_corroboration_on_a_good_pair_is_accurate(workbench):  # noqa: F811
    source, target, T_gt = workbench
    result = register(source, target, config=RegistrationConfig(frame_stride=2, confident_overlap=1.0))
    assert result.converged, result.failure
    assert len(result.corroborated_by) >= 2 and "fgr" in result.corroborated_by
    _assert_accurate(result, T_gt, t_tol_m=0.003, rot_tol_deg=0.2)


def test_a_confident_overlap_needs_no_corroboration(workbench):  # noqa: F811
    source, target, _ = workbench
    result = register(source, target, config=RegistrationConfig(frame_stride=2))
    assert result.converged and result.corroborated_by == []


def test_one_method_alone_below_confident_overlap_is_refused(workbench):  # noqa: F811
    """FGR only (no init, no image stage): whatever its seeds say, nothing corroborates it."""
    source, target, T_gt = workbench
    cfg = RegistrationConfig(frame_stride=2, confident_overlap=1.0, image_features=False, corroboration_fgr_retries=1)
    result = register(source, target, config=cfg)
    assert not result.converged
    assert "no two independent methods" in result.failure
    assert result.T_target_source is not None                 # kept for diagnosis, not trusted
    assert set(k.split("#")[0] for k in result.candidates) == {"fgr"}


# ----------------------------------------------------------------------------- Site 2' partial views


@pytest.fixture(scope="module")
def site2p_views():
    """The Site 2' world's taught view and a render function for a parked base (sim sensor model)."""
    from drivers.sim.camera import render
    from drivers.sim.config import load_world_config
    from drivers.sim.world import SimWorld
    from mmpa_bt.app.demos import look_at_T_map_camera
    from mmpa_bt.registration import prepare_reference
    from mmpa_bt.rgbd import frame_to_cloud

    world = SimWorld(load_world_config("site2p"))
    cam = world.config.camera
    K = cam.intrinsics()
    demo = world.config.demo.sampling_camera
    T_map_cam0 = look_at_T_map_camera(np.asarray(demo.position), np.asarray(demo.look_at))
    taught = render(world.scene(), T_map_cam0, K, cam.noise, np.random.default_rng(0))
    reference = prepare_reference(frame_to_cloud(taught).voxel_down_sample(0.003), None, taught)
    T_map_mobile = world.config.T_map_mobile_start_T()
    T_map_base0 = T_map_mobile @ world.config.T_mobile_base_T()

    def parked(parking_xyzrpy, seed):
        """(capture, T_target_source truth) with the base parked off by ``parking_xyzrpy`` (m, deg)."""
        T_map_camk = (T_map_mobile @ T_from_xyzrpy(parking_xyzrpy) @ world.config.T_mobile_base_T()
                      @ inv_T(T_map_base0) @ T_map_cam0)
        frame = render(world.scene(), T_map_camk, K, cam.noise, np.random.default_rng(seed))
        return frame, inv_T(T_map_cam0) @ T_map_camk

    return reference, parked


@pytest.mark.parametrize("parking, seed", [
    ([0.0, -0.1, 0.0, 0.0, 0.0, -27.0], 13),    # without corroboration: "converged", 626 mm off
    ([0.12, -0.1, 0.0, 0.0, 0.0, -30.0], 10),   # without corroboration: "converged", 369 mm off
])
def test_a_partial_view_that_fits_the_wrong_place_is_refused(site2p_views, parking, seed):
    reference, parked = site2p_views
    frame, T_gt = parked(parking, seed)
    result = register(frame, reference, init_T_target_source=np.eye(4))
    if result.converged:                      # a corroborated result must then be the right one
        assert E_t(T_gt, result.T_target_source) < 0.01
    else:
        assert "no two independent methods" in result.failure or "overlap" in result.failure


@pytest.mark.parametrize("parking, seed", [
    ([0.0, 0.1, 0.0, 0.0, 0.0, -30.0], 9),      # overlap ~0.37: FGR and image agree
    ([0.0, 0.0, 0.0, 0.0, 0.0, -30.0], 8),      # overlap ~0.28: below the old floor of 0.3
])
def test_a_partial_view_that_two_methods_agree_on_is_accepted(site2p_views, parking, seed):
    reference, parked = site2p_views
    frame, T_gt = parked(parking, seed)
    result = register(frame, reference, init_T_target_source=np.eye(4))
    assert result.converged, result.failure
    assert len(result.corroborated_by) >= 2
    assert E_t(T_gt, result.T_target_source) < 0.006
