"""Spec -> py_trees tree: default builders (real behaviours on fakes) and custom builders."""

from __future__ import annotations


import numpy as np
import py_trees
import pytest
from py_trees.common import Status

from behaviors import blackboard
from behaviors.adapt_path import AdaptPath
from behaviors.context import RobotContext
from behaviors.ipe import IPEIteration
from behaviors.navigate import Navigate
from behaviors.plan_and_execute import PlanAndExecute
from behaviors.retry import ReasonAwareRetry
from behaviors.safety import Fail, MoveNamed, StopArm
from mmpa_bt.kinematics import UR5E
from mmpa_bt.task.nodes import NavigateParams, NodeKind
from mmpa_bt.planning import JointLimits
from mmpa_bt.task.taskfile import NodeSpec, TaskSpec, load_task
from mmpa_bt.app.tree import BUILDERS, TreeBuildError, build_tree, register_builder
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
    return load_task(EXAMPLE, require_bundle=False)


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
    from mmpa_bt.task.nodes import NODE_TYPES

    assert set(BUILDERS) == set(NODE_TYPES)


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
        f"{EXAMPLE}:15:19: no builder for node type 'ipe'",
        f"{EXAMPLE}:23:15: no builder for node type 'fail'",
    ]


def test_builder_must_return_a_behaviour(spec: TaskSpec) -> None:
    table = builders_with(lambda node, ctx, children: "not a behaviour")
    with pytest.raises(TypeError, match="builder of 'navigate' returned str"):
        build_tree(spec, None, builders=table)


def test_register_builder_replaces_and_checks_the_type(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("mmpa_bt.app.tree.BUILDERS", dict(BUILDERS))
    from mmpa_bt.app import tree

    register_builder("navigate", lambda node, ctx, children: py_trees.behaviours.Success("nav"))
    node = NodeSpec("navigate", NodeKind.LEAF, NavigateParams(), (), pos=None)  # type: ignore[arg-type]
    assert build_tree(node, None).name == "nav"
    assert tree.BUILDERS is not BUILDERS
    with pytest.raises(ValueError, match="unknown node type 'warp'"):
        register_builder("warp", lambda node, ctx, children: None)
