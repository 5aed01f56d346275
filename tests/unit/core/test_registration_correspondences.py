"""ICP's correspondences: a search from the previous iteration's answer skips only points that
cannot have come within reach, so its pairs are exactly a full search's; the same question is
answered once; and the answers cannot be changed by their users."""

from __future__ import annotations

import numpy as np
import pytest

from mmpa_bt.geometry import T_from_xyzrpy
from mmpa_bt.registration.icp import correspond
from mmpa_bt.registration.prepare import Level, NearestIndex


def _level(points: np.ndarray) -> Level:
    return Level(voxel_m=0.005, points=points)


def _same(a, b) -> None:
    for field in ("p", "src_index", "tgt_index", "distance"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


@pytest.mark.parametrize("move", [(0.0005, 0.0, 0.0, 0.02, 0.0, 0.0),    # an ICP step
                                  (0.03, -0.02, 0.01, 2.0, -1.0, 3.0),   # far: points come into reach
                                  (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)])       # no move
def test_a_search_from_the_previous_answer_finds_exactly_the_full_searchs_pairs(move, monkeypatch):
    rng = np.random.default_rng(4)
    target = rng.uniform(-0.2, 0.2, (4000, 3)) + [0.0, 0.0, 0.8]
    source = target[rng.choice(4000, 1500, replace=False)] + rng.normal(0, 0.004, (1500, 3))
    source[:500] += [0.0, 0.0, 0.05]                         # a third of the points far off
    T1 = T_from_xyzrpy([0.01, 0.0, -0.01, 0.5, 0.0, -0.5])
    T2 = T_from_xyzrpy(move) @ T1
    d = 0.006
    before = correspond(source, _level(target), T1, d)
    searched: list[int] = []
    real = NearestIndex.nearest
    monkeypatch.setattr(NearestIndex, "nearest", lambda self, q: (searched.append(len(q)), real(self, q))[1])
    pruned = correspond(source, _level(target), T2, d, previous=before)
    full = correspond(source, _level(target), T2, d)
    _same(pruned, full)
    assert 0 < len(full.p) < len(source)
    assert searched[1] == len(source)                  # the full search asks for every point
    if move[0] != 0.03:                                # small moves: the far third is not searched again
        assert searched[0] <= len(source) - 500


def test_the_same_question_is_answered_once_and_read_only():
    rng = np.random.default_rng(5)
    tgt = _level(rng.uniform(-0.1, 0.1, (500, 3)))
    src = rng.uniform(-0.1, 0.1, (200, 3))
    first = correspond(src, tgt, np.eye(4), 0.01)
    assert correspond(src, tgt, np.eye(4), 0.01) is first
    assert correspond(src.copy(), tgt, np.eye(4), 0.01) is not first       # other points: searched
    assert correspond(src, tgt, np.eye(4), 0.02) is not first              # another distance
    with pytest.raises(ValueError, match="read-only"):
        first.p[0, 0] = 1.0
