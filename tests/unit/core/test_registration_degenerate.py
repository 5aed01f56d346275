"""Registration knows when it cannot see: degenerate planes are flagged, rich scenes are not,
and a flat plane with printed texture (the paper's scene A.3) registers from its image.

Scenes are built here (no downloads): a flat board ray-cast analytically, 1.6 m square, seen
from 0.6 m at 25 degrees off its normal (640 x 480, f = 615 px), depth noise as the
simulator's D435 model (RMS 0.0028 z^2); camera k is a random offset of up to 3 cm / 3 deg
from camera 0. Textures: one colour; one colour with one small red dot (1.2 cm radius); no
colour at all (colourless clouds); "printed" paper (lines of glyph strokes and a few discs).
"""

from __future__ import annotations

import numpy as np
import pytest

o3d = pytest.importorskip("open3d")

from mmpa_bt.geometry import E_R, E_t, T_from_xyzrpy, inv_T, make_T  # noqa: E402
from mmpa_bt.registration import RegistrationConfig, prepare_reference, register  # noqa: E402
from mmpa_bt.rgbd import Intrinsics, RGBDFrame  # noqa: E402

K = Intrinsics(fx=615.0, fy=615.0, cx=319.5, cy=239.5, width=640, height=480)
BOARD_M = 1.6
_TEX_PX = 2048


