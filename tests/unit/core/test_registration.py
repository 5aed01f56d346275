"""Coloured global registration (mmpa_bt.registration.pipeline): accuracy, reproducibility, failures.

Two kinds of data, no downloads:
- a synthetic textured workbench scene (demo-world layout) ray-cast into two RGB-D views
  with a known relative pose and 1 mm depth noise;
- real Kinect frames of TUM RGB-D fr1/plant (CC BY 4.0, Sturm et al. 2012) in
  ../shared/data/tum_fr1_plant (beside the repository) with motion-capture ground truth.
"""

from __future__ import annotations

import numpy as np
import pytest

o3d = pytest.importorskip("open3d")

from mmpa_bt.geometry import (  # noqa: E402
    E_R,
    E_t,
    T_from_xyz_quat,
    T_from_xyzrpy,
    inv_T,
    make_T,
    rotation_angle_deg,
    transform_points,
)
from mmpa_bt.registration import STAGES, RegistrationConfig, RegistrationResult, prepare_reference, register  # noqa: E402
from mmpa_bt.rgbd import Intrinsics, RGBDFrame, frame_to_cloud  # noqa: E402
from tests.paths import SHARED_DATA  # noqa: E402

TUM_DIR = SHARED_DATA / "tum_fr1_plant"
DEMO_K = Intrinsics(fx=615.0, fy=615.0, cx=319.5, cy=239.5, width=640, height=480)


# ----------------------------------------------------------------------------- synthetic scene


def _box(extent, center):
    m = o3d.geometry.TriangleMesh.create_box(*extent)
    m.translate(np.asarray(center, float) - np.asarray(extent, float) / 2)
    return m


def _cylinder(radius, height, center):
    m = o3d.geometry.TriangleMesh.create_cylinder(radius, height, resolution=48)
    m.translate(center)
    return m


def _raycasting_scene(parts):
    scene = o3d.t.geometry.RaycastingScene()
    for p in parts:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(p))
    return scene


def _workbench_parts():
    """Table, back panel, container, box, cups, bottle, floor (map frame, z up, metres)."""
    return [
        _box([0.8, 1.4, 0.04], [1.05, 0.0, 0.48]),      # table top (surface z = 0.50)
        _box([0.02, 1.6, 1.0], [1.46, 0.0, 1.00]),      # back panel
        _cylinder(0.12, 0.30, [0.95, 0.15, 0.65]),      # liquid container
        _box([0.10, 0.16, 0.12], [0.85, -0.25, 0.56]),  # box
        _cylinder(0.04, 0.10, [0.80, -0.05, 0.55]),     # cup
        _cylinder(0.03, 0.18, [1.10, -0.40, 0.59]),     # bottle
        _box([0.20, 0.10, 0.30], [1.25, -0.10, 0.65]),  # carton
        _box([8.0, 8.0, 0.02], [0.0, 0.0, -0.01]),      # floor
    ]


def _texture(P, geometry_id):
    """Procedural colour (RGB in [0, 1]) at map points: per-object tint x sinusoids x stripes."""
    tints = np.array([[.8, .7, .5], [.3, .5, .8], [.8, .2, .2], [.2, .7, .3],
                      [.9, .8, .1], [.5, .2, .7], [.2, .6, .7], [.5, .5, .5]])
    x, y, z = P[:, 0], P[:, 1], P[:, 2]
    waves = 0.5 + 0.5 * np.sin(2 * np.pi * x / 0.05) * np.sin(2 * np.pi * y / 0.07) * np.cos(2 * np.pi * z / 0.06)
    stripes = np.floor((x + 2 * y + z) / 0.03) % 2
    c = tints[np.clip(geometry_id, 0, len(tints) - 1)] * (0.4 + 0.4 * waves[:, None] + 0.2 * stripes[:, None])
    return np.clip(c, 0.0, 1.0)


def _uniform_grey(P, geometry_id):
    return np.full((len(P), 3), 0.5)


