"""Validated task spec -> py_trees tree, and drawings of the spec (ASCII, Graphviz DOT).

A *builder* turns one :class:`~mmpa_bt.task.taskfile.NodeSpec` (with its already built
children) into a py_trees behaviour. ``BUILDERS`` maps every registered node type to
its builder; :func:`register_builder` adds or replaces one. The defaults:

- ``sequence`` -> ``py_trees.composites.Sequence(name, memory=True)``: a running child is
  resumed, finished children are not re-ticked.
- ``selector`` -> ``py_trees.composites.Selector(name, memory=True)``: the recovery branch
  runs only after the first branch has failed, and is not re-entered while it runs.
- ``retry`` -> ``behaviors.retry.ReasonAwareRetry(name, child, attempts, on_event=ctx.emit)``.
- leaves -> ``Cls(name=..., ctx=..., params=...)`` from ``behaviors.*`` (``navigate`` ->
  ``Navigate``, ``ipe`` -> ``IPEIteration``, ``adapt_path`` -> ``AdaptPath``,
  ``plan_and_execute`` -> ``PlanAndExecute``, ``stop_arm`` / ``move_named`` / ``fail`` ->
  ``behaviors.safety.StopArm`` / ``MoveNamed`` / ``Fail``).

A node's py_trees name is its ``name`` parameter, else its type (names need not be
unique). Behaviour modules and py_trees are imported only when a tree is built, so the
renderers (``mmpa show``) need neither.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any, Callable, Mapping

from mmpa_bt.task.nodes import NODE_TYPES, NodeKind
from mmpa_bt.task.taskfile import NodeSpec, TaskSpec

if TYPE_CHECKING:
    import py_trees

#: ``builder(spec, ctx, children) -> behaviour``; ``children`` are already built, in order.
Builder = Callable[[NodeSpec, Any, "list[py_trees.behaviour.Behaviour]"], "py_trees.behaviour.Behaviour"]


class TreeBuildError(Exception):
    """The spec cannot be built (e.g. a node type without a builder); lists every node."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


# --------------------------------------------------------------------------- builders


def build_sequence(spec: NodeSpec, ctx: Any, children: list) -> "py_trees.behaviour.Behaviour":
    import py_trees

    return py_trees.composites.Sequence(name=spec.name, memory=True, children=children)


def build_selector(spec: NodeSpec, ctx: Any, children: list) -> "py_trees.behaviour.Behaviour":
    import py_trees

    return py_trees.composites.Selector(name=spec.name, memory=True, children=children)


def build_retry(spec: NodeSpec, ctx: Any, children: list) -> "py_trees.behaviour.Behaviour":
    from behaviors.retry import ReasonAwareRetry

    (child,) = children
    return ReasonAwareRetry(name=spec.name, child=child,
                            attempts=spec.params.attempts,  # type: ignore[attr-defined]
                            on_event=ctx.emit)


def leaf_builder(module: str, class_name: str) -> Builder:
    """Builder for a leaf behaviour ``module.class_name(name=, ctx=, params=)`` (lazy import)."""

    def build(spec: NodeSpec, ctx: Any, children: list) -> "py_trees.behaviour.Behaviour":
        cls = getattr(importlib.import_module(module), class_name)
        return cls(name=spec.name, ctx=ctx, params=spec.params)

    build.__name__ = f"build_{class_name}"
    build.__qualname__ = build.__name__
    return build


BUILDERS: dict[str, Builder] = {
    "sequence": build_sequence,
    "selector": build_selector,
    "retry": build_retry,
    "navigate": leaf_builder("behaviors.navigate", "Navigate"),
    "ipe": leaf_builder("behaviors.ipe", "IPEIteration"),
    "adapt_path": leaf_builder("behaviors.adapt_path", "AdaptPath"),
    "plan_and_execute": leaf_builder("behaviors.plan_and_execute", "PlanAndExecute"),
    "stop_arm": leaf_builder("behaviors.safety", "StopArm"),
    "move_named": leaf_builder("behaviors.safety", "MoveNamed"),
    "fail": leaf_builder("behaviors.safety", "Fail"),
}


def register_builder(node_type: str, builder: Builder) -> None:
    """Use ``builder`` for ``node_type`` (which must be registered in ``mmpa_bt.task.nodes``)."""
    if node_type not in NODE_TYPES:
        raise ValueError(f"unknown node type {node_type!r}: register it with "
                         "mmpa_bt.task.nodes.register_node first")
    BUILDERS[node_type] = builder


def build_tree(
    spec: TaskSpec | NodeSpec, ctx: Any, builders: Mapping[str, Builder] | None = None
) -> "py_trees.behaviour.Behaviour":
    """Build the py_trees tree of ``spec`` for the robot context ``ctx``; returns the root.

    ``builders`` overrides ``BUILDERS`` (tests, other robots). Every node is checked to
    have a builder before anything is built; raises :class:`TreeBuildError` otherwise.
    """
    import py_trees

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
    details = node.node_type.describe_params(node.params)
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
        details = node.node_type.describe_params(node.params)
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
