"""The application's node types, validated task spec -> py_trees tree, and drawings of the spec.

Every node type is declared once, on what builds it: a leaf on its behaviour class
(``Navigate.NODE = NodeType("navigate", NodeKind.LEAF, NavigateParams)``), ``retry`` on
``behaviors.retry.ReasonAwareRetry``, ``sequence`` and ``selector`` here. The registry is
collected from those declarations: ``NODE_TYPES`` (name -> :class:`NodeType`, what
``mmpa validate``, ``mmpa show`` and the runner hand to ``load_task(path, node_types=...)``)
and ``BUILDERS`` (name -> builder), filled together by :func:`register_node` and
:func:`register_behaviour` (a new node type: declare it on its class, register the class).

A *builder* turns one :class:`~mmpa_bt.task.taskfile.NodeSpec` (with its already built
children) into a py_trees behaviour:

- ``sequence`` -> ``py_trees.composites.Sequence(name, memory=True)``: a running child is
  resumed, finished children are not re-ticked.
- ``selector`` -> ``py_trees.composites.Selector(name, memory=True)``: the recovery branch
  runs only after the first branch has failed, and is not re-entered while it runs.
- ``retry`` -> ``behaviors.retry.ReasonAwareRetry(name, child, attempts, on_event=ctx.emit)``.
- leaves -> ``Cls(name=..., ctx=..., params=...)`` of the behaviour class (``navigate`` ->
  ``Navigate``, ``ipe`` -> ``IPEIteration``, ``adapt_path`` -> ``AdaptPath``,
  ``plan_and_execute`` -> ``PlanAndExecute``, ``stop_arm`` / ``move_named`` / ``fail`` ->
  ``behaviors.safety.StopArm`` / ``MoveNamed`` / ``Fail``).

A node's py_trees name is its ``name`` parameter, else its type (names need not be
unique). The renderers draw from the spec alone (labels: ``NodeParams.describe()``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import py_trees

from behaviors.adapt_path import AdaptPath
from behaviors.ipe import IPEIteration
from behaviors.navigate import Navigate
from behaviors.plan_and_execute import PlanAndExecute
from behaviors.retry import ReasonAwareRetry
from behaviors.safety import Fail, MoveNamed, StopArm
from mmpa_bt.errors import TaskDefinitionError
from mmpa_bt.task.nodes import NodeKind, NodeType, SelectorParams, SequenceParams
from mmpa_bt.task.taskfile import NodeSpec, TaskSpec

#: ``builder(spec, ctx, children) -> behaviour``; ``children`` are already built, in order.
Builder = Callable[[NodeSpec, Any, "list[py_trees.behaviour.Behaviour]"], py_trees.behaviour.Behaviour]


class TreeBuildError(TaskDefinitionError):
    """The spec cannot be built (e.g. a node type without a builder); lists every node."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


# --------------------------------------------------------------------------- builders

SEQUENCE = NodeType("sequence", NodeKind.COMPOSITE, SequenceParams)
SELECTOR = NodeType("selector", NodeKind.COMPOSITE, SelectorParams)


def build_sequence(spec: NodeSpec, ctx: Any, children: list) -> py_trees.behaviour.Behaviour:
    return py_trees.composites.Sequence(name=spec.name, memory=True, children=children)


def build_selector(spec: NodeSpec, ctx: Any, children: list) -> py_trees.behaviour.Behaviour:
    return py_trees.composites.Selector(name=spec.name, memory=True, children=children)


def build_retry(spec: NodeSpec, ctx: Any, children: list) -> py_trees.behaviour.Behaviour:
    (child,) = children
    return ReasonAwareRetry(name=spec.name, child=child,
                            attempts=spec.params.attempts,  # type: ignore[attr-defined]
                            on_event=ctx.emit)


def leaf_builder(cls: type[py_trees.behaviour.Behaviour]) -> Builder:
    """Builder for a leaf behaviour class: ``cls(name=, ctx=, params=)``."""

    def build(spec: NodeSpec, ctx: Any, children: list) -> py_trees.behaviour.Behaviour:
        return cls(name=spec.name, ctx=ctx, params=spec.params)  # type: ignore[call-arg]

    build.__name__ = f"build_{cls.__name__}"
    build.__qualname__ = build.__name__
    return build


# -------------------------------------------------------------------------- registry

#: The node types a task tree may use, in registration order ("known: ..." lists them so).
NODE_TYPES: dict[str, NodeType] = {}
#: The builder of every node type in ``NODE_TYPES`` (same keys).
BUILDERS: dict[str, Builder] = {}


def register_node(node_type: NodeType, builder: Builder, *, replace: bool = False) -> NodeType:
    """Add ``node_type`` and its ``builder`` to the registry; returns ``node_type``.

    Raises ValueError when the name is taken (unless ``replace``).
    """
    if not isinstance(node_type, NodeType):
        raise ValueError(f"expected a NodeType, got {type(node_type).__name__}")
    if node_type.name in NODE_TYPES and not replace:
        raise ValueError(f"node type {node_type.name!r} is already registered")
    NODE_TYPES[node_type.name] = node_type
    BUILDERS[node_type.name] = builder
    return node_type