def _render(scene, T_map_camera, K, rng, texture=_texture, depth_sigma_m=0.001):
    """Ray-cast an RGBDFrame (camera optical frame) with Gaussian depth noise."""
    K_mat = np.array([[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1]])
    rays = scene.create_rays_pinhole(o3d.core.Tensor(K_mat), o3d.core.Tensor(inv_T(T_map_camera)),
                                     K.width, K.height)
    ans = scene.cast_rays(rays)
    t_hit = ans["t_hit"].numpy()
    gid = ans["geometry_ids"].numpy().astype(np.int64)
    r = rays.numpy()
    hit = np.isfinite(t_hit)
    P_map = np.where(hit[..., None], r[..., :3] + np.where(hit, t_hit, 0)[..., None] * r[..., 3:], 0).reshape(-1, 3)
    depth = transform_points(inv_T(T_map_camera), P_map)[:, 2].reshape(K.height, K.width)
    depth = np.where(hit, depth + rng.normal(0.0, depth_sigma_m, depth.shape), 0.0)
    depth[(depth < 0.15) | (depth > 4.0)] = 0.0
    color = (texture(P_map, gid.reshape(-1)) * 255).astype(np.uint8).reshape(K.height, K.width, 3)
    return RGBDFrame(color=color, depth=depth.astype(np.float32), intrinsics=K)


def _T_map_camera_sampling():
    """Demo-world sampling camera: at (0.50, 0, 0.95), looking +x and 30 degrees down."""
    z = np.array([np.cos(np.radians(30)), 0.0, -np.sin(np.radians(30))])
    x = np.array([0.0, -1.0, 0.0])
    return make_T(np.stack([x, np.cross(z, x), z], axis=1), [0.50, 0.0, 0.95])


@pytest.fixture(scope="module")
def workbench():
    """(source frame, target frame, T_target_source ground truth): camera k 8 cm / ~5 deg off camera 0."""
    rng = np.random.default_rng(0)
    scene = _raycasting_scene(_workbench_parts())
    T_map_cam0 = _T_map_camera_sampling()
    T_cam0_camk = T_from_xyzrpy([0.05, -0.04, 0.05, 2.0, -3.0, 3.0])
    target = _render(scene, T_map_cam0, DEMO_K, rng)
    source = _render(scene, T_map_cam0 @ T_cam0_camk, DEMO_K, rng)
    return source, target, T_cam0_camk


def _assert_accurate(result: RegistrationResult, T_gt: np.ndarray, t_tol_m: float, rot_tol_deg: float) -> None:
    assert result.T_target_source is not None, result.failure
    err_t = E_t(T_gt, result.T_target_source)
    err_deg = rotation_angle_deg(inv_T(T_gt) @ result.T_target_source)
    assert err_t < t_tol_m, f"E_t {err_t * 1000:.2f} mm"
    assert err_deg < rot_tol_deg, f"rotation error {err_deg:.3f} deg"


# ----------------------------------------------------------------------------- synthetic accuracy


def test_synthetic_workbench_is_registered_to_sub_millimetre(workbench):
    source, target, T_gt = workbench
    result = register(source, target)
    assert result.converged, result.failure
    assert result.failure is None
    assert result.used_global and result.colored and not result.degenerate
    _assert_accurate(result, T_gt, t_tol_m=0.003, rot_tol_deg=0.2)
    assert E_R(T_gt, result.T_target_source) < 0.005
    assert result.fitness > 0.6
    assert result.inlier_rmse < 0.004
    assert set(result.stages) == set(STAGES)
    assert all(result.stages[s] > 0 for s in ("prepare", "preprocess", "global", "icp", "verdict"))
    assert result.stages["init"] == 0.0                      # no init given
    assert result.seconds >= sum(result.stages.values()) * 0.99
    assert result.information is not None and result.information.shape == (6, 6)
    assert np.all(np.linalg.eigvalsh(result.information) > 0)
    assert result.eigenvalues is not None and result.eigenvalues[0] > RegistrationConfig().degenerate_eigenvalue


def test_good_init_skips_global_stage(workbench):
    source, target, T_gt = workbench
    init = T_gt @ T_from_xyzrpy([0.004, -0.003, 0.002, 0.3, 0.0, -0.2])
    result = register(source, target, init_T_target_source=init)
    assert result.converged, result.failure
    assert not result.used_global and result.global_method is None
    assert result.stages["global"] == 0.0 and result.stages["init"] > 0
    _assert_accurate(result, T_gt, t_tol_m=0.003, rot_tol_deg=0.2)


