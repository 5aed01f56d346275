"""Node-type descriptor and parameter schemas (pure pydantic)."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import Field, ValidationError

from mmpa_bt.task.nodes import (
    FailParams,
    IPEParams,
    MoveNamedParams,
    NavigateParams,
    NodeKind,
    NodeParams,
    NodeType,
    PlanAndExecuteParams,
    RetryParams,
    SequenceParams,
    StopArmParams,
    named_pose_fields,
)
from mmpa_bt.task.taskfile import load_task, validate_task


def test_kinds_and_their_child_keys() -> None:
    assert NodeKind.COMPOSITE.child_key == "children"
    assert NodeKind.DECORATOR.child_key == "child"
    assert NodeKind.LEAF.child_key is None


def test_defaults_match_the_design() -> None:
    ipe = IPEParams()
    assert (ipe.alpha.translation_m, ipe.alpha.rotation_deg, ipe.timeout_s) == (0.002, 0.5, 60.0)
    assert NavigateParams().timeout_s == 120.0
    assert PlanAndExecuteParams().speed_scale == 0.5
    assert PlanAndExecuteParams().timeout_s == 300.0
    assert StopArmParams().timeout_s == 5.0
    assert MoveNamedParams(pose="stow").timeout_s == 60.0


@pytest.mark.parametrize(
    ("model", "data"),
    [
        (RetryParams, {}),
        (RetryParams, {"attempts": 0}),
        (RetryParams, {"attempts": "3"}),
        (MoveNamedParams, {"pose": ""}),
        (MoveNamedParams, {"pose": "stow", "speed_scale": 0.0}),
        (IPEParams, {"alpha": {"translation_m": 0.0}}),
        (IPEParams, {"timeout_s": float("nan")}),
        (IPEParams, {"alpha": {"translation_m": 0.002, "rotation_rad": 0.01}}),
    ],
)
def test_invalid_parameters_are_rejected(model: type[NodeParams], data: dict) -> None:
    with pytest.raises(ValidationError):
        model.model_validate(data)


def test_named_pose_fields() -> None:
    assert named_pose_fields(MoveNamedParams) == ["pose"]
    assert named_pose_fields(IPEParams) == []


def test_describe_summarises_the_key_parameters() -> None:
    assert RetryParams(attempts=5).describe() == "x5"
    assert NavigateParams(timeout_s=30.5).describe() == "timeout 30.5 s"
    assert IPEParams(search_yaw_deg=[]).describe() == "alpha 2.0 mm / 0.5 deg, timeout 60 s"
    assert PlanAndExecuteParams().describe() == "speed 0.5, timeout 300 s"
    assert MoveNamedParams(pose="stow").describe() == "pose stow, speed 0.5, timeout 60 s"
    assert SequenceParams(name="x").describe() == FailParams().describe() == ""


def test_default_describe_lists_what_differs_from_the_defaults() -> None:
    class WaitParams(NodeParams):
        duration_s: float = Field(gt=0)
        jitter_s: float = 0.0
        label: str = "w"

    assert WaitParams(duration_s=2.0, name="n").describe() == "duration_s 2.0"
    assert WaitParams(duration_s=2.0, label="x").describe() == "duration_s 2.0, label x"


def test_a_new_node_type_is_validated_with_its_model(tmp_path: Path) -> None:
    class WaitParams(NodeParams):
        duration_s: float = Field(gt=0)

        def describe(self) -> str:
            return f"{self.duration_s:g} s"

    wait = NodeType("wait", NodeKind.LEAF, WaitParams)
    assert wait.param_names == ["name", "duration_s"]
    path = tmp_path / "t.yaml"
    path.write_text("version: 1\ntask: t\nbundle: b\ntree:\n  wait: {duratoin_s: 1}\n")
    (problem,) = validate_task(path, require_bundle=False, node_types={"wait": wait})
    assert (problem.line, problem.col) == (5, 10)
    assert problem.message == "unknown parameter 'duratoin_s' for 'wait'; did you mean 'duration_s'?"
    path.write_text("version: 1\ntask: t\nbundle: b\ntree:\n  wait: {duration_s: 2}\n")
    spec = load_task(path, require_bundle=False, node_types={"wait": wait})
    assert spec.tree.params.duration_s == 2.0  # type: ignore[attr-defined]
    assert (spec.tree.kind, spec.tree.params.describe()) == (NodeKind.LEAF, "2 s")


def test_node_type_refuses_bad_declarations() -> None:
    class ChildParams(NodeParams):
        child: int = 1

    assert NodeType("odd", "leaf", NodeParams).kind is NodeKind.LEAF  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="lower_snake_case"):
        NodeType("Wait", NodeKind.LEAF, NodeParams)
    with pytest.raises(ValueError, match="lower_snake_case"):
        NodeType("class", NodeKind.LEAF, NodeParams)
    with pytest.raises(ValueError, match="structural"):
        NodeType("odd", NodeKind.LEAF, ChildParams)
    with pytest.raises(ValueError, match="derive from NodeParams"):
        NodeType("odd", NodeKind.LEAF, dict)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        NodeType("odd", "branch", NodeParams)  # type: ignore[arg-type]
