"""The run report model (mmpa_bt.app.report.RunReport): keys, values, order, what it refuses."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
from pydantic import ValidationError

from mmpa_bt.app.report import RunReport

EYE = np.eye(4).tolist()
ITERATION = {"k": 1, "dT_C": [0.01, -0.02, 0.003, 0.1, -0.2, 1.5], "translation_m": 0.0225,
             "rotation_deg": 1.52,
             "fitness": 0.91, "inlier_rmse": 0.0011, "register_s": 0.42, "dT_B": EYE, "converged": False,
             "alpha": {"translation_m": 0.002, "rotation_deg": 0.5}}
#: what the runner wrote before the model existed (keys in their order)
REPORT = {
    "task": "valve", "task_file": "/tmp/valve.yaml", "robot": "sim", "status": "success", "reason": None,
    "reason_message": None, "seconds": 4.94,
    "ipe": {"converged": True, "iterations": [ITERATION, {**ITERATION, "k": 3, "converged": True}],
            "search": [{"k": 2, "yaw_deg": 25.0, "failure": "low overlap"}], "dT_B": EYE},
    "motions": [{"id": "arm-2", "purpose": "ipe", "q_final": [0.1] * 6, "node": "ipe", "k": 1},
                {"id": "arm-4", "purpose": "move_named", "q_final": [0.0] * 6, "node": "stow",
                 "pose": "stow"},
                {"id": "arm-5", "purpose": "path", "q_final": [0.2] * 6, "node": "plan_and_execute",
                 "samples": 141}],
    "truth": {"dT_B": EYE, "dT_B_xyzrpy": [0.0] * 6, "parking_error_xyzrpy": [0.01, 0.02, 0.0, 0.0, 0.0, 1.0],
              "E_R": 0.00049, "E_t": 0.00038, "axis_error": [0.0] * 6,
              "path_error_mm": {"mean": 0.25, "max": 0.33, "std": 0.02, "samples": 141},
              "motion_states": {"arm-5": "succeeded"}, "arm_moving_at_end": False},
}


def test_the_model_writes_exactly_what_the_runner_wrote() -> None:
    out = RunReport.model_validate(REPORT).as_dict()
    assert out == REPORT
    assert json.dumps(out) == json.dumps(REPORT)          # the same keys in the same order
    assert list(out["motions"][2]) == ["id", "purpose", "q_final", "node", "samples"]


def test_without_truth_there_is_no_truth_key() -> None:
    real = {k: v for k, v in REPORT.items() if k != "truth"}
    assert RunReport.model_validate(real).as_dict() == real


@pytest.mark.parametrize("truth", [
    {"error": "ground truth unavailable: timeout"},
    {**REPORT["truth"], "E_R": None, "E_t": None, "axis_error": None, "path_error_mm": None},
    {**REPORT["truth"], "path_error_mm": {"error": "executed 70 samples of 141"}},
])
def test_every_shape_of_truth(truth: dict) -> None:
    report = {**REPORT, "truth": truth}
    assert RunReport.model_validate(report).as_dict() == report


def test_a_failed_run_with_no_estimate() -> None:
    report = {**REPORT, "status": "failure", "reason": "IPE_REGISTRATION_FAILED", "reason_message": "x",
              "ipe": {"converged": False, "iterations": [], "search": [], "dT_B": None}, "motions": []}
    assert RunReport.model_validate(report).as_dict() == report


@pytest.mark.parametrize("change, where", [
    (lambda r: r.update(status="done"), "status"),
    (lambda r: r.update(surprise=1), "surprise"),
    (lambda r: r.pop("seconds"), "seconds"),
    (lambda r: r["ipe"].update(dT_B=[[1.0, 0.0]]), "dT_B"),
    (lambda r: r["ipe"]["iterations"][0].update(dT_C=[0.0] * 5), "dT_C"),
    (lambda r: r["ipe"]["iterations"][0].update(extra_field=1), "extra_field"),
    (lambda r: r["ipe"]["iterations"][0]["alpha"].update(translation_m=0.0), "translation_m"),
    (lambda r: r["motions"][0].pop("purpose"), "purpose"),
    (lambda r: r["truth"].update(arm_moving_at_end="no"), "arm_moving_at_end"),
])
def test_a_report_that_drifts_from_the_model_is_refused(change, where: str) -> None:
    report = copy.deepcopy(REPORT)
    change(report)
    with pytest.raises(ValidationError, match=where):
        RunReport.model_validate(report)
