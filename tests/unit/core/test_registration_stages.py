"""The stages of mmpa_bt.registration one at a time: the candidate type, the agreement rule,
the verdict on synthetic measurements, the source preprocessing, the coarse ICP and the FGR
stage on a small synthetic pair (real Open3D computations, nothing mocked), and the
package's import structure (downward only).

The synthetic pair: a cluttered set of boxes (points on their faces, 2 mm apart), the target
in camera 0 at about 0.8 m, the source the same points seen from a camera moved by a few
centimetres and degrees (``p_source = inv(T_target_source) @ p_target``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

o3d = pytest.importorskip("open3d")

import mmpa_bt.registration as registration  # noqa: E402
from mmpa_bt.geometry import E_t, T_from_xyzrpy, inv_T, rotation_angle_deg, transform_points  # noqa: E402
from mmpa_bt.registration import Candidate, Method, RegistrationConfig, prepare_reference  # noqa: E402
from mmpa_bt.registration.candidate import FGR, IMAGE, INIT, Refined, Scored  # noqa: E402
from mmpa_bt.registration.corroborate import corroborated, rms_displacement  # noqa: E402
from mmpa_bt.registration.fgr import SourceFeatures, fgr_stage  # noqa: E402
from mmpa_bt.registration.global_stage import first_choice, global_order, needs_global  # noqa: E402
from mmpa_bt.registration.measure import Measurement, Measurer, score  # noqa: E402
from mmpa_bt.registration.refine import coarse_refine, refine_levels  # noqa: E402
from mmpa_bt.registration.result import StageFailed  # noqa: E402
from mmpa_bt.registration.source import check_enough_points, check_init, preprocess_source  # noqa: E402
from mmpa_bt.registration.verdict import Verdict, judge  # noqa: E402

CFG = RegistrationConfig()
T_TRUE = T_from_xyzrpy([0.03, -0.02, 0.01, 2.0, -3.0, 4.0])     # T_target_source, m and deg


def _box_faces(center, extent, spacing, rng):
    """Points on the 6 faces of an axis-aligned box (m)."""
    pts = []
    c, e = np.asarray(center, float), np.asarray(extent, float)
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        n_u, n_v = max(2, int(e[u] / spacing)), max(2, int(e[v] / spacing))
        gu, gv = np.meshgrid(np.linspace(-e[u] / 2, e[u] / 2, n_u), np.linspace(-e[v] / 2, e[v] / 2, n_v))
        for side in (-1, 1):
            p = np.zeros((gu.size, 3))
            p[:, u], p[:, v], p[:, axis] = gu.ravel(), gv.ravel(), side * e[axis] / 2
            pts.append(p + c)
    out = np.vstack(pts)
    return out + rng.normal(0, 2e-4, out.shape)


def _cloud(points, colors=None):
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(points)
    if colors is not None:
        pc.colors = o3d.utility.Vector3dVector(colors)
    return pc


@pytest.fixture(scope="module")
def pair():
    """(source cloud, prepared target, T_target_source truth): boxes seen from two cameras."""
    rng = np.random.default_rng(5)
    target = np.vstack([_box_faces([0.0, 0.0, 0.9], [0.5, 0.4, 0.05], 0.004, rng),
                        _box_faces([-0.1, -0.05, 0.8], [0.1, 0.12, 0.15], 0.003, rng),
                        _box_faces([0.12, 0.06, 0.82], [0.08, 0.08, 0.1], 0.003, rng),
                        _box_faces([0.05, -0.1, 0.85], [0.05, 0.03, 0.06], 0.003, rng)])
    target = target[target[:, 2] < 0.9]            # the camera sees the top of the slab, not its underside
    colors = np.clip(0.5 + 0.4 * np.sin(target * 40.0), 0, 1)
    source = transform_points(inv_T(T_TRUE), target)
    return _cloud(source, colors), prepare_reference(_cloud(target, colors), CFG), T_TRUE


# ----------------------------------------------------------------------------- candidates


def test_candidate_names_are_the_reported_strings():
    assert [c.name for c in (INIT, FGR, IMAGE, Candidate(Method.FGR, 3))] == ["init", "fgr", "image", "fgr#3"]
    assert str(Candidate(Method.FGR, 2)) == "fgr#2"
    assert Candidate(Method.FGR, 0) == FGR and hash(Candidate(Method.IMAGE)) == hash(IMAGE)
    assert Candidate(Method.FGR, 2).method is Method.FGR and Method("image") is Method.IMAGE


def test_candidate_seeds_follow_the_retry():
    assert FGR.seed(7) == 7 and Candidate(Method.FGR, 2).seed(7) == 2007


def test_a_malformed_candidate_is_refused():
    with pytest.raises(ValueError, match="retry"):
        Candidate(Method.IMAGE, 1)
    with pytest.raises(ValueError, match="retry"):
        Candidate(Method.FGR, -1)
    with pytest.raises(AttributeError):
        FGR.retry = 1                                             # frozen


def test_global_order_and_the_first_choice():
    cfg = RegistrationConfig(fgr_retries=2)
    assert [c.name for c in global_order(cfg, planar=False)] == ["fgr", "image", "fgr#1", "fgr#2"]
    assert [c.name for c in global_order(cfg, planar=True)] == ["image", "fgr"]
    T = np.eye(4)
    cands = {INIT: Scored(T, 0.4), FGR: Scored(T, 0.7), Candidate(Method.FGR, 1): Scored(T, 0.7),
             IMAGE: Scored(T, 0.2)}
    assert first_choice(cands, planar=False) == FGR                # best score, the first of equals
    assert first_choice(cands, planar=True) == IMAGE               # a flat target: the image decides
    assert needs_global({}, cfg, planar=False, image_ok=True)
    assert needs_global({INIT: Scored(T, 0.49)}, cfg, planar=False, image_ok=False)
    assert not needs_global({INIT: Scored(T, 0.5)}, cfg, planar=False, image_ok=True)
    assert needs_global({INIT: Scored(T, 0.9)}, cfg, planar=True, image_ok=True)
    assert not needs_global({INIT: Scored(T, 0.9)}, cfg, planar=True, image_ok=False)


# ----------------------------------------------------------------------------- agreement rule


POINTS = np.random.default_rng(1).uniform(-0.3, 0.3, (400, 3)) + [0.0, 0.0, 0.9]


def test_rms_displacement_of_a_translation_is_its_length():
    T_b = T_from_xyzrpy([0.003, 0.004, 0.0, 0, 0, 0])
    assert rms_displacement(np.eye(4), T_b, POINTS) == pytest.approx(0.005, abs=1e-12)
    assert rms_displacement(np.eye(4), T_b, np.zeros((0, 3))) == 0.0


def test_agreement_needs_two_methods_and_names_them():
    near = T_from_xyzrpy([0.1, 0, 0, 0, 0, 10])
    refined = {FGR: Refined(near, None), Candidate(Method.FGR, 1): Refined(near, None),
               INIT: Refined(np.eye(4), None)}
    assert corroborated(refined, POINTS, 0.005, lambda T: 0.3) == (None, [])   # seeds of one method
    refined[IMAGE] = Refined(near @ T_from_xyzrpy([0.001, 0, 0, 0, 0, 0]), None)
    chosen, groups = corroborated(refined, POINTS, 0.005, lambda T: 0.3)
    assert chosen == FGR and groups == ["fgr", "image"]            # names as reported, sorted


# ----------------------------------------------------------------------------- verdict


def _m(fitness=0.8, rmse=0.001, coverage=0.8, color_coverage=0.7, corr=0.9):
    return Measurement(fitness, rmse, coverage, color_coverage, corr)


def _judge(m, planar=False, coarse_fitness=0.8):
    return judge(m, CFG, planar=planar, coarse_fitness=coarse_fitness, fine_distance_m=0.009,
                 coarse_voxel_m=0.024, fine_voxel_m=0.006)


def test_verdict_passes_a_good_measurement():
    assert _judge(_m()) is None
    assert _m(fitness=0.1, coverage=0.6).overlap == 0.6


def test_verdict_failures_in_order():
    assert _judge(_m(fitness=0.1, coverage=0.15)).startswith(
        "low overlap: fitness 0.100 and target coverage 0.150")
    assert _judge(_m(fitness=0.4, coverage=0.3), planar=True).startswith(
        "low overlap on a flat target: 0.400")
    assert _judge(_m(color_coverage=0.1, corr=0.1)).startswith("colours disagree: only 0.100")
    assert _judge(_m(color_coverage=0.1, corr=0.5)) is None        # same pattern: an exposure change
    assert _judge(_m(color_coverage=None)) is None                 # colourless
    assert _judge(_m(fitness=0.3, coverage=0.3), coarse_fitness=0.9) == (
        "fitness collapsed between scales: 0.900 at 24.0 mm -> 0.300 at 6.0 mm")


def test_verdict_result_fields():
    eig = np.arange(6.0)
    fields = Verdict(None, _m(), colored=False, eigenvalues=eig).result_fields()
    assert fields["fitness"] == 0.8 and fields["target_coverage"] == 0.8
    assert fields["color_correlation"] is None
    assert "degenerate" not in fields
    weak = Verdict("degenerate: ...", _m(), True, eig, degenerate=True, weak_directions=["x"]).result_fields()
    assert weak["degenerate"] and weak["weak_directions"] == ["x"] and weak["color_correlation"] == 0.9


# ----------------------------------------------------------------------------- source, ICP, FGR


def test_check_init_refuses_malformed_guesses():
    assert check_init(None) is None
    assert check_init(np.eye(4).tolist()).dtype == float
    with pytest.raises(ValueError, match="init_T_target_source"):
        check_init(np.eye(3))
    with pytest.raises(ValueError, match="init_T_target_source"):
        check_init(np.full((4, 4), np.nan))


def test_preprocess_source_levels_follow_the_reference(pair):
    source, ref, _ = pair
    src = preprocess_source(source, ref, CFG)
    assert [lv.voxel_m for lv in src.levels] == [lv.voxel_m for lv in ref.levels]
    assert all(len(lv) <= cap for lv, cap in zip(src.levels, CFG.level_max_points))
    assert src.colored and src.fine is src.levels[-1]
    again = preprocess_source(source, ref, CFG)                  # seeded caps: the same points
    np.testing.assert_array_equal(again.fine.points, src.fine.points)
    check_enough_points(src, ref, CFG)
    with pytest.raises(StageFailed, match="too few points after preprocessing"):
        check_enough_points(src, ref, RegistrationConfig(min_points=10 ** 6))


def test_preprocess_source_fails_on_an_empty_source(pair):
    _, ref, _ = pair
    with pytest.raises(StageFailed, match="source cloud is empty") as failed:
        preprocess_source(_cloud(np.zeros((0, 3))), ref, CFG)
    assert failed.value.T_target_source is None


def test_coarse_refine_and_the_remaining_levels_reach_the_truth(pair):
    source, ref, T_gt = pair
    src = preprocess_source(source, ref, CFG)
    start = T_gt @ T_from_xyzrpy([0.01, 0.0, -0.005, 0.5, 0.0, 0.5])
    got = coarse_refine(start, src, ref, CFG)
    assert got is not None and got.score > 0.5
    assert score(src, ref, CFG, got.T) == got.score
    unrefined = coarse_refine(start, src, ref, CFG, refine=False)
    assert unrefined.T is start and unrefined.score < got.score
    T, information = refine_levels(got.T, src, ref, CFG, planar=False, flat_from_image=False)
    assert E_t(T_gt, T) < 0.001 and rotation_angle_deg(inv_T(T_gt) @ T) < 0.1
    assert information.shape == (6, 6)
    m = Measurer(src, ref, CFG)
    assert m(T) is m(T) and m.overlap(T) > 0.8
    assert coarse_refine(T_from_xyzrpy([5.0, 0, 0, 0, 0, 0]), src, ref, CFG) is None   # nothing in reach


def test_fgr_stage_finds_the_pose_of_a_small_pair(pair):
    source, ref, T_gt = pair
    src = preprocess_source(source, ref, CFG)
    features = SourceFeatures()
    T, note = fgr_stage(src.cloud.points, ref, CFG, CFG.seed, features)
    assert note == "ok" and features.count is not None and features.features is not None
    assert E_t(T_gt, T) < 0.02 and rotation_angle_deg(inv_T(T_gt) @ T) < 2.0     # global: within ICP's reach
    got = coarse_refine(T, src, ref, CFG)
    assert got is not None
    T_fine = refine_levels(got.T, src, ref, CFG, planar=False, flat_from_image=False).T
    assert E_t(T_gt, T_fine) < 0.001 and rotation_angle_deg(inv_T(T_gt) @ T_fine) < 0.1
    computed = features.features
    T_again, _ = fgr_stage(src.cloud.points, ref, CFG, CFG.seed, features)
    assert features.features is computed                         # the source's FPFH is computed once
    np.testing.assert_array_equal(T, T_again)                    # one seed, one draw


def test_fgr_stage_reports_too_few_points(pair):
    _, ref, _ = pair
    T, note = fgr_stage(np.random.default_rng(0).uniform(0, 0.01, (20, 3)) + [0, 0, 0.8], ref, CFG, 0,
                        SourceFeatures())
    assert T is None and note.startswith("too few points at")


# ----------------------------------------------------------------------------- structure


#: the package's modules, bottom first: each imports only modules before it
LAYERS = ["config", "result", "candidate", "cloud_image", "color_alignment", "image", "reprojection", "prepare", "icp",
          "source", "measure", "refine", "uncertainty", "fgr", "global_stage", "corroborate", "verdict", "pipeline"]


def test_modules_import_downward_only_and_at_the_top():
    root = Path(registration.__file__).parent
    assert sorted(p.stem for p in root.glob("*.py") if p.stem != "__init__") == sorted(LAYERS)
    for name in LAYERS:
        tree = ast.parse((root / f"{name}.py").read_text())
        top = set(tree.body)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("mmpa_bt.registration"):
                used = node.module.rsplit(".", 1)[-1]
                assert node in top, f"{name}: function-level import of {node.module}"
                assert LAYERS.index(used) < LAYERS.index(name), f"{name} imports {used} (upward)"


def test_the_public_api():
    for name in ("register", "RegistrationConfig", "RegistrationResult", "prepare_reference",
                 "PreparedReference", "config_fingerprint", "STAGES", "Candidate", "Method"):
        assert name in registration.__all__ and hasattr(registration, name)
