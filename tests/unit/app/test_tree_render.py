"""Drawing a task tree from its spec: ASCII (``mmpa show``) and Graphviz DOT."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from mmpa_bt.app.tree import NODE_TYPES, node_label, render_ascii, render_dot
from mmpa_bt.task.taskfile import TaskSpec, load_task
from tests.paths import REPO

EXAMPLE = REPO / "tasks" / "open_valve.yaml"


@pytest.fixture()
def spec() -> TaskSpec:
    return load_task(EXAMPLE, require_bundle=False, node_types=NODE_TYPES)


def test_ascii_draws_every_node_with_its_key_parameters(spec: TaskSpec) -> None:
    text = render_ascii(spec)
    assert text == (
        'selector  "do_or_recover"\n'
        '├── sequence  "open_valve"\n'
        "│   ├── navigate  timeout 120 s\n"
        "│   ├── retry  x5\n"
        "│   │   └── ipe  alpha 2.0 mm / 0.5 deg, search +25/-25 deg, timeout 60 s\n"
        "│   ├── adapt_path\n"
        "│   └── plan_and_execute  speed 0.5, timeout 300 s\n"
        '└── sequence  "recover"\n'
        "    ├── stop_arm  timeout 5 s\n"
        "    ├── move_named  pose stow, speed 0.5, timeout 60 s\n"
        "    └── fail\n"
    )
    lines = text.splitlines()
    assert len(lines) == len(list(spec.nodes()))
    for node, line in zip(spec.nodes(), lines):
        assert line.endswith(node_label(node))


def test_ascii_of_a_subtree(spec: TaskSpec) -> None:
    recover = spec.tree.children[1]
    assert render_ascii(recover).splitlines()[0] == 'sequence  "recover"'
    assert len(render_ascii(recover).splitlines()) == 4


def _parse_dot(text: str) -> tuple[dict[str, str], list[tuple[str, str]]]:
    """Minimal DOT checks: one digraph, balanced braces/quotes; returns nodes and edges."""
    assert text.startswith("digraph ")
    depth = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
            assert depth >= 0
    assert depth == 0 and not in_string
    body = text[text.index("{") + 1 : text.rindex("}")]
    nodes: dict[str, str] = {}
    edges: list[tuple[str, str]] = []
    for statement in body.strip().splitlines():
        statement = statement.strip()
        assert statement.endswith(";"), statement
        if m := re.fullmatch(r'(n\d+) -> (n\d+);', statement):
            edges.append((m.group(1), m.group(2)))
        elif m := re.fullmatch(r'(n\d+) \[label="((?:[^"\\]|\\.)*)", shape=(\w+), '
                               r'fillcolor="#[0-9a-f]{6}"\];', statement):
            assert m.group(1) not in nodes
            nodes[m.group(1)] = m.group(2)
        else:
            assert re.fullmatch(r"(graph|node|edge) \[.*\];", statement), statement
    return nodes, edges


def test_dot_is_valid_and_has_every_node_and_edge(spec: TaskSpec) -> None:
    text = render_dot(spec)
    nodes, edges = _parse_dot(text)
    spec_nodes = list(spec.nodes())
    assert len(nodes) == len(spec_nodes) == 11
    assert len(edges) == len(spec_nodes) - 1  # a tree
    for a, b in edges:
        assert a in nodes and b in nodes
    assert len({b for _, b in edges}) == len(edges)  # every node has one parent
    roots = set(nodes) - {b for _, b in edges}
    assert roots == {"n0"}
    labels = [nodes[f"n{i}"] for i in range(len(spec_nodes))]
    for node, label in zip(spec_nodes, labels):
        assert label.split("\\n")[0] == node.type
        if node.params.name:
            assert label.split("\\n")[1] == node.params.name
    assert "retry\\nx5" in labels
    assert "ipe\\nalpha 2.0 mm / 0.5 deg, search +25/-25 deg, timeout 60 s" in labels
    # children keep their order: edges of the root are n0->n1 (open_valve), n0->n7 (recover)
    assert [b for a, b in edges if a == "n0"] == ["n1", "n7"]
    assert "shape=octagon" in text and "shape=box" in text and "shape=hexagon" in text


@pytest.mark.filterwarnings("ignore")  # pyparsing deprecations inside pydot
def test_dot_parses_with_pydot(spec: TaskSpec) -> None:
    pydot = pytest.importorskip("pydot")  # a py_trees dependency
    (graph,) = pydot.graph_from_dot_data(render_dot(spec))
    names = {n.get_name() for n in graph.get_nodes()} - {"graph", "node", "edge"}
    assert len(names) == 11
    assert len(graph.get_edges()) == 10


def test_dot_escapes_quotes_in_names(tmp_path: Path) -> None:
    path = tmp_path / "t.yaml"
    path.write_text('version: 1\ntask: t\nbundle: b\ntree:\n  fail: {name: \'say "hi" \\ bye\'}\n')
    spec = load_task(path, require_bundle=False, node_types=NODE_TYPES)
    nodes, _ = _parse_dot(render_dot(spec))
    assert nodes == {"n0": 'fail\\nsay \\"hi\\" \\\\ bye'}
