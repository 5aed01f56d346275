"""report.json of a simulated run validates against the run report model and has its keys."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mmpa_bt.app.connection import SimOptions
from mmpa_bt.app.progress import ProgressPrinter
from mmpa_bt.app.report import RunReport
from mmpa_bt.app.runner import REPORT_NAME, run_task
from mmpa_bt.robot_config import load_robot_config

pytestmark = pytest.mark.slow

KEYS = ["task", "task_file", "robot", "status", "reason", "reason_message", "seconds", "ipe", "motions",
        "truth"]
TRUTH_KEYS = ["dT_B", "dT_B_xyzrpy", "parking_error_xyzrpy", "E_R", "E_t", "axis_error", "path_error_mm",
              "motion_states", "arm_moving_at_end"]
ITERATION_KEYS = ["k", "dT_C", "translation_m", "rotation_deg", "fitness", "inlier_rmse", "register_s",
                  "dT_B", "converged", "alpha"]


def test_report_json_validates_and_has_the_keys(taught_task: Path, tmp_path: Path) -> None:
    outcome = run_task(taught_task, load_robot_config(), out_dir=tmp_path, sim_options=SimOptions(seed=2),
                       printer=ProgressPrinter(quiet=True))
    written = json.loads((tmp_path / REPORT_NAME).read_text())
    report = RunReport.model_validate(written)
    assert report.as_dict() == written == json.loads(json.dumps(outcome.report))
    assert list(written) == KEYS
    assert list(written["ipe"]) == ["converged", "iterations", "search", "dT_B"]
    iterations = written["ipe"]["iterations"]
    assert iterations and all(list(it) == ITERATION_KEYS for it in iterations)
    assert list(written["truth"]) == TRUTH_KEYS
    assert list(written["truth"]["path_error_mm"]) == ["mean", "max", "std", "samples"]
    assert written["status"] == outcome.status == "success" and written["task_file"] == str(taught_task)