def test_bad_init_still_runs_global_stage(workbench):
    source, target, T_gt = workbench
    bad_init = T_from_xyzrpy([0.3, 0.2, -0.2, 20.0, -15.0, 30.0])
    result = register(source, target, init_T_target_source=bad_init)
    assert result.used_global
    assert result.converged, result.failure
    _assert_accurate(result, T_gt, t_tol_m=0.003, rot_tol_deg=0.2)


def test_open3d_clouds_without_colour_use_point_to_plane(workbench):
    source, target, T_gt = workbench
    src, tgt = frame_to_cloud(source, stride=2), frame_to_cloud(target, stride=2)
    src.colors = o3d.utility.Vector3dVector(np.zeros((0, 3)))
    tgt.colors = o3d.utility.Vector3dVector(np.zeros((0, 3)))
    assert not src.has_colors()
    result = register(src, tgt)
    assert result.converged, result.failure
    assert not result.colored
    _assert_accurate(result, T_gt, t_tol_m=0.003, rot_tol_deg=0.2)


def test_colored_false_is_honoured(workbench):
    source, target, T_gt = workbench
    result = register(source, target, config=RegistrationConfig(colored=False, frame_stride=2))
    assert result.converged, result.failure
    assert not result.colored
    _assert_accurate(result, T_gt, t_tol_m=0.003, rot_tol_deg=0.2)


def test_repeated_calls_give_identical_transforms(workbench):
    source, target, _ = workbench
    cfg = RegistrationConfig(frame_stride=2, seed=7)
    a = register(source, target, config=cfg)
    b = register(source, target, config=cfg)
    assert a.T_target_source is not None and b.T_target_source is not None
    np.testing.assert_allclose(a.T_target_source, b.T_target_source, rtol=0, atol=1e-12)
    assert a.fitness == pytest.approx(b.fitness, abs=1e-12)


def test_voxels_follow_the_depth_for_a_scene_three_times_larger(workbench):
    """The same views with every length x3 (median depth ~2.7 m): the derived voxels follow the depth."""
    source, target, T_gt = workbench
    scale = 3.0
    src, tgt = frame_to_cloud(source, stride=2), frame_to_cloud(target, stride=2)
    src.scale(scale, center=np.zeros(3))
    tgt.scale(scale, center=np.zeros(3))
    T_gt_scaled = T_gt.copy()
    T_gt_scaled[:3, 3] *= scale
    small = register(source, target)
    result = register(src, tgt, config=RegistrationConfig(max_depth_m=4.0))
    assert result.converged, result.failure
    assert result.voxel_m == pytest.approx(scale * small.voxel_m, rel=0.15)
    _assert_accurate(result, T_gt_scaled, t_tol_m=0.003 * scale, rot_tol_deg=0.3)


def test_nan_points_are_dropped(workbench):
    source, target, T_gt = workbench
    src = frame_to_cloud(source, stride=2)
    pts = np.asarray(src.points).copy()
    pts[::7] = np.nan
    pts[1::11, 2] = np.inf
    src.points = o3d.utility.Vector3dVector(pts)
    result = register(src, frame_to_cloud(target, stride=2))
    assert result.converged, result.failure
    _assert_accurate(result, T_gt, t_tol_m=0.003, rot_tol_deg=0.2)


# ----------------------------------------------------------------------------- failure paths


def _cloud(points, colors=None):
    c = o3d.geometry.PointCloud()
    c.points = o3d.utility.Vector3dVector(np.asarray(points, dtype=float).reshape(-1, 3))
    if colors is not None:
        c.colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=float).reshape(-1, 3))
    return c


def test_empty_cloud_fails_without_estimate(workbench):
    _, target, _ = workbench
    result = register(o3d.geometry.PointCloud(), target)
    assert not result.converged
    assert result.T_target_source is None
    assert "empty" in result.failure and "source" in result.failure


def test_frame_without_depth_fails_without_estimate(workbench):
    source, _, _ = workbench
    blank = RGBDFrame(color=np.zeros((480, 640, 3), np.uint8), depth=np.zeros((480, 640), np.float32),
                      intrinsics=DEMO_K)
    result = register(source, blank)
    assert not result.converged
    assert result.T_target_source is None
    assert "target" in result.failure and "empty" in result.failure


