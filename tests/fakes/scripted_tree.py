"""The example task's tree with scripted leaves: every leaf returns the status a test sets."""

from __future__ import annotations

import py_trees
from py_trees.common import Status

from mmpa_bt.app.tree import NODE_TYPES, build_selector, build_sequence, build_tree
from mmpa_bt.task.taskfile import TaskSpec, load_task
from tests.paths import EXAMPLE_TASK


class Scripted(py_trees.behaviour.Behaviour):
    """A leaf whose next status is ``self.next`` (RUNNING until told otherwise)."""

    def __init__(self, name: str):
        super().__init__(name)
        self.next = Status.RUNNING

    def update(self) -> Status:
        return self.next


def scripted_tree() -> tuple[TaskSpec, py_trees.behaviour.Behaviour, dict[str, Scripted]]:
    """(spec, root, leaves by type) of the example task, retry as a pass-through decorator."""
    spec = load_task(EXAMPLE_TASK, require_bundle=False, node_types=NODE_TYPES)
    leaves: dict[str, Scripted] = {}

    def leaf(node, ctx, children):
        leaves[node.type] = Scripted(node.name)
        return leaves[node.type]

    table = {t: leaf for t in NODE_TYPES}
    table.update({"sequence": build_sequence, "selector": build_selector,
                  "retry": lambda node, ctx, children: py_trees.decorators.PassThrough(name=node.name, child=children[0])})
    return spec, build_tree(spec, None, builders=table), leaves
