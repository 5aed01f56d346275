"""The image stage for coloured-cloud inputs (mmpa_bt.registration.cloud_image and its wiring).

A coloured cloud is rendered into a virtual pinhole RGB-D image at its origin; the reference's
features keep that camera, and a source cloud is rendered with it, so that a cloud and a frame
of one capture go through the same stages.

Data: synthetic RGB-D frames built analytically here (a textured tilted plane with a box face in
front, depth holes), and real Asus Xtion frames of TUM RGB-D fr3/teddy (CC BY 4.0, Sturm et al.
2012) in ../shared/data/tum_fr3_teddy with motion-capture ground truth.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

o3d = pytest.importorskip("open3d")
cv2 = pytest.importorskip("cv2")

from mmpa_bt.geometry import E_R, E_t  # noqa: E402
from mmpa_bt.registration import PreparedReference, RegistrationConfig, prepare_reference, register  # noqa: E402
from mmpa_bt.registration.cloud_image import MIN_RENDER_POINTS, render_cloud, virtual_intrinsics  # noqa: E402
from mmpa_bt.registration.global_stage import GlobalMethods  # noqa: E402
from mmpa_bt.registration.prepare import PREPARE_VERSION  # noqa: E402
from mmpa_bt.registration.source import preprocess_source  # noqa: E402
from mmpa_bt.rgbd import Intrinsics, RGBDFrame, frame_points, frame_to_cloud  # noqa: E402
from tests.paths import SHARED_DATA  # noqa: E402

K = Intrinsics(fx=615.0, fy=615.0, cx=319.5, cy=239.5, width=640, height=480)
CFG = RegistrationConfig()
TEDDY = SHARED_DATA / "tum_fr3_teddy"


def _texture(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """uint8 RGB of a printed-like pattern at pixel coordinates (checker x sinusoids)."""
    checker = ((u // 23 + v // 17) % 2).astype(float)
    r = 0.5 + 0.3 * np.sin(u / 9.0) * np.cos(v / 13.0) + 0.2 * checker
    g = 0.4 + 0.4 * np.cos(u / 21.0 + v / 7.0)
    b = 0.3 + 0.5 * checker
    return (np.clip(np.stack([r, g, b], axis=-1), 0, 1) * 255).astype(np.uint8)


def _frame(base_m: float = 0.6, box: bool = True) -> RGBDFrame:
    """A tilted textured plane at about ``base_m`` (m), a box face 0.15 m in front of it in the
    middle, a band of missing depth readings at the left (0 = no reading)."""
    v, u = np.mgrid[0:K.height, 0:K.width].astype(float)
    depth = base_m + 0.15 * (v - K.cy) / K.height
    if box:
        depth[180:300, 260:400] = base_m - 0.15
    depth[:, 10:25] = 0.0
    return RGBDFrame(color=_texture(u, v), depth=depth.astype(np.float32), intrinsics=K)


def _interior(valid: np.ndarray, px: int = 9) -> np.ndarray:
    """Pixels ``px // 2`` or more away from any invalid pixel."""
    return cv2.erode(valid.astype(np.uint8), np.ones((px, px), np.uint8)).astype(bool)


# ----------------------------------------------------------------------------- rendering


def test_a_frame_cloud_re_renders_to_its_frame():
    """Full-resolution cloud of a frame, rendered with the frame's intrinsics: the same image
    (the filled band of missing depth aside) and the same depth."""
    frame = _frame()
    pts, cols = frame_points(frame)
    view = render_cloud(pts, cols, K)
    assert view is not None and view.meta["rendered"] and view.intrinsics == K
    view.validate()
    valid = frame.depth > 0
    np.testing.assert_array_equal(view.color[valid], frame.color[valid])
    np.testing.assert_allclose(view.depth[valid], frame.depth[valid], rtol=0, atol=1e-6)
    assert np.mean(view.depth[~valid] > 0) < 0.15      # a hole wider than 4 px stays mostly empty


def test_virtual_intrinsics_follow_the_angular_extent():
    """From the cloud alone: square pixels, the 1-99 % extent fills the image (f about 2 % over
    the capture's), and the re-render matches the frame where both see the scene."""
    frame = _frame()
    pts, cols = frame_points(frame)
    Kv = virtual_intrinsics(pts)
    assert Kv.fx == Kv.fy and (Kv.width, Kv.height) == (640, 480)
    assert abs(Kv.fx / K.fx - 1.0) < 0.05
    assert abs(Kv.cx - K.cx) < 0.05 * K.width and abs(Kv.cy - K.cy) < 0.05 * K.height
    view = render_cloud(pts, cols)
    assert view.intrinsics == Kv
    inside = _interior(view.depth > 0)
    assert inside.mean() > 0.8


