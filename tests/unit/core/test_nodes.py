"""Node-type registry and parameter schemas (pure pydantic)."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import Field, ValidationError

from mmpa_bt.task import nodes
from mmpa_bt.task.nodes import (
    NODE_TYPES,
    IPEParams,
    MoveNamedParams,
    NodeKind,
    NodeParams,
    RetryParams,
    named_pose_fields,
    register_node,
)
from mmpa_bt.task.taskfile import load_task, validate_task


@pytest.fixture()
def registry(monkeypatch: pytest.MonkeyPatch) -> dict:
    """A copy of the registry for this test; the real one is restored afterwards."""
    copy = dict(NODE_TYPES)
    monkeypatch.setattr(nodes, "NODE_TYPES", copy)
    import mmpa_bt.task.taskfile as taskfile

    monkeypatch.setattr(taskfile, "NODE_TYPES", copy)
    return copy


def test_builtin_types_and_kinds() -> None:
    kinds = {name: t.kind for name, t in NODE_TYPES.items()}
    assert kinds == {
        "sequence": NodeKind.COMPOSITE, "selector": NodeKind.COMPOSITE,
        "retry": NodeKind.DECORATOR,
        "navigate": NodeKind.LEAF, "ipe": NodeKind.LEAF, "adapt_path": NodeKind.LEAF,
        "plan_and_execute": NodeKind.LEAF, "stop_arm": NodeKind.LEAF,
        "move_named": NodeKind.LEAF, "fail": NodeKind.LEAF,
    }
    assert NodeKind.COMPOSITE.child_key == "children"
    assert NodeKind.DECORATOR.child_key == "child"
    assert NodeKind.LEAF.child_key is None


def test_defaults_match_the_design() -> None:
    ipe = IPEParams()
    assert (ipe.alpha.translation_m, ipe.alpha.rotation_deg, ipe.timeout_s) == (0.002, 0.5, 60.0)
    assert NODE_TYPES["navigate"].params_model().timeout_s == 120.0
    assert NODE_TYPES["plan_and_execute"].params_model().speed_scale == 0.5
    assert NODE_TYPES["plan_and_execute"].params_model().timeout_s == 300.0
    assert NODE_TYPES["stop_arm"].params_model().timeout_s == 5.0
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


def test_register_a_new_leaf_in_one_call(registry: dict, tmp_path: Path) -> None:
    class WaitParams(NodeParams):
        duration_s: float = Field(gt=0)

    node_type = register_node("wait", "leaf", WaitParams,
                              describe=lambda p: f"{p.duration_s:g} s")
    assert registry["wait"] is node_type and node_type.param_names == ["name", "duration_s"]
    path = tmp_path / "t.yaml"
    path.write_text("version: 1\ntask: t\nbundle: b\ntree:\n  wait: {duratoin_s: 1}\n")
    (problem,) = validate_task(path, require_bundle=False)
    assert (problem.line, problem.col) == (5, 10)
    assert problem.message == "unknown parameter 'duratoin_s' for 'wait'; did you mean 'duration_s'?"
    path.write_text("version: 1\ntask: t\nbundle: b\ntree:\n  wait: {duration_s: 2}\n")
    spec = load_task(path, require_bundle=False)
    assert spec.tree.params.duration_s == 2.0
    assert node_type.describe_params(spec.tree.params) == "2 s"


@pytest.mark.usefixtures("registry")
def test_register_node_refuses_bad_registrations() -> None:
    class ChildParams(NodeParams):
        child: int = 1

    with pytest.raises(ValueError, match="already registered"):
        register_node("navigate", NodeKind.LEAF, NODE_TYPES["navigate"].params_model)
    with pytest.raises(ValueError, match="lower_snake_case"):
        register_node("Wait", NodeKind.LEAF, NodeParams)
    with pytest.raises(ValueError, match="structural"):
        register_node("odd", NodeKind.LEAF, ChildParams)
    with pytest.raises(ValueError, match="derive from NodeParams"):
        register_node("odd", NodeKind.LEAF, dict)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        register_node("odd", "branch", NodeParams)
