"""IPE math: base-offset recovery, the iterative loop, eq. 19-20 component form, alpha, search views,
plausibility."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mmpa_bt.geometry import (
    E_R,
    E_t,
    T_from_xyzrpy,
    inv_T,
    make_T,
    rotation_angle_deg,
    transform_points,
    translation_norm,
)
from mmpa_bt.ipe import (
    Alpha,
    camera_offset_from_registration,
    camera_offset_within,
    implausible_base_offset,
    next_sampling_T_base_camera,
    next_sampling_T_base_tcp,
    search_view_dT_B,
    search_yaw_views,
    update_base_offset,
    update_base_offset_components,
)
from mmpa_bt.task.nodes import BaseOffsetLimits, IPEParams

# A workbench layout like the demo world's: camera at base (0.25, 0, 0.40), looking forward 30 deg down,
# optical x = -y_base. Hand-eye: translation (0, 0.07, 0.03).
_Z = np.array([np.cos(np.radians(30)), 0.0, -np.sin(np.radians(30))])
_X = np.array([0.0, -1.0, 0.0])
T_BASE_CAMERA_0 = make_T(np.column_stack([_X, np.cross(_Z, _X), _Z]), [0.25, 0.0, 0.40])
T_TCP_CAMERA = make_T(np.eye(3), [0.0, 0.07, 0.03])


def _scene_points_base0(n: int = 200, seed: int = 0) -> np.ndarray:
    """World points (in the taught base frame B_0) around the table ahead of the camera."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0.4, 1.2, n), rng.uniform(-0.6, 0.6, n), rng.uniform(-0.1, 0.9, n)])