def test_a_voxel_downsampled_cloud_renders_without_holes():
    """A 3 mm voxel cloud at about 0.5 m (the taught reference is stored like that): hole-free
    inside the seen surfaces, colours and depth close to the capture's."""
    frame = _frame(base_m=0.5)
    cloud = frame_to_cloud(frame).voxel_down_sample(0.003)
    pts, cols = np.asarray(cloud.points), np.asarray(cloud.colors)
    assert len(pts) < 0.3 * frame.valid_count()           # about 3 px apart
    for Kr in (K, None):
        view = render_cloud(pts, cols, Kr)
        truth = frame if Kr is not None else None
        inside = _interior(view.depth > 0, px=15) if truth is None else _interior(frame.depth > 0, px=9)
        holes = np.mean(view.depth[inside] == 0)
        assert holes < 1e-3, (Kr, holes)                  # measured 0
        if truth is not None:
            err = np.abs(view.depth[inside] - frame.depth[inside])
            assert np.median(err) < 0.002
            diff = np.abs(view.color[inside].astype(int) - frame.color[inside].astype(int))
            assert diff.mean() < 25                         # voxel-averaged texture, not exact


def test_nearest_point_wins_whatever_the_order():
    """Z-buffer: a red square at 0.5 m in front of a blue wall at 1.0 m, points in either order."""
    g = np.linspace(-0.05, 0.05, 120)
    near = np.stack([*np.meshgrid(g, g), np.full((120, 120), 0.5)], axis=-1).reshape(-1, 3)
    g2 = np.linspace(-0.4, 0.4, 500)
    far = np.stack([*np.meshgrid(g2, g2), np.full((500, 500), 1.0)], axis=-1).reshape(-1, 3)
    red, blue = np.tile([1.0, 0.0, 0.0], (len(near), 1)), np.tile([0.0, 0.0, 1.0], (len(far), 1))
    for pts, cols in ((np.vstack([near, far]), np.vstack([red, blue])), (np.vstack([far, near]), np.vstack([blue, red]))):
        view = render_cloud(pts, cols, K)
        centre = (slice(230, 250), slice(310, 330))       # inside the square's image
        assert np.all(view.color[centre] == [255, 0, 0])
        np.testing.assert_allclose(view.depth[centre], 0.5, atol=1e-6)
        assert np.all(view.color[100:120, 100:120] == [0, 0, 255])    # the wall beside it


def test_points_behind_the_camera_are_ignored():
    frame = _frame()
    pts, cols = frame_points(frame)
    behind = pts[::7] * np.array([1.0, 1.0, -1.0])           # mirrored: would project into the image
    with_behind = render_cloud(np.vstack([pts, behind, [[0, 0, 0]]]), np.vstack([cols, cols[::7], [[1, 1, 1]]]), K)
    alone = render_cloud(pts, cols, K)
    np.testing.assert_array_equal(with_behind.color, alone.color)
    np.testing.assert_array_equal(with_behind.depth, alone.depth)
    assert render_cloud(behind, cols[::7], K) is None


def test_no_image_without_colours_or_points():
    frame = _frame()
    pts, cols = frame_points(frame)
    assert render_cloud(pts, None) is None
    assert render_cloud(pts[:MIN_RENDER_POINTS - 1], cols[:MIN_RENDER_POINTS - 1]) is None
    assert render_cloud(pts[:, :3] + np.array([10.0, 0, 0]), cols, K) is None      # all outside the image
    assert virtual_intrinsics(np.zeros((0, 3))) is None


def test_rendering_300k_points_is_fast():
    """Vectorised, not a per-point loop (a Python loop over 300k points takes seconds): measured
    0.04 s of CPU on a quiet core and 0.14 s while the machine was loaded, so the bound is 0.5 s."""
    rng = np.random.default_rng(0)
    pts, cols = frame_points(_frame())
    pick = rng.choice(len(pts), 300_000, replace=False)
    pts, cols = pts[pick] + rng.normal(0, 5e-4, (300_000, 3)), cols[pick]
    best = np.inf
    for _ in range(3):
        t0 = time.process_time()
        assert render_cloud(pts, cols) is not None
        best = min(best, time.process_time() - t0)
    assert best < 0.5, best


# ----------------------------------------------------------------------------- wiring


@pytest.fixture(scope="module")
def frame_ref() -> PreparedReference:
    """The synthetic frame prepared as a reference (its own image, its intrinsics K)."""
    return prepare_reference(_frame(), CFG)


def test_a_coloured_cloud_reference_gets_rendered_image_features(frame_ref):
    frame = _frame()
    prep = prepare_reference(frame_to_cloud(frame).voxel_down_sample(0.003), CFG)
    assert prep.image is not None and len(prep.image) > 100 and prep.image.rendered
    assert prep.image.intrinsics is not None and prep.image.intrinsics.fx == prep.image.intrinsics.fy
    back = PreparedReference.from_arrays(prep.to_arrays())
    assert back.image.intrinsics == prep.image.intrinsics and back.image.rendered
    np.testing.assert_array_equal(back.image.descriptors, prep.image.descriptors)
    assert not frame_ref.image.rendered and frame_ref.image.intrinsics == K
    assert PreparedReference.from_arrays(frame_ref.to_arrays()).image.intrinsics == K
    small = frame_to_cloud(frame).voxel_down_sample(0.01)
    assert prepare_reference(o3d.geometry.PointCloud(small.points), CFG).image is None      # colourless
    assert prepare_reference(small, RegistrationConfig(image_features=False)).image is None