def register_behaviour(
    cls: type[py_trees.behaviour.Behaviour], builder: Builder | None = None, *, replace: bool = False
) -> NodeType:
    """Register the node type declared on behaviour class ``cls`` (its ``NODE``).

    A leaf is built as ``cls(name=, ctx=, params=)`` unless ``builder`` is given; a
    composite or decorator needs its ``builder`` (it takes children). Raises ValueError
    when ``cls`` declares no node type, a non-leaf comes without a builder, or the name
    is taken (unless ``replace``).
    """
    node_type = getattr(cls, "NODE", None)
    if not isinstance(node_type, NodeType):
        raise ValueError(f"{cls.__name__} declares no node type: give it NODE = NodeType(...)")
    if builder is None:
        if node_type.kind is not NodeKind.LEAF:
            raise ValueError(f"node type {node_type.name!r} is a {node_type.kind.value}: "
                             "register it with its builder")
        builder = leaf_builder(cls)
    return register_node(node_type, builder, replace=replace)


register_node(SEQUENCE, build_sequence)
register_node(SELECTOR, build_selector)
register_behaviour(ReasonAwareRetry, build_retry)
for _cls in (Navigate, IPEIteration, AdaptPath, PlanAndExecute, StopArm, MoveNamed, Fail):
    register_behaviour(_cls)
del _cls


# ----------------------------------------------------------------------------- build


def build_tree(
    spec: TaskSpec | NodeSpec, ctx: Any, builders: Mapping[str, Builder] | None = None
) -> py_trees.behaviour.Behaviour:
    """Build the py_trees tree of ``spec`` for the robot context ``ctx``; returns the root.

    ``builders`` overrides ``BUILDERS`` (tests, other robots). Every node is checked to
    have a builder before anything is built; raises :class:`TreeBuildError` otherwise.
    """
    table = BUILDERS if builders is None else builders
    root = spec.tree if isinstance(spec, TaskSpec) else spec
    missing = [f"{node.pos}: no builder for node type '{node.type}'"
               for node in root.walk() if node.type not in table]
    if missing:
        raise TreeBuildError(missing)

    def build(node: NodeSpec) -> py_trees.behaviour.Behaviour:
        children = [build(child) for child in node.children]
        behaviour = table[node.type](node, ctx, children)
        if not isinstance(behaviour, py_trees.behaviour.Behaviour):
            raise TypeError(f"{node.pos}: builder of '{node.type}' returned "
                            f"{type(behaviour).__name__}, not a py_trees Behaviour")
        return behaviour

    return build(root)


# -------------------------------------------------------------------------- rendering


def node_label(node: NodeSpec) -> str:
    """One-line description: type, quoted name if given, key parameters."""
    parts = [node.type]
    if node.params.name:
        parts.append(f'"{node.params.name}"')
    details = node.params.describe()
    if details:
        parts.append(details)
    return "  ".join(parts)


def render_ascii(spec: TaskSpec | NodeSpec) -> str:
    """The tree drawn with box-drawing characters, one node per line (ends with a newline).

    ``retry x5`` shows the attempt bound (beta), ``ipe alpha 2.0 mm / 0.5 deg`` alpha.
    """
    root = spec.tree if isinstance(spec, TaskSpec) else spec
    lines = [node_label(root)]

    def add_children(node: NodeSpec, prefix: str) -> None:
        for i, child in enumerate(node.children):
            last = i == len(node.children) - 1
            lines.append(prefix + ("└── " if last else "├── ") + node_label(child))
            add_children(child, prefix + ("    " if last else "│   "))

    add_children(root, "")
    return "\n".join(lines) + "\n"


_DOT_STYLE: dict[str, tuple[str, str]] = {  # node type -> (shape, fill colour)
    "sequence": ("box", "#ffcc80"),
    "selector": ("octagon", "#80deea"),
}
_DOT_KIND_STYLE: dict[NodeKind, tuple[str, str]] = {
    NodeKind.COMPOSITE: ("box", "#ffe0b2"),
    NodeKind.DECORATOR: ("hexagon", "#e1bee7"),
    NodeKind.LEAF: ("ellipse", "#e0e0e0"),
}


def _dot_quote(text: str) -> str:
    """A DOT double-quoted string; ``\\n`` in ``text`` becomes a centred line break."""
    escaped = text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
    return f'"{escaped}"'


def render_dot(spec: TaskSpec | NodeSpec) -> str:
    """The tree as a Graphviz ``digraph`` (nodes ``n0``, ``n1``, ... in file order).

    Shapes: sequence box, selector octagon, other composites box, decorators hexagon,
    leaves ellipse. Labels: type, name (if given), key parameters, one per line.
    """
    root = spec.tree if isinstance(spec, TaskSpec) else spec
    title = spec.task if isinstance(spec, TaskSpec) else root.name
    out = [
        f"digraph {_dot_quote(title)} {{",
        f"  graph [rankdir=TB, ordering=out, label={_dot_quote(title)}, labelloc=t, "
        'fontname="Helvetica"];',
        '  node [fontname="Helvetica", fontsize=11, style=filled];',
        "  edge [arrowsize=0.7];",
    ]
    edges: list[str] = []
    counter = 0

    def emit(node: NodeSpec) -> str:
        nonlocal counter
        node_id = f"n{counter}"
        counter += 1
        shape, fill = _DOT_STYLE.get(node.type, _DOT_KIND_STYLE[node.kind])
        label_lines = [node.type]
        if node.params.name:
            label_lines.append(node.params.name)
        details = node.params.describe()
        if details:
            label_lines.append(details)
        out.append(f"  {node_id} [label={_dot_quote(chr(10).join(label_lines))}, "
                   f'shape={shape}, fillcolor="{fill}"];')
        child_ids = [emit(child) for child in node.children]
        edges.extend(f"  {node_id} -> {child_id};" for child_id in child_ids)
        return node_id

    emit(root)
    # edges after all nodes, each parent's in child order (ordering=out keeps it)
    edges.sort(key=lambda e: int(e.split()[0][1:]))
    out.extend(edges)
    out.append("}")
    return "\n".join(out) + "\n"