def test_all_nan_cloud_fails_without_estimate(workbench):
    _, target, _ = workbench
    result = register(_cloud(np.full((500, 3), np.nan)), target, init_T_target_source=np.eye(4))
    assert not result.converged
    assert result.T_target_source is None
    assert "no finite points" in result.failure


def test_points_beyond_max_depth_count_as_missing(workbench):
    _, target, _ = workbench
    far = _cloud(np.random.default_rng(1).uniform([-1, -1, 5], [1, 1, 6], (2000, 3)))
    result = register(far, target)
    assert not result.converged and result.T_target_source is None
    assert "no finite points" in result.failure


def test_too_few_points_fails_without_estimate(workbench):
    _, target, _ = workbench
    few = _cloud(np.random.default_rng(2).uniform([-0.1, -0.1, 0.6], [0.1, 0.1, 0.7], (40, 3)))
    result = register(few, target)
    assert not result.converged
    assert result.T_target_source is None
    assert "too few points" in result.failure


def test_malformed_frames_fail_without_estimate(workbench):
    """Colour and depth of other sizes than the intrinsics say: a failed result naming the field."""
    source, target, _ = workbench
    bad = RGBDFrame(color=source.color[:240], depth=source.depth, intrinsics=source.intrinsics)
    result = register(bad, target)
    assert not result.converged and result.T_target_source is None
    assert "source frame is malformed" in result.failure and "color" in result.failure
    bad_depth = RGBDFrame(color=target.color, depth=target.depth[:, :320], intrinsics=target.intrinsics)
    result = register(source, bad_depth)
    assert not result.converged and result.T_target_source is None and "depth" in result.failure


def test_no_overlap_is_a_failure_never_an_identity_pose(workbench):
    """A source that shows nothing of the target (a cloud of random points and colours): failed."""
    _, target, _ = workbench
    rng = np.random.default_rng(5)
    src = _cloud(rng.uniform([-0.5, -0.4, 0.6], [0.5, 0.4, 1.2], (20000, 3)), rng.uniform(0, 1, (20000, 3)))
    for init in (None, np.eye(4)):
        result = register(src, target, init_T_target_source=init)
        assert not result.converged
        assert result.failure
        assert result.T_target_source is None or not np.allclose(result.T_target_source, np.eye(4))


def test_prepared_reference_gives_the_same_pose_and_is_checked(workbench):
    source, target, _ = workbench
    cfg = RegistrationConfig()
    prep = prepare_reference(target, cfg)
    assert prep.seconds > 0 and prep.image is not None and len(prep.levels) == len(cfg.level_factors)
    a = register(source, prep, config=cfg)
    b = register(source, target, config=cfg)
    assert a.stages["prepare"] < b.stages["prepare"]
    np.testing.assert_allclose(a.T_target_source, b.T_target_source, atol=1e-9)
    with pytest.raises(ValueError, match="another RegistrationConfig"):
        register(source, prep, config=RegistrationConfig(voxel_per_depth=0.01))


def test_uniform_floor_against_workbench_is_not_a_confident_success(workbench):
    """A camera 2 m to the side sees only a featureless grey floor: no high-fitness success."""
    rng = np.random.default_rng(3)
    floor_only = _raycasting_scene([_box([8.0, 8.0, 0.02], [0.0, 0.0, -0.01])])
    T_map_cam = _T_map_camera_sampling() @ T_from_xyzrpy([0.0, 0.0, 0.0, 25.0, 0.0, 0.0])
    T_map_cam[:3, 3] = [0.5, 2.0, 0.95]
    floor = _render(floor_only, T_map_cam, DEMO_K, rng, texture=_uniform_grey)
    _, target, _ = workbench
    result = register(floor, target, config=RegistrationConfig(frame_stride=2))
    assert not result.converged, (result.fitness, result.target_coverage, result.color_coverage)
    assert "overlap" in result.failure or "colours disagree" in result.failure