def test_prepared_references_of_an_older_version_are_refused(frame_ref):
    assert PREPARE_VERSION == 4                  # 4: colour aligned to depth (registration.color_alignment)
    arrays = frame_ref.to_arrays()
    meta = bytes(arrays["meta"]).decode().replace('"version": 4', '"version": 3')
    arrays["meta"] = np.frombuffer(meta.encode(), dtype=np.uint8)
    with pytest.raises(ValueError, match="version 3"):
        PreparedReference.from_arrays(arrays)


def test_a_coloured_source_cloud_is_rendered_once_with_the_reference_camera(frame_ref):
    source = frame_to_cloud(_frame())
    methods = GlobalMethods(source, preprocess_source(source, frame_ref, CFG), frame_ref, CFG, planar=True)
    assert methods.image_ok and not methods.notes
    view = methods.source_view()
    assert view.intrinsics == frame_ref.image.intrinsics == K
    assert methods.source_view() is view                       # rendered once
    colourless = o3d.geometry.PointCloud(source.points)
    methods = GlobalMethods(colourless, preprocess_source(colourless, frame_ref, CFG), frame_ref, CFG, planar=True)
    assert not methods.image_ok and "image: unavailable" in methods.notes[0]


# ----------------------------------------------------------------------------- real pairs


@pytest.fixture(scope="module")
def teddy():
    if not (TEDDY / "associations.txt").is_file():
        pytest.skip("TUM fr3/teddy not in ../shared/data")
    from mmpa_bt.bench.real_data import choose_pairs, load_sequence

    frames = load_sequence("fr3_teddy", data_dir=SHARED_DATA)
    return frames, choose_pairs("fr3_teddy", frames, 2)


@pytest.mark.parametrize("name", ["fr3_teddy:5-9", "fr3_teddy:24-25"])
def test_cloud_and_frame_inputs_of_a_real_pair_agree(teddy, name):
    """A flat (teddy) target: clouds go through the image stage like frames do, so both inputs get
    the same verdict and close poses (not "flat target and image stage unavailable")."""
    frames, pairs = teddy
    pair = next(p for p in pairs if p.name == name)
    tf, sf = frames[pair.target].frame, frames[pair.source].frame
    to_cloud = lambda f: frame_to_cloud(f, max_depth_m=CFG.max_depth_m)  # noqa: E731
    by_frame = register(sf, prepare_reference(tf, CFG, frame=tf), config=CFG)
    ref_cloud = prepare_reference(to_cloud(tf), CFG)
    assert ref_cloud.planarity < CFG.planar_eigenvalue and ref_cloud.image.rendered
    by_cloud = register(to_cloud(sf), ref_cloud, config=CFG)
    assert by_cloud.converged == by_frame.converged, (by_frame.failure, by_cloud.failure)
    assert by_cloud.global_method == by_frame.global_method == "image"
    assert "image stage unavailable" not in (by_cloud.failure or "")
    T_f, T_c = by_frame.T_target_source, by_cloud.T_target_source
    assert E_t(T_f, T_c) < 0.03 and E_R(T_f, T_c) < 0.03, (E_t(T_f, T_c), E_R(T_f, T_c))
    assert E_t(pair.T_target_source, T_c) < 0.04


# ----------------------------------------------------------------------------- scene A.3 as clouds


def test_a_printed_plane_given_as_clouds_registers_from_its_rendered_image():
    """The paper's scene A.3 (a flat printed board) given as clouds, the reference stored as a
    3 mm voxel cloud like a bundle's: the rendered images register it as its frames do."""
    from tests.unit.core.test_registration_degenerate import board_pair, cloud_of

    source, target, T_gt = board_pair("printed", np.random.default_rng(8))
    by_frame = register(source, prepare_reference(target, CFG), init_T_target_source=np.eye(4), config=CFG)
    ref = prepare_reference(cloud_of(target, True).voxel_down_sample(0.003), CFG)
    by_cloud = register(cloud_of(source, True), ref, init_T_target_source=np.eye(4), config=CFG)
    assert by_frame.converged and by_cloud.converged, (by_frame.failure, by_cloud.failure)
    assert by_cloud.global_method == by_frame.global_method == "image" and not by_cloud.degenerate
    assert E_t(T_gt, by_cloud.T_target_source) < 0.01 and E_R(T_gt, by_cloud.T_target_source) < 0.02


def test_a_uniform_plane_given_as_clouds_stays_degenerate():
    """No texture, no image features: a flat one-colour board given as clouds is still flagged."""
    from tests.unit.core.test_registration_degenerate import board_pair, cloud_of

    source, target, _ = board_pair("uniform", np.random.default_rng(9))
    result = register(cloud_of(source, True), cloud_of(target, True), init_T_target_source=np.eye(4), config=CFG)
    assert result.degenerate and not result.converged, result.failure
    assert "image stage unavailable" not in result.failure
