"""``calibrate_hand_eye(align_depth=True)``'s step between capture and solve (mmpa_bt.app.calibrate)."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from mmpa_bt.app.calibrate import _align_to_depth, _Views
from mmpa_bt.app.cli import app
from mmpa_bt.calibration.colour_depth import EdgeSamples, board_edge_samples

from ..core.test_hand_eye_colour_depth import OUTLINE, SPEC, TRUE_WARP, K, _views_seen


def _views(seen, with_edges: bool) -> _Views:
    v = _Views(poses=[], obs=[o for o, _, _ in seen], T_tcp=[], used_idx=[], warnings=[], K=K, outline=OUTLINE)
    if with_edges:
        v.edges = [board_edge_samples(depth, o, SPEC, OUTLINE) for o, depth, _ in seen]
    return v


def test_the_observations_move_into_the_depth_image():
    seen = _views_seen(6, TRUE_WARP, seed=2)
    views = _views(seen, with_edges=True)
    mis = _align_to_depth(views, K)
    assert mis is not None and mis.rotation_deg == pytest.approx(0.1, abs=0.02)
    assert np.allclose(views.obs[0].image_points, mis.depth_pixels(seen[0][0].image_points, K))
    assert views.warnings == []


def test_no_edges_keep_the_colour_observations_with_a_named_warning():
    seen = _views_seen(3, TRUE_WARP, seed=1)
    views = _views(seen, with_edges=False)
    before = [o.image_points.copy() for o in views.obs]
    assert _align_to_depth(views, K) is None
    assert [w.code for w in views.warnings] == ["DEPTH_EDGES_UNUSABLE"]
    assert all(np.array_equal(a, o.image_points) for a, o in zip(before, views.obs))
    assert EdgeSamples.concat(views.edges).d.size == 0


@pytest.mark.parametrize("outline", ["10", "10,3,1", "ten,3", "10,0"])
def test_a_malformed_board_outline_is_exit_2(tmp_path, outline):
    res = CliRunner().invoke(app, ["calibrate", "hand-eye", "--out", str(tmp_path / "he"), "--align-depth",
                                   "--board-outline", outline])
    assert res.exit_code == 2, res.output
    assert "--board-outline" in res.output
    assert not (tmp_path / "he").exists()
