"""Spec -> py_trees tree: the registry collected from the behaviour classes, default builders
(real behaviours on fakes) and custom builders."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import py_trees
import pytest
from py_trees.common import Status
from pydantic import Field

from behaviors import blackboard
from behaviors.adapt_path import AdaptPath
from behaviors.context import RobotContext
from behaviors.ipe import IPEIteration
from behaviors.navigate import Navigate
from behaviors.plan_and_execute import PlanAndExecute
from behaviors.retry import ReasonAwareRetry
from behaviors.robot_behaviour import RobotBehaviour
from behaviors.safety import Fail, MoveNamed, StopArm
from mmpa_bt.app.tree import (
    BUILDERS,
    NODE_TYPES,
    SELECTOR,
    SEQUENCE,
    TreeBuildError,
    build_tree,
    register_behaviour,
    register_node,
    render_ascii,
)
from mmpa_bt.kinematics import UR5E
from mmpa_bt.planning import JointLimits
from mmpa_bt.task.nodes import NavigateParams, NodeKind, NodeParams, NodeType
from mmpa_bt.task.taskfile import NodeSpec, TaskSpec, load_task, validate_task
from tests.fakes.fake_arm import HOME_Q, FakeArm
from tests.fakes.fake_base import FakeBase
from tests.fakes.fake_camera import FakeCamera
from tests.paths import REPO

EXAMPLE = REPO / "tasks" / "open_valve.yaml"


@pytest.fixture(autouse=True)
def fresh_blackboard():
    py_trees.blackboard.Blackboard.clear()
    blackboard.init_blackboard()
    yield
    py_trees.blackboard.Blackboard.clear()


@pytest.fixture()
def spec() -> TaskSpec:
    return load_task(EXAMPLE, require_bundle=False, node_types=NODE_TYPES)


@pytest.fixture()
def registry():
    """The registry as it is; whatever a test registers is removed afterwards."""
    saved = dict(NODE_TYPES), dict(BUILDERS)
    yield
    for table, before in zip((NODE_TYPES, BUILDERS), saved):
        table.clear()
        table.update(before)


def make_context(named_poses: dict[str, np.ndarray] | None = None) -> RobotContext:
    """A context on the fakes. Building reads no bundle, so none is given."""
    return RobotContext(
        arm=FakeArm(),
        camera=FakeCamera(),
        base=FakeBase(),
        kinematics=UR5E,
        bundle=None,  # type: ignore[arg-type]  # not read while building
        T_tcp_camera=np.eye(4),
        named_poses={"stow": HOME_Q} if named_poses is None else named_poses,
        limits=JointLimits.ur5e(),
    )


def shape(b: py_trees.behaviour.Behaviour) -> tuple:
    return (type(b).__name__, b.name, tuple(shape(c) for c in b.children))


def test_default_builders_build_the_example_with_real_behaviours(spec: TaskSpec) -> None:
    ctx = make_context()
    root = build_tree(spec, ctx)
    assert shape(root) == (
        "Selector", "do_or_recover", (
            ("Sequence", "open_valve", (
                ("Navigate", "navigate", ()),
                ("ReasonAwareRetry", "retry", (("IPEIteration", "ipe", ()),)),
                ("AdaptPath", "adapt_path", ()),
                ("PlanAndExecute", "plan_and_execute", ()),
            )),
            ("Sequence", "recover", (
                ("StopArm", "stop_arm", ()),
                ("MoveNamed", "move_named", ()),
                ("Fail", "fail", ()),
            )),
        ),
    )
    assert root.memory is True
    do_branch, recover = root.children
    assert do_branch.memory is True and recover.memory is True
    navigate, retry, adapt, plan = do_branch.children
    assert isinstance(navigate, Navigate) and navigate.ctx is ctx
    assert navigate.params is spec.tree.children[0].children[0].params
    assert isinstance(retry, ReasonAwareRetry) and retry.attempts == 5
    assert isinstance(retry.decorated, IPEIteration)
    assert retry.decorated.params.alpha.translation_m == 0.002
    assert isinstance(adapt, AdaptPath) and isinstance(plan, PlanAndExecute)
    assert plan.params.speed_scale == 0.5
    stop, move, fail = recover.children
    assert isinstance(stop, StopArm) and isinstance(move, MoveNamed) and isinstance(fail, Fail)
    np.testing.assert_allclose(move.q_target, HOME_Q)


def test_unknown_named_pose_is_a_build_error(spec: TaskSpec) -> None:
    # validate_task(named_poses=...) catches this earlier; the behaviour refuses too
    with pytest.raises(ValueError, match="stow"):
        build_tree(spec, make_context(named_poses={"home": HOME_Q}))


def test_every_node_type_has_a_default_builder() -> None:
    assert list(BUILDERS) == list(NODE_TYPES)


def test_node_types_are_collected_from_their_declarations() -> None:
    declared = {"sequence": SEQUENCE, "selector": SELECTOR, "retry": ReasonAwareRetry.NODE,
                "navigate": Navigate.NODE, "ipe": IPEIteration.NODE, "adapt_path": AdaptPath.NODE,
                "plan_and_execute": PlanAndExecute.NODE, "stop_arm": StopArm.NODE,
                "move_named": MoveNamed.NODE, "fail": Fail.NODE}
    assert NODE_TYPES == declared  # in this order: "known: ..." of the task file lists them so
    assert list(NODE_TYPES) == list(declared)
    assert {name: t.kind for name, t in NODE_TYPES.items()} == {
        "sequence": NodeKind.COMPOSITE, "selector": NodeKind.COMPOSITE,
        "retry": NodeKind.DECORATOR,
        "navigate": NodeKind.LEAF, "ipe": NodeKind.LEAF, "adapt_path": NodeKind.LEAF,
        "plan_and_execute": NodeKind.LEAF, "stop_arm": NodeKind.LEAF,
        "move_named": NodeKind.LEAF, "fail": NodeKind.LEAF,
    }
    assert all(t.name == name for name, t in NODE_TYPES.items())


def test_the_registry_imports_neither_open3d_nor_zenoh() -> None:
    code = ("import sys, mmpa_bt.app.tree; "
            "print(sorted({'open3d', 'zenoh', 'cv2'} & {m.split('.')[0] for m in sys.modules}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]"


# ---------------------------------------------------------------- custom builders


def scripted_leaf(script: dict[str, list[Status]], ticks: list[str]):
    """Leaf builder: a behaviour named like the node that returns its scripted statuses."""

    class Scripted(py_trees.behaviour.Behaviour):
        def __init__(self, name: str):
            super().__init__(name=name)
            self.queue = list(script.get(name, [Status.SUCCESS]))

        def update(self) -> Status:
            ticks.append(self.name)
            return self.queue.pop(0) if len(self.queue) > 1 else self.queue[0]

    return lambda node, ctx, children: Scripted(node.name)


def builders_with(leaf) -> dict:
    table = dict(BUILDERS)
    for name in ("navigate", "ipe", "adapt_path", "plan_and_execute", "stop_arm",
                 "move_named", "fail"):
        table[name] = leaf
    table["retry"] = lambda node, ctx, children: py_trees.decorators.Retry(
        name=node.name, child=children[0], num_failures=node.params.attempts)
    return table


def test_recover_branch_runs_only_after_the_first_branch_fails(spec: TaskSpec) -> None:
    ticks: list[str] = []
    script = {
        "navigate": [Status.RUNNING, Status.SUCCESS],
        "plan_and_execute": [Status.FAILURE],
        "fail": [Status.FAILURE],
    }
    root = build_tree(spec, None, builders=builders_with(scripted_leaf(script, ticks)))
    root.tick_once()
    assert root.status == Status.RUNNING and ticks == ["navigate"]
    root.tick_once()
    assert root.status == Status.FAILURE
    # memory: navigate resumed, nothing before it re-ticked; recover only after the failure
    assert ticks == ["navigate", "navigate", "ipe", "adapt_path", "plan_and_execute",
                     "stop_arm", "move_named", "fail"]


def test_running_recover_branch_is_not_reentered_from_the_start(spec: TaskSpec) -> None:
    ticks: list[str] = []
    script = {"navigate": [Status.FAILURE], "stop_arm": [Status.RUNNING, Status.SUCCESS]}
    root = build_tree(spec, None, builders=builders_with(scripted_leaf(script, ticks)))
    root.tick_once()
    root.tick_once()
    assert ticks == ["navigate", "stop_arm", "stop_arm", "move_named", "fail"]


def test_missing_builders_are_all_reported_before_building(spec: TaskSpec) -> None:
    built: list[str] = []
    table = {k: v for k, v in builders_with(lambda n, c, ch: built.append(n.type)
                                            or py_trees.behaviours.Success(n.name)).items()
             if k not in ("ipe", "fail")}
    with pytest.raises(TreeBuildError) as info:
        build_tree(spec, None, builders=table)
    assert built == []
    assert info.value.problems == [
        f"{EXAMPLE}:16:19: no builder for node type 'ipe'",
        f"{EXAMPLE}:24:15: no builder for node type 'fail'",
    ]


def test_builder_must_return_a_behaviour(spec: TaskSpec) -> None:
    table = builders_with(lambda node, ctx, children: "not a behaviour")
    with pytest.raises(TypeError, match="builder of 'navigate' returned str"):
        build_tree(spec, None, builders=table)


class WaitParams(NodeParams):
    """``wait``: succeeds after ``duration_s`` (s, on ``ctx.clock``)."""

    duration_s: float = Field(gt=0)

    def describe(self) -> str:
        return f"{self.duration_s:g} s"


class Wait(RobotBehaviour):
    """What an engineer adds: a behaviour class that declares its node type."""

    NODE = NodeType("wait", NodeKind.LEAF, WaitParams)
    params: WaitParams

    def initialise(self) -> None:
        self.begin(self.params.duration_s)

    def update(self) -> Status:
        return Status.SUCCESS if self.expired() else Status.RUNNING


@pytest.mark.usefixtures("registry")
def test_a_registered_behaviour_is_validated_built_and_shown(tmp_path: Path) -> None:
    assert register_behaviour(Wait) is Wait.NODE and NODE_TYPES["wait"] is Wait.NODE
    path = tmp_path / "t.yaml"
    path.write_text("version: 1\ntask: t\nbundle: b\ntree:\n  sequence:\n    children:\n"
                    "      - wait: {duration_s: 2}\n      - wait: {duratoin_s: 1}\n")
    (problem,) = validate_task(path, require_bundle=False, node_types=NODE_TYPES)
    assert str(problem) == (f"{path}:8:16: unknown parameter 'duratoin_s' for 'wait'; "
                            "did you mean 'duration_s'?")
    path.write_text("version: 1\ntask: t\nbundle: b\ntree:\n  sequence:\n    children:\n"
                    "      - wait: {duration_s: 2}\n      - fail\n")
    spec = load_task(path, require_bundle=False, node_types=NODE_TYPES)
    assert render_ascii(spec) == "sequence\n├── wait  2 s\n└── fail\n"
    now = [0.0]
    ctx = make_context()
    ctx.clock = lambda: now[0]
    root = build_tree(spec, ctx)
    wait, fail = root.children
    assert isinstance(wait, Wait) and isinstance(fail, Fail)
    assert wait.params is spec.tree.children[0].params
    root.tick_once()
    assert wait.status == Status.RUNNING
    now[0] = 2.5
    root.tick_once()
    assert wait.status == Status.SUCCESS and fail.status == Status.FAILURE


@pytest.mark.usefixtures("registry")
def test_register_refuses_duplicates_and_undeclared_classes() -> None:
    with pytest.raises(ValueError, match="'navigate' is already registered"):
        register_behaviour(Navigate)
    with pytest.raises(ValueError, match="'retry' is already registered"):
        register_node(ReasonAwareRetry.NODE, BUILDERS["retry"])
    with pytest.raises(ValueError, match="Scripted declares no node type"):
        register_behaviour(type("Scripted", (py_trees.behaviour.Behaviour,), {}))
    with pytest.raises(ValueError, match="expected a NodeType"):
        register_node("wait", lambda node, ctx, children: None)  # type: ignore[arg-type]

    class Twice(py_trees.decorators.Decorator):
        NODE = NodeType("twice", NodeKind.DECORATOR, NodeParams)

    with pytest.raises(ValueError, match="'twice' is a decorator: register it with its builder"):
        register_behaviour(Twice)
    assert "twice" not in NODE_TYPES and "wait" not in NODE_TYPES
    assert list(BUILDERS) == list(NODE_TYPES)


@pytest.mark.usefixtures("registry")
def test_register_node_replaces_a_builder_when_asked() -> None:
    register_node(Navigate.NODE, lambda node, ctx, children: py_trees.behaviours.Success("nav"),
                  replace=True)
    node = NodeSpec("navigate", NodeKind.LEAF, NavigateParams(), (), pos=None)  # type: ignore[arg-type]
    assert build_tree(node, None).name == "nav"
    assert NODE_TYPES["navigate"] is Navigate.NODE