def _kabsch_T_target_source(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Ideal registration from correspondences: ``target ~= T @ source`` (least squares)."""
    mu_s, mu_t = source.mean(0), target.mean(0)
    H = (source - mu_s).T @ (target - mu_t)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return make_T(R, mu_t - R @ mu_s)


def _capture_and_register(T_base_camera_k: np.ndarray, dT_B_true: np.ndarray) -> np.ndarray:
    """What a perfect registration returns when the camera sits at ``T_base_camera_k`` in the
    current base frame and the base moved by ``dT_B_true`` since teaching."""
    p_base0 = _scene_points_base0()
    p_cam0 = transform_points(inv_T(T_BASE_CAMERA_0), p_base0)  # taught reference cloud
    p_basek = transform_points(dT_B_true, p_base0)
    p_camk = transform_points(inv_T(T_base_camera_k), p_basek)  # current capture
    return _kabsch_T_target_source(source=p_camk, target=p_cam0)


def _random_small_T(rng: np.random.Generator, trans_m: float, rot_deg: float) -> np.ndarray:
    axis = rng.normal(size=3)
    direction = rng.normal(size=3)
    R = Rotation.from_rotvec(np.radians(rot_deg) * axis / np.linalg.norm(axis)).as_matrix()
    return make_T(R, trans_m * direction / np.linalg.norm(direction))


DT_B_TRUE = T_from_xyzrpy([0.04, -0.03, 0.012, 1.5, -2.0, 4.0])  # parked off + tilted floor


def test_update_base_offset_recovers_true_offset_exactly() -> None:
    # first iteration: the camera is sent to the taught pose in the current base frame
    T_base_camera_k = T_BASE_CAMERA_0.copy()
    dT_C = camera_offset_from_registration(_capture_and_register(T_base_camera_k, DT_B_TRUE))
    dT_B = update_base_offset(T_base_camera_k, dT_C, T_BASE_CAMERA_0)
    assert np.allclose(dT_B, DT_B_TRUE, atol=1e-9)
    # from any other camera pose too
    T_base_camera_k = T_BASE_CAMERA_0 @ T_from_xyzrpy([0.02, 0.05, -0.03, 3.0, -5.0, 7.0])
    dT_C = camera_offset_from_registration(_capture_and_register(T_base_camera_k, DT_B_TRUE))
    assert np.allclose(update_base_offset(T_base_camera_k, dT_C, T_BASE_CAMERA_0), DT_B_TRUE, atol=1e-9)


def test_camera_offset_maps_taught_camera_points_to_current_camera_points() -> None:
    T_base_camera_k = T_BASE_CAMERA_0.copy()
    dT_C = camera_offset_from_registration(_capture_and_register(T_base_camera_k, DT_B_TRUE))
    p_base0 = _scene_points_base0()
    p_cam0 = transform_points(inv_T(T_BASE_CAMERA_0), p_base0)
    p_camk = transform_points(inv_T(T_base_camera_k), transform_points(DT_B_TRUE, p_base0))
    assert np.allclose(transform_points(dT_C, p_cam0), p_camk, atol=1e-9)


def test_noise_free_loop_reaches_identity_camera_offset_on_second_iteration() -> None:
    alpha = Alpha()
    dT_B = np.eye(4)  # no estimate before the first capture
    offsets = []
    for _ in range(3):
        T_base_camera_k = next_sampling_T_base_camera(dT_B, T_BASE_CAMERA_0)
        dT_C = camera_offset_from_registration(_capture_and_register(T_base_camera_k, DT_B_TRUE))
        offsets.append(dT_C)
        dT_B = update_base_offset(T_base_camera_k, dT_C, T_BASE_CAMERA_0)
    assert not camera_offset_within(offsets[0], alpha)
    assert translation_norm(offsets[0]) > 0.02
    assert np.allclose(offsets[1], np.eye(4), atol=1e-9)
    assert np.allclose(offsets[2], np.eye(4), atol=1e-9)
    assert camera_offset_within(offsets[1], alpha)
    assert np.allclose(dT_B, DT_B_TRUE, atol=1e-9)
    # the camera ends where it was at teaching, in the world
    T_world_camera_now = inv_T(DT_B_TRUE) @ next_sampling_T_base_camera(dT_B, T_BASE_CAMERA_0)
    assert np.allclose(T_world_camera_now, T_BASE_CAMERA_0, atol=1e-9)


def test_noisy_loop_converges_within_alpha() -> None:
    """Registration error grows with the view difference (the paper's premise): 25 % of the
    true camera offset plus a floor of 0.2 mm / 0.05 deg. IPE must converge within beta."""
    rng = np.random.default_rng(3)
    alpha = Alpha(translation_m=0.002, rotation_deg=0.5)
    beta = 6
    for trial in range(20):
        dT_B_true = T_from_xyzrpy(np.concatenate([rng.uniform(-0.08, 0.08, 3) * [1, 1, 0.2],
                                                  rng.uniform(-3, 3, 2), rng.uniform(-8, 8, 1)]))
        dT_B = np.eye(4)
        converged_at = None
        for k in range(1, beta + 1):
            T_base_camera_k = next_sampling_T_base_camera(dT_B, T_BASE_CAMERA_0)
            dT_C_true = camera_offset_from_registration(_capture_and_register(T_base_camera_k, dT_B_true))
            error = _random_small_T(rng, 2e-4 + 0.25 * translation_norm(dT_C_true),
                                    0.05 + 0.25 * rotation_angle_deg(dT_C_true))
            dT_C = error @ dT_C_true
            dT_B = update_base_offset(T_base_camera_k, dT_C, T_BASE_CAMERA_0)
            if camera_offset_within(dT_C, alpha):
                converged_at = k
                break
        assert converged_at is not None and converged_at >= 2, f"trial {trial}: not converged"
        assert E_t(dT_B_true, dT_B) < alpha.translation_m
        assert np.degrees(E_R(dT_B_true, dT_B)) < 2 * alpha.rotation_deg


def test_component_form_equals_matrix_form() -> None:
    rng = np.random.default_rng(11)
    for _ in range(50):
        T_k = T_from_xyzrpy(np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-180, 180, 3)]))
        T_0 = T_from_xyzrpy(np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-180, 180, 3)]))
        dT_C = _random_small_T(rng, 0.05, 10.0)
        dR_B, dt_B = update_base_offset_components(T_k[:3, :3], T_k[:3, 3], dT_C[:3, :3], dT_C[:3, 3],
                                                   T_0[:3, :3], T_0[:3, 3])
        dT_B = update_base_offset(T_k, dT_C, T_0)
        assert np.allclose(dR_B, dT_B[:3, :3], atol=1e-12)
        assert np.allclose(dt_B, dT_B[:3, 3], atol=1e-12)


def test_next_sampling_tcp_puts_camera_at_sampling_pose() -> None:
    T_base_tcp = next_sampling_T_base_tcp(DT_B_TRUE, T_BASE_CAMERA_0, T_TCP_CAMERA)
    assert np.allclose(T_base_tcp @ T_TCP_CAMERA, DT_B_TRUE @ T_BASE_CAMERA_0, atol=1e-12)
    assert np.allclose(next_sampling_T_base_tcp(np.eye(4), T_BASE_CAMERA_0, T_TCP_CAMERA),
                       T_BASE_CAMERA_0 @ inv_T(T_TCP_CAMERA), atol=1e-12)


def test_alpha_boundaries() -> None:
    alpha = Alpha(translation_m=0.002, rotation_deg=0.5)
    assert camera_offset_within(np.eye(4), alpha)
    assert camera_offset_within(make_T(np.eye(3), [0.002, 0.0, 0.0]), alpha)  # inclusive
    assert not camera_offset_within(make_T(np.eye(3), [0.0021, 0.0, 0.0]), alpha)
    assert not camera_offset_within(make_T(np.eye(3), [0.0012, 0.0012, 0.0012]), alpha)  # norm 2.08 mm
    R_at = Rotation.from_euler("z", 0.5 - 1e-9, degrees=True).as_matrix()
    R_over = Rotation.from_euler("y", 0.51, degrees=True).as_matrix()
    assert camera_offset_within(make_T(R_at), alpha)
    assert not camera_offset_within(make_T(R_over), alpha)
    # both must hold
    assert not camera_offset_within(make_T(R_over, [0.0005, 0, 0]), alpha)
    assert not camera_offset_within(make_T(R_at, [0, 0, 0.003]), alpha)
    assert camera_offset_within(make_T(Rotation.from_euler("x", 0.3, degrees=True).as_matrix(),
                                       [0.001, -0.001, 0.0]), alpha)


def test_alpha_defaults_and_validation() -> None:
    assert Alpha() == Alpha(translation_m=0.002, rotation_deg=0.5)
    for bad in (0.0, -1.0, float("nan"), float("inf"), "1", True):
        with pytest.raises(ValueError, match="translation_m"):
            Alpha(translation_m=bad)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="rotation_deg"):
            Alpha(rotation_deg=bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="Alpha"):
        camera_offset_within(np.eye(4), (0.002, 0.5))  # type: ignore[arg-type]


def test_alpha_is_the_ipe_node_parameter() -> None:
    # one type: the task tree's ipe node holds an Alpha, with the same defaults
    params = IPEParams.model_validate({"alpha": {"translation_m": 0.001}})
    assert type(params.alpha) is Alpha and params.alpha == Alpha(translation_m=0.001, rotation_deg=0.5)
    assert IPEParams().alpha == Alpha()
    assert isinstance(Alpha(translation_m=1).translation_m, float)
    with pytest.raises(ValueError, match="rotation_rad"):
        Alpha.model_validate({"rotation_rad": 0.01})     # unknown keys are refused
    with pytest.raises(ValueError):
        Alpha().translation_m = 0.1                     # frozen  # type: ignore[misc]


def test_search_yaw_views() -> None:
    assert search_yaw_views([25.0, -25.0]) == [0.0, 25.0, -25.0]
    assert search_yaw_views([]) == [0.0]
    views = search_yaw_views((10, -5.5))
    assert views == [0.0, 10.0, -5.5] and all(type(v) is float for v in views)


def test_search_view_dT_B_turns_the_base_about_z() -> None:
    assert np.allclose(search_view_dT_B(0.0), np.eye(4), atol=1e-15)
    dT_B = search_view_dT_B(25.0)
    assert np.allclose(dT_B[:3, 3], 0.0) and np.allclose(dT_B[2, :3], [0.0, 0.0, 1.0])
    assert np.isclose(rotation_angle_deg(dT_B), 25.0)
    assert np.allclose(dT_B[:3, :3] @ [1.0, 0.0, 0.0], [np.cos(np.radians(25)), np.sin(np.radians(25)), 0.0])
    # bit for bit what the IPE behaviour used to compute inline
    assert np.array_equal(search_view_dT_B(-25.0),
                          make_T(Rotation.from_euler("z", -25.0, degrees=True).as_matrix()))
    # the camera goal of a search view is the taught camera pose turned about the base z axis
    T_cam = next_sampling_T_base_camera(search_view_dT_B(90.0), T_BASE_CAMERA_0)
    assert np.allclose(T_cam[:3, 3], [0.0, 0.25, 0.40], atol=1e-12)


def test_implausible_base_offset() -> None:
    limits = BaseOffsetLimits()                          # 1 m, 15 deg
    assert implausible_base_offset(np.eye(4), limits) is None
    assert implausible_base_offset(DT_B_TRUE, limits) is None
    assert implausible_base_offset(make_T(np.eye(3), [1.0, 0.0, 0.0]), limits) is None   # bound inclusive
    far = implausible_base_offset(make_T(np.eye(3), [0.9, 0.5, 0.0]), limits)
    assert far == ("implausible estimate: the base would be 1.030 m from where it was taught "
                   "(max_base_offset.translation_m 1)")
    tilted = T_from_xyzrpy([0.0, 0.0, 0.0, 16.0, 0.0, 0.0])
    assert implausible_base_offset(tilted, limits) == (
        "implausible estimate: the base would be tilted by 16.0 deg against the taught base "
        "(max_base_offset.tilt_deg 15)")
    # a turn about z is no tilt, however large
    assert implausible_base_offset(search_view_dT_B(90.0), limits) is None
    assert implausible_base_offset(tilted, BaseOffsetLimits(tilt_deg=20.0)) is None
    # translation is checked first
    both = T_from_xyzrpy([2.0, 0.0, 0.0, 30.0, 0.0, 0.0])
    assert "translation_m 0.5" in implausible_base_offset(both, BaseOffsetLimits(translation_m=0.5))
    with pytest.raises(ValueError, match="4x4"):
        implausible_base_offset(np.eye(3), limits)


def test_malformed_transforms_raise() -> None:
    nan = np.eye(4)
    nan[1, 3] = np.nan
    with pytest.raises(ValueError, match="T_target_source"):
        camera_offset_from_registration(nan)
    with pytest.raises(ValueError, match="4x4"):
        update_base_offset(np.eye(3), np.eye(4), np.eye(4))
    scaled = np.eye(4)
    scaled[:3, :3] *= 1.1
    with pytest.raises(ValueError, match="dT_C"):
        update_base_offset(np.eye(4), scaled, np.eye(4))
    with pytest.raises(ValueError, match="T_tcp_camera"):
        next_sampling_T_base_tcp(np.eye(4), np.eye(4), nan)
    with pytest.raises(ValueError, match="dT_C"):
        camera_offset_within(nan, Alpha())
    with pytest.raises(ValueError, match="dt_C"):
        update_base_offset_components(np.eye(3), np.zeros(3), np.eye(3), [np.nan, 0, 0], np.eye(3), np.zeros(3))
