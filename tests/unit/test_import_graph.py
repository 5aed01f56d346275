"""The project's modules import each other without circles (DESIGN.md §2).

The graph is grimp's (the library behind import-linter): every import of ``mmpa_bt``,
``behaviors`` and ``drivers``, function-level ones included, ``if TYPE_CHECKING:`` ones
left out (they never run). A circle is a strongly connected component of more than one
module, found with Tarjan's algorithm.
"""

from __future__ import annotations

import grimp
import pytest

PACKAGES = ("mmpa_bt", "behaviors", "drivers")


def import_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports."""
    graph = grimp.build_graph(*PACKAGES, exclude_type_checking_imports=True)
    return {m: set(graph.find_modules_directly_imported_by(m)) for m in graph.modules}


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (or a self-import)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    found: list[list[str]] = []
    counter = 0
    for root in sorted(edges):
        if root in index:
            continue
        work = [(root, iter(sorted(edges.get(root, ()))))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(edges.get(child, ())))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    parent = work[-1][0]
                    low[parent] = min(low[parent], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1 or node in edges.get(node, ()):
                        found.append(sorted(component))
    return found


def test_circles_are_found_in_a_made_up_graph():
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"e"}, "f": set()}
    assert sorted(circles(edges)) == [["a", "b", "c"], ["e"]]
    assert circles({"a": {"b"}, "b": set()}) == []


def test_the_project_has_no_import_circle():
    edges = import_graph()
    assert len(edges) > 50, "grimp found too few modules: is the package installed?"
    found = circles(edges)
    if found:
        pytest.fail("import circles:\n" + "\n".join(" <-> ".join(c) for c in found))
