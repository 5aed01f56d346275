"""The one rigid-transform check: ``as_rigid`` (raises) and ``is_rigid`` (predicate)."""

from __future__ import annotations

import numpy as np
import pytest

from mmpa_bt.geometry import T_from_xyzrpy, as_rigid, is_rigid


def test_a_rigid_transform_is_returned_as_a_float_array():
    T = T_from_xyzrpy([0.1, -0.2, 0.3, 10, 20, 30])
    out = as_rigid(T, "T_a_b")
    assert out is T                      # already float: no copy
    ints = as_rigid(np.eye(4, dtype=int).tolist(), "T")
    assert ints.dtype == float and np.array_equal(ints, np.eye(4))
    assert is_rigid(T) and is_rigid(np.eye(4))


@pytest.mark.parametrize("bad, problem", [
    (np.eye(3), r"dT_C must be 4x4, got shape \(3, 3\)"),
    (np.full((4, 4), np.nan), r"dT_C must be finite \(contains NaN or inf\)"),
    (np.diag([1.0, 2.0, 1.0, 1.0]), r"dT_C is not a rigid transform \(rotation not orthonormal"),
    (np.diag([1.0, 1.0, -1.0, 1.0]), "dT_C is not a rigid transform"),             # a reflection: det -1
    (np.vstack([np.eye(4)[:3], [0.0, 0.0, 0.1, 1.0]]), "bottom row not 0 0 0 1"),
])
def test_a_non_rigid_input_raises_naming_it(bad, problem):
    with pytest.raises(ValueError, match=problem):
        as_rigid(bad, "dT_C")
    assert not is_rigid(bad)


def test_tolerances_decide_what_is_accepted():
    T = np.eye(4)
    T[0, 1] = 5e-6                       # rotation off orthonormal by 5e-6
    assert not is_rigid(T, tol=1e-6) and is_rigid(T, tol=1e-5)
    with pytest.raises(ValueError, match="T is not a rigid"):
        as_rigid(T)
    assert as_rigid(T, tol=1e-5) is T
    row = np.eye(4)
    row[3, 0] = 1e-7                     # bottom row off by 1e-7
    assert is_rigid(row, tol=1e-6) and not is_rigid(row, tol=1e-6, row_tol=1e-9)
    with pytest.raises(ValueError, match="T_base_tcp is not a rigid"):
        as_rigid(row, "T_base_tcp", tol=1e-6, row_tol=1e-9)