def _printed_texture(seed: int = 7) -> np.ndarray:
    """(N, N) grey texture in [0, 1]: paper with lines of dark glyph strokes and a few images."""
    rng = np.random.default_rng(seed)
    img = np.full((_TEX_PX, _TEX_PX), 0.92)
    px_per_m = _TEX_PX / BOARD_M
    line_h = int(0.018 * px_per_m)
    y = int(0.02 * px_per_m)
    while y < _TEX_PX - line_h:
        x = int(0.02 * px_per_m)
        while x < _TEX_PX - line_h:
            w = int(rng.integers(2, 6)) * line_h // 4          # one glyph
            for _ in range(int(rng.integers(1, 4))):            # strokes of the glyph
                if rng.random() < 0.5:
                    x0 = x + int(rng.integers(0, max(1, w - 2)))
                    img[y:y + line_h, x0:x0 + max(2, line_h // 6)] = 0.1
                else:
                    y0 = y + int(rng.integers(0, line_h - 2))
                    img[y0:y0 + max(2, line_h // 6), x:x + w] = 0.1
            x += w + line_h // 3
            if rng.random() < 0.15:
                x += line_h                                     # word gap
        y += int(line_h * 1.6)
    for _ in range(12):                                         # a few printed pictures
        cx, cy, r = rng.integers(0, _TEX_PX, 2).tolist() + [int(rng.integers(40, 160))]
        yy, xx = np.ogrid[:_TEX_PX, :_TEX_PX]
        img[(yy - cy) ** 2 + (xx - cx) ** 2 < r * r] = rng.uniform(0.2, 0.7)
    return img


_PRINTED: np.ndarray | None = None


def board_colors(uv_m: np.ndarray, kind: str) -> np.ndarray | None:
    """RGB in [0, 1] at board coordinates (m, origin at the board centre)."""
    global _PRINTED
    n = len(uv_m)
    if kind == "uncoloured":
        return None
    base = np.tile(np.array([0.55, 0.6, 0.7]), (n, 1))
    if kind == "uniform":
        return base
    if kind == "red_dot":
        dot = np.sum((uv_m - np.array([0.03, -0.02])) ** 2, axis=1) < 0.012 ** 2
        base[dot] = [0.9, 0.1, 0.1]
        return base
    if kind == "printed":
        if _PRINTED is None:
            _PRINTED = _printed_texture()
        ij = np.clip(((uv_m + BOARD_M / 2) / BOARD_M * _TEX_PX).astype(int), 0, _TEX_PX - 1)
        g = _PRINTED[ij[:, 1], ij[:, 0]]
        return np.stack([g, g * 0.97, g * 0.92], axis=1)
    raise ValueError(kind)


def board_camera(offset_xyzrpy=(0, 0, 0, 0, 0, 0)) -> np.ndarray:
    """T_board_camera: 0.6 m from the board, 25 degrees off its normal, then ``offset`` (camera frame)."""
    z = np.array([0.0, np.sin(np.radians(25)), -np.cos(np.radians(25))])   # looking down at the board
    x = np.array([1.0, 0.0, 0.0])
    y = np.cross(z, x)
    T = make_T(np.stack([x, y, z], axis=1), -0.6 * z)
    return T @ T_from_xyzrpy(list(offset_xyzrpy))


def render_board(kind: str, T_board_camera: np.ndarray, rng: np.random.Generator,
                 depth_k_per_m: float = 0.0028) -> RGBDFrame:
    """Ray-cast the board; colourless boards come back as a frame with a grey image (see ``cloud_of``)."""
    H, W = K.height, K.width
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    d_cam = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
    R, o = T_board_camera[:3, :3], T_board_camera[:3, 3]
    d = d_cam @ R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[2] / d[:, 2]                       # plane z = 0; t is the camera depth since d_cam.z = 1
    P = o + t[:, None] * d
    hit = np.isfinite(t) & (t > 0) & np.all(np.abs(P[:, :2]) < BOARD_M / 2, axis=1)
    z = np.where(hit, t, 0.0)
    z = np.where(hit, z + depth_k_per_m * z * z * rng.standard_normal(z.shape), 0.0)
    cols = board_colors(P[:, :2], kind)
    if cols is None:
        cols = np.full((len(P), 3), 0.5)
    cols = np.where(hit[:, None], cols, 0.25)
    color = np.clip(cols * 255 + rng.normal(0, 2.0, cols.shape) + 0.5, 0, 255).astype(np.uint8)
    return RGBDFrame(color=color.reshape(H, W, 3), depth=z.reshape(H, W).astype(np.float32), intrinsics=K)


def cloud_of(frame: RGBDFrame, coloured: bool):
    """Open3D cloud of a frame, without colours when ``coloured`` is False."""
    import open3d as o3d

    from mmpa_bt.rgbd import frame_points

    pts, cols = frame_points(frame)
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(pts)
    if coloured:
        pc.colors = o3d.utility.Vector3dVector(cols)
    return pc


def board_pair(kind: str, rng: np.random.Generator, max_t_m: float = 0.03, max_deg: float = 3.0):
    """(source frame, target frame, T_target_source truth): camera k a random small offset from camera 0."""
    off = np.concatenate([rng.uniform(-max_t_m, max_t_m, 3), rng.uniform(-max_deg, max_deg, 3)])
    T0 = board_camera()
    Tk = board_camera(off)
    return render_board(kind, Tk, rng), render_board(kind, T0, rng), inv_T(T0) @ Tk


CFG = RegistrationConfig()
TRIALS = 5


def _register_board(kind: str, rng: np.random.Generator):
    source, target, T_gt = board_pair(kind, rng)
    if kind == "uncoloured":
        src, tgt = cloud_of(source, coloured=False), cloud_of(target, coloured=False)
        return register(src, prepare_reference(tgt, CFG), init_T_target_source=np.eye(4), config=CFG), T_gt
    return register(source, prepare_reference(target, CFG), init_T_target_source=np.eye(4), config=CFG), T_gt


@pytest.mark.parametrize("kind", ["uniform", "red_dot", "uncoloured"])
def test_degenerate_planes_are_flagged_in_every_trial(kind):
    rng = np.random.default_rng({"uniform": 1, "red_dot": 2, "uncoloured": 3}[kind])
    for trial in range(TRIALS):
        result, _ = _register_board(kind, rng)
        assert result.degenerate, (kind, trial, result.eigenvalues, result.failure)
        assert not result.converged                        # never a plain success
        assert result.failure.startswith("degenerate")
        assert len(result.weak_directions) >= 1
        # in-plane translation and rotation about the board normal are what a plane cannot fix
        assert any(w.startswith("translation") for w in result.weak_directions) or kind == "red_dot"


def test_weak_directions_of_a_plane_lie_in_it():
    """Board normal in camera 0 is the board z axis; weak translations are perpendicular to it."""
    rng = np.random.default_rng(4)
    result, _ = _register_board("uniform", rng)
    normal_cam0 = inv_T(board_camera())[:3, :3] @ np.array([0.0, 0.0, 1.0])
    translations = [w for w in result.weak_directions if w.startswith("translation")]
    assert len(translations) >= 1
    for w in translations:
        v = np.array([float(x) for x in w[w.index("[") + 1:w.index("]")].split(",")])
        assert abs(v @ normal_cam0) < 0.3, (w, normal_cam0)


def test_printed_plane_registers_from_its_image():
    """Scene A.3: success (E_t < 1 cm, E_R < 0.02) in at least 90 % of trials, never degenerate."""
    rng = np.random.default_rng(5)
    trials, ok = 10, 0
    for _ in range(trials):
        result, T_gt = _register_board("printed", rng)
        assert not result.degenerate, result.eigenvalues
        assert result.global_method == "image"           # flat: geometry cannot judge, the image does
        if result.converged and E_t(T_gt, result.T_target_source) < 0.01 and E_R(T_gt, result.T_target_source) < 0.02:
            ok += 1
    assert ok >= 0.9 * trials


def test_printed_plane_without_its_image_is_degenerate_or_failed():
    """Clouds with the image stage switched off (a coloured cloud is otherwise rendered, see
    test_registration_cloud_image.py) of the printed plane: coloured ICP cannot be verified in
    the plane, so the result is flagged degenerate (never a confident, possibly wrong success)."""
    rng = np.random.default_rng(6)
    no_image = CFG.model_copy(update={"image_features": False})
    for _ in range(3):
        source, target, _ = board_pair("printed", rng)
        result = register(cloud_of(source, True), cloud_of(target, True), init_T_target_source=np.eye(4),
                          config=no_image)
        assert result.degenerate and not result.converged
        assert "image stage unavailable" in result.failure


def test_a_sloped_box_scene_is_not_degenerate():
    """Geometry-rich control: three orthogonal boards (a corner) of one colour: all 6 DoF fixed."""
    rng = np.random.default_rng(7)
    K_ = K
    scene = o3d.t.geometry.RaycastingScene()
    for extent, centre in (([1.0, 1.0, 0.02], [0, 0, -0.01]), ([0.02, 1.0, 1.0], [-0.3, 0, 0.5]),
                           ([1.0, 0.02, 1.0], [0, 0.3, 0.5])):
        m = o3d.geometry.TriangleMesh.create_box(*extent)
        m.translate(np.asarray(centre) - np.asarray(extent) / 2)
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    z = np.array([-0.5, 0.6, -0.6])
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    T0 = make_T(np.stack([x, np.cross(z, x), z], axis=1), np.array([0.1, -0.2, 0.2]) - 0.9 * z)

    def shoot(T):
        K_mat = np.array([[K_.fx, 0, K_.cx], [0, K_.fy, K_.cy], [0, 0, 1]])
        rays = scene.create_rays_pinhole(o3d.core.Tensor(K_mat), o3d.core.Tensor(inv_T(T)), K_.width, K_.height)
        t = scene.cast_rays(rays)["t_hit"].numpy()
        d = rays.numpy()[..., 3:]
        dz = (d @ inv_T(T)[:3, :3].T)[..., 2]
        depth = np.where(np.isfinite(t), t * dz, 0.0)
        depth = np.where(depth > 0, depth + 0.0028 * depth ** 2 * rng.standard_normal(depth.shape), 0.0)
        col = np.full((K_.height, K_.width, 3), 140, np.uint8)
        return RGBDFrame(color=col, depth=depth.astype(np.float32), intrinsics=K_)

    for _ in range(3):
        off = np.concatenate([rng.uniform(-0.03, 0.03, 3), rng.uniform(-3, 3, 3)])
        Tk = T0 @ T_from_xyzrpy(off)
        result = register(shoot(Tk), prepare_reference(shoot(T0), CFG), init_T_target_source=np.eye(4), config=CFG)
        assert not result.degenerate, result.eigenvalues
        assert result.converged, result.failure
        assert E_t(inv_T(T0) @ Tk, result.T_target_source) < 0.01


@pytest.mark.parametrize(("kind", "image_found"), [("printed", True), ("uniform", False)])
def test_on_a_flat_target_the_guess_is_refined_only_without_an_image_estimate(kind, image_found, monkeypatch):
    """A flat target with images: the image stage decides, so the guess is scored as it is (coarse
    ICP would slide it in the plane); when the image stage finds nothing (a plane of one colour),
    the guess is refined at the coarsest level after all, as on any other target."""
    import mmpa_bt.registration.global_stage as global_stage

    calls: list[bool] = []
    real = global_stage.coarse_refine

    def spy(T0, src, ref, cfg, refine=True):
        calls.append(refine)
        return real(T0, src, ref, cfg, refine=refine)

    monkeypatch.setattr(global_stage, "coarse_refine", spy)
    result, _ = _register_board(kind, np.random.default_rng(11))
    assert calls[0] is False                               # the guess, scored as it is
    if image_found:
        assert result.global_method == "image" and result.converged, result.failure
        assert not any(calls)                              # nothing slid by coarse ICP
    else:
        assert result.global_method is None and result.degenerate   # the guess, refined, flagged
        assert calls[-1] is True
