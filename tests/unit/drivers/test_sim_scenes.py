"""The scene library: workbench, Site 1, Site 2, the ablation scenes A.0-B.3, user meshes; named worlds."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.sim.camera import render
from drivers.sim.config import (
    SCENE_INFO,
    SCENE_NAMES,
    WorldConfig,
    load_world_config,
    world_names,
)
from drivers.sim.scene import build_scene
from mmpa_bt.app.demos import look_at_T_map_camera, map_path_to_base, valve_turn_T_map_tcp
from mmpa_bt.geometry import inv_T, make_T, transform_points
from mmpa_bt.kinematics import UR5E
from mmpa_bt.rgbd import Intrinsics, frame_points

BUILTIN = [s for s in SCENE_NAMES if s != "mesh"]


@pytest.fixture(scope="module")
def scenes():
    return {name: (cfg, build_scene(cfg)) for name in BUILTIN for cfg in [WorldConfig(scene=name)]}


def _ideal(cfg, scene, T=None):
    T = cfg.demo.sampling_camera.T_map_camera() if T is None else T
    return render(scene, T, cfg.camera.intrinsics(), None, None, depth_min_m=cfg.camera.depth_min_m)


@pytest.mark.parametrize("name", BUILTIN)
def test_each_scene_renders_valid_depth_and_teaching_can_reach_it(scenes, name):
    cfg, scene = scenes[name]
    ideal = _ideal(cfg, scene)
    assert ideal.valid_count() > 0.9 * ideal.depth.size
    noisy = render(scene, cfg.demo.sampling_camera.T_map_camera(), cfg.camera.intrinsics(), cfg.camera.noise,
                   np.random.default_rng(0), cfg.camera.depth_min_m, cfg.camera.depth_max_m)
    assert noisy.valid_count() > 0.8 * noisy.depth.size
    # the demo landmarks are within the arm's reach from the start pose (what mmpa teach needs)
    T_map_base = cfg.T_map_mobile_start_T() @ cfg.T_mobile_base_T()
    T_tcp_cam = cfg.T_tcp_camera_T()
    T_cam = look_at_T_map_camera(np.array(cfg.demo.sampling_camera.position), np.array(cfg.demo.sampling_camera.look_at))
    q = UR5E.ik_nearest(inv_T(T_map_base) @ T_cam @ inv_T(T_tcp_cam), np.array(cfg.arm.initial_q))
    assert q is not None
    v = cfg.demo.valve
    _, T_path, _ = valve_turn_T_map_tcp(np.array(v.center), np.array(v.axis), v.radius, rate_hz=4.0)
    for T in map_path_to_base(T_path, T_map_base):
        q = UR5E.ik_nearest(T, q)
        assert q is not None


def test_a1_is_one_pure_colour_on_one_plane(scenes):
    cfg, scene = scenes["A.1"]
    f = _ideal(cfg, scene)
    assert len(np.unique(f.color.reshape(-1, 3), axis=0)) == 1
    pts = transform_points(cfg.demo.sampling_camera.T_map_camera(), frame_points(f, stride=5)[0])
    assert np.all(np.abs(pts[:, 2] - 0.50) < 1e-4)
    assert not SCENE_INFO["A.0"]["use_color"] and SCENE_INFO["A.1"]["use_color"]
    a0 = _ideal(*scenes["A.0"])
    assert np.array_equal(a0.depth, f.depth)


def _red(f):
    c = f.color.astype(int)
    return (c[..., 0] > 150) & (c[..., 1] < 60) & (c[..., 2] < 60)


def test_a2_has_one_small_red_dot(scenes):
    import cv2

    f = _ideal(*scenes["A.2"])
    red = _red(f)
    assert 100 < red.sum() < 3000
    n, _ = cv2.connectedComponents(red.astype(np.uint8))
    assert n == 2                                               # background + one dot
    others = f.color[~red].reshape(-1, 3)
    assert len(np.unique(others, axis=0)) < 40                  # plane colour (+ dot edge blends)


def test_a3_is_richly_textured(scenes):
    f = _ideal(*scenes["A.3"])
    grey = f.color.astype(float).mean(axis=2)
    assert len(np.unique(f.color.reshape(-1, 3), axis=0)) > 3000 and grey.std() > 20
    assert np.mean(np.abs(np.diff(grey, axis=1)) > 8) > 0.02    # fine print: sharp local contrast


@pytest.mark.parametrize("name", ["B.1", "B.2", "B.3"])
def test_b_scenes_have_more_geometry(scenes, name):
    cfg, scene = scenes[name]
    f = _ideal(cfg, scene)
    pts = transform_points(cfg.demo.sampling_camera.T_map_camera(), frame_points(f, stride=3)[0])
    off_plane = np.abs(pts[:, 2] - 0.50) > 0.005
    assert off_plane.mean() > 0.1
    for obj in ("box_big", "box_small", "cylinder", "wedge", "ball"):
        assert scene.ids_of(obj)


def test_b1_is_one_colour_shaded_and_b2_b3_add_colour(scenes):
    f = _ideal(*scenes["B.1"]).color.reshape(-1, 3).astype(float)
    chroma = f / f.sum(axis=1, keepdims=True)
    assert chroma.std(axis=0).max() < 0.005                     # one albedo, only shading varies
    assert 5 < _red(_ideal(*scenes["B.2"])).sum() < 3000
    b3 = _ideal(*scenes["B.3"]).color.reshape(-1, 3)
    assert len(np.unique(b3, axis=0)) > 3000


def test_site_scenes_hold_the_papers_objects(scenes):
    _, s1 = scenes["site1"]
    for obj in ("container", "container2", "valve_rim", "valve2_rim", "cup0", "bottle0", "logo_tape", "tape_letters",
                "table_top"):
        assert s1.ids_of(obj), obj
    _, s2 = scenes["site2"]
    for obj in ("waste_container", "valve_rim", "bottle_naoh", "bottle_hcl", "bottle_phenolphthalein",
                "bottle_ferrum", "dropper0_tube", "test_tube0", "tube_stand_base", "tape_letters", "logo_tape"):
        assert s2.ids_of(obj), obj
    f = _ideal(*scenes["site2"])
    assert f.color.astype(float).mean(axis=2).std() > 20


def test_workbench_is_the_default_and_seen_from_0_7m_back(scenes):
    assert WorldConfig().scene == "workbench"
    cfg, scene = scenes["workbench"]
    T = make_T(None, [-0.7, 0.0, 0.0]) @ cfg.demo.sampling_camera.T_map_camera()
    f = _ideal(cfg, scene, T)
    pts = transform_points(T, frame_points(f, stride=4)[0])
    above_floor = pts[:, 2] > 0.45
    assert above_floor.mean() > 0.3                             # table and panel still in view


def test_named_worlds_load():
    for name in world_names():
        cfg = load_world_config(name)
        assert cfg.robot_id == "sim"
    assert load_world_config("site2p").terrain.speed_bump is not None
    assert load_world_config("B.3").scene == "B.3"
    assert load_world_config("A.1").demo.valve.axis == [0.0, 0.0, 1.0]
    # overriding the scene takes that scene's landmarks
    assert load_world_config("demo", scene="A.2").demo == load_world_config("A.2").demo
    with pytest.raises(FileNotFoundError, match="world name"):
        load_world_config("site9")
    with pytest.raises(ValidationError):
        WorldConfig(scene="C.1")


# ----------------------------------------------------------------------------- user meshes

QUAD = np.array([[1.0, 0.5, 0.0], [1.0, -0.5, 0.0], [1.0, -0.5, 1.0], [1.0, 0.5, 1.0]])   # x = 1, facing -x
K_SMALL = Intrinsics(fx=300.0, fy=300.0, cx=79.5, cy=59.5, width=160, height=120)
T_LOOK = make_T(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), [0.0, 0.0, 0.5])  # along +x


def _mesh_world(path, **mesh) -> WorldConfig:
    return WorldConfig(scene="mesh", mesh={"path": str(path), "add_floor": False, **mesh},
                       demo={"sampling_camera": {"position": [0, 0, 0.5], "look_at": [1, 0, 0.5]},
                             "valve": {"center": [0.9, 0, 0.5], "axis": [-1, 0, 0], "radius": 0.05}})


def test_a_ply_with_vertex_colours_loads_and_renders(tmp_path):
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(QUAD), o3d.utility.Vector3iVector([[0, 1, 2], [0, 2, 3]]))
    m.vertex_colors = o3d.utility.Vector3dVector([[1, 0, 0], [1, 0, 0], [0, 0, 1], [0, 0, 1]])   # red bottom, blue top
    o3d.io.write_triangle_mesh(str(tmp_path / "quad.ply"), m, write_ascii=True)
    f = render(build_scene(_mesh_world(tmp_path / "quad.ply")), T_LOOK, K_SMALL, None, None, depth_min_m=0.1)
    assert f.valid_count() == f.depth.size and np.allclose(f.depth, 1.0, atol=1e-5)
    top, bottom = f.color[5, 80].astype(int), f.color[115, 80].astype(int)
    assert top[2] > 100 and top[0] < 60 and bottom[0] > 100 and bottom[2] < 60   # interpolated at the hit
    mid = f.color[60, 80].astype(int)                           # z = 0.5: half way
    assert abs(mid[0] - mid[2]) < 10


def test_a_textured_obj_loads_with_its_texture(tmp_path):
    import cv2

    tex = np.zeros((64, 64, 3), np.uint8)
    tex[:32, :32], tex[:32, 32:], tex[32:, :32], tex[32:, 32:] = (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 255)
    cv2.imwrite(str(tmp_path / "tex.png"), tex[:, :, ::-1])
    (tmp_path / "quad.mtl").write_text("newmtl m0\nKd 1 1 1\nmap_Kd tex.png\n")
    verts = "".join(f"v {a} {b} {c}\n" for a, b, c in QUAD)
    (tmp_path / "quad.obj").write_text("mtllib quad.mtl\n" + verts + "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nusemtl m0\n"
                                       "f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")
    # through a world file with a relative mesh path and a placement
    (tmp_path / "w.yaml").write_text(
        "scene: mesh\nmesh: {path: quad.obj, add_floor: false, T_map_mesh: [0.0, 0.0, 0.0, 0, 0, 0]}\n"
        "demo: {sampling_camera: {position: [0, 0, 0.5], look_at: [1, 0, 0.5]},"
        " valve: {center: [0.9, 0, 0.5], axis: [-1, 0, 0], radius: 0.05}}\n")
    cfg = load_world_config(tmp_path / "w.yaml")
    f = render(build_scene(cfg), T_LOOK, K_SMALL, None, None, depth_min_m=0.1)
    c = f.color.astype(int)
    # image left = +y = u 0; image top = z 1 = v 1 = the texture's top row
    def dominant(px):
        return int(np.argmax(px)) if px.max() - px.min() > 80 else -1
    assert dominant(c[20, 20]) == 0 and dominant(c[20, 140]) == 1 and dominant(c[100, 20]) == 2
    assert c[100, 140].min() > 150                              # white


def test_mesh_scene_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="mesh.path"):
        build_scene(_mesh_world(tmp_path / "missing.ply"))
    (tmp_path / "x.stl").write_text("solid x\nendsolid x\n")
    with pytest.raises(ValueError, match="ply or .obj"):
        build_scene(_mesh_world(tmp_path / "x.stl"))
    with pytest.raises(ValidationError, match="demo"):
        WorldConfig(scene="mesh", mesh={"path": "a.ply"})
    with pytest.raises(ValidationError, match="mesh"):
        WorldConfig(scene="mesh", demo={})