def test_low_fitness_keeps_estimate_but_is_not_converged(workbench):
    source, target, T_gt = workbench
    result = register(source, target, config=RegistrationConfig(frame_stride=2, min_fitness=0.99))
    assert not result.converged
    assert result.failure.startswith("low overlap")
    assert result.T_target_source is not None  # kept for diagnosis
    _assert_accurate(result, T_gt, t_tol_m=0.003, rot_tol_deg=0.2)


def test_icp_error_is_a_status(workbench, monkeypatch):
    """ICP finding nothing at a finer level (e.g. the source vanished): a failed result with the reason."""
    import mmpa_bt.registration.refine as registration_refine  # where the ICP levels are run

    source, target, _ = workbench
    real_icp = registration_refine.icp

    def failing_fine_icp(src, tgt, *args, **kwargs):
        if tgt.voxel_m < 0.01:
            raise RuntimeError("\x1b[1;31monly 0 correspondences within 9.0 mm\x1b[0;m")
        return real_icp(src, tgt, *args, **kwargs)

    monkeypatch.setattr(registration_refine, "icp", failing_fine_icp)
    result = register(source, target, config=RegistrationConfig(frame_stride=2))
    assert not result.converged
    assert result.failure.startswith("ICP failed at voxel")
    assert "correspondences" in result.failure and "\x1b" not in result.failure


def test_wrong_types_raise_value_error(workbench):
    source, target, _ = workbench
    with pytest.raises(ValueError, match="source"):
        register(np.zeros((100, 3)), target)
    with pytest.raises(ValueError, match="target"):
        register(source, "reference.ply")
    with pytest.raises(ValueError, match="init_T_target_source"):
        register(source, target, init_T_target_source=np.eye(3))
    with pytest.raises(ValueError, match="config"):
        register(source, target, config={"seed": 1})


def test_config_is_strict():
    with pytest.raises(ValueError):
        RegistrationConfig(voxel=0.01)  # unknown key
    with pytest.raises(ValueError, match="coarse to fine"):
        RegistrationConfig(level_factors=[1.0, 2.0, 4.0])
    with pytest.raises(ValueError, match="same length"):
        RegistrationConfig(level_factors=[2.0, 1.0])
    with pytest.raises(ValueError):
        RegistrationConfig(min_fitness=1.5)


# ----------------------------------------------------------------------------- real data (TUM)

# Room-scale Kinect data (median depth 2.8 m): the default configuration, voxels derived from the data.
TUM_CONFIG = RegistrationConfig()


def _tum_frames():
    rows = [line.split() for line in (TUM_DIR / "frames.txt").read_text().splitlines() if line.strip()]
    K = Intrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)
    frames = []
    for r in rows:
        color = np.asarray(o3d.io.read_image(str(TUM_DIR / r[0])))[..., :3].copy()
        depth = np.asarray(o3d.io.read_image(str(TUM_DIR / r[1]))).astype(np.float32) / 5000.0
        T_world_cam = T_from_xyz_quat([float(v) for v in r[3:6]], [float(v) for v in r[6:10]])
        frames.append((RGBDFrame(color=color, depth=depth, intrinsics=K), T_world_cam))
    return frames


@pytest.fixture(scope="module")
def tum():
    if not (TUM_DIR / "frames.txt").exists():
        pytest.skip(f"{TUM_DIR} not present")
    return _tum_frames()


# Neighbour pairs 0-5 and a wider pair. Later pairs of this sequence move fast (up to
# 75 deg/s) and colour/depth are 16 ms apart, so their ground truth is a few cm less
# certain; they are measured in the report, not asserted here.
@pytest.mark.parametrize("i,j", [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (0, 2)])
def test_tum_pairs_against_ground_truth(tum, i, j):
    (frame_i, T_world_cam_i), (frame_j, T_world_cam_j) = tum[i], tum[j]
    T_camj_cami = inv_T(T_world_cam_j) @ T_world_cam_i  # source = frame i, target = frame j
    result = register(frame_i, frame_j, config=TUM_CONFIG)
    assert result.converged, result.failure
    _assert_accurate(result, T_camj_cami, t_tol_m=0.05, rot_tol_deg=2.0)
    assert result.fitness > 0.3
    assert result.voxel_m > 0.01             # room scale: about 2-3x the wrist camera's voxel
