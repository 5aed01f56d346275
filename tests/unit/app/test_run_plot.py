"""run.png (mmpa_bt.app.plots.plot_run): IPE iterations, search views, tool paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mmpa_bt.app.plots import plot_run
from mmpa_bt.geometry import make_T

PNG = b"\x89PNG\r\n\x1a\n"
ALPHA = {"translation_m": 0.002, "rotation_deg": 0.5}


def _iteration(k: int, mm: float, deg: float) -> dict:
    return {"k": k, "translation_m": mm / 1000, "rotation_deg": deg, "alpha": ALPHA}


@pytest.mark.parametrize("ipe", [
    {"iterations": [_iteration(1, 120.0, 8.0), _iteration(2, 0.6, 0.1)], "search": []},
    {"iterations": [_iteration(3, 120.0, 8.0), _iteration(4, 0.6, 0.1)],
     "search": [{"k": 1, "yaw_deg": 0.0, "failure": "low overlap"}, {"k": 2, "yaw_deg": 25.0, "failure": "x"}]},
    {"iterations": [], "search": [{"k": 1, "yaw_deg": 0.0, "failure": "a"}, {"k": 2, "yaw_deg": 25.0, "failure": "b"},
                                  {"k": 3, "yaw_deg": -25.0, "failure": "c"}]},
    {"iterations": []},
])
def test_every_shape_of_ipe_record_draws(tmp_path: Path, ipe: dict) -> None:
    report = {"task": "t", "status": "success", "reason": None, "ipe": ipe}
    out = plot_run(report, None, None, tmp_path / "run.png")
    assert out.read_bytes()[:8] == PNG


def test_tool_paths_are_drawn_beside_the_iterations(tmp_path: Path) -> None:
    taught = np.stack([make_T(t=[0.7 + 0.001 * i, 0.1, 0.7]) for i in range(50)])
    report = {"task": "t", "status": "success", "reason": None,
              "ipe": {"iterations": [_iteration(1, 50.0, 3.0)]},
              "truth": {"path_error_mm": {"mean": 0.1, "max": 0.2}}}
    out = plot_run(report, taught, taught, tmp_path / "run.png")
    assert out.read_bytes()[:8] == PNG
