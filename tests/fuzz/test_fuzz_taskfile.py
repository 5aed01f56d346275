"""Task YAML under attack (issue 12, part 4): whatever the text, ``validate_task`` returns either no
problem (and then ``load_task`` gives a valid spec) or only its own problems, each located as
``file:line:col`` -- never an exception, never a problem without a position except "the task
file is empty". ``load_task`` raises only ``TaskFileError``.

Inputs: mutations of the shipped task files (characters, slices and lines deleted, duplicated,
swapped or replaced with YAML punctuation, indentation shifted), random trees of real and
unknown node types with random parameters (huge and non-finite numbers, wrong types, deep
lists) dumped as block or flow YAML, and random text and bytes.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Iterator
from functools import partial
from pathlib import Path

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from mmpa_bt.app.tree import NODE_TYPES
from mmpa_bt.task import taskfile
from mmpa_bt.task.bundle import verify_bundle
from mmpa_bt.task.taskfile import Problem, TaskFileError, TaskSpec
from tests.paths import REPO

pytestmark = pytest.mark.fuzz

SHIPPED = [p.read_text() for p in sorted((REPO / "tasks").glob("*.yaml"))]
PUNCTUATION = list(":-[]{},#&*!|>'\"%@`?\t\n ") + ["\x00", "\x07", "\ufeff", "\u2028", "<<: ", "!!python/object:os.system",
                                                  "*a", "&a ", "---\n", "...\n", "9" * 5000, ".nan", "1e999", "~"]
UNPOSITIONED = {"the task file is empty"}


@pytest.fixture(scope="module")
def workdir() -> Iterator[Path]:
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "open_valve.bundle").mkdir()        # an empty bundle: verify_bundle has problems to report
        yield Path(d)


def _check(workdir: Path, data: bytes) -> list[Problem]:
    path = workdir / "fuzz.yaml"
    path.write_bytes(data)
    problems = taskfile.validate_task(path, check_bundle=verify_bundle, named_poses={"stow"}, node_types=NODE_TYPES)
    assert isinstance(problems, list)
    for p in problems:
        assert isinstance(p, Problem) and p.file == str(path), p
        if p.message not in UNPOSITIONED:
            assert isinstance(p.line, int) and isinstance(p.col, int) and p.line >= 1 and p.col >= 1, p
        assert str(p).startswith(f"{path}:") and "\n" not in str(p), p
    load = partial(taskfile.load_task, path, named_poses={"stow"}, check_bundle=verify_bundle, node_types=NODE_TYPES)
    if problems:
        with pytest.raises(TaskFileError):
            load()
    else:
        assert isinstance(load(), TaskSpec)
    return problems


# ------------------------------------------------------------------ mutations of the shipped files

@st.composite
def _mutated(draw: st.DrawFn) -> str:
    text = draw(st.sampled_from(SHIPPED))
    for _ in range(draw(st.integers(1, 6))):
        n = len(text)
        i = draw(st.integers(0, n))
        j = draw(st.integers(i, min(n, i + 40)))
        op = draw(st.sampled_from(["delete", "insert", "duplicate", "replace", "swap_lines", "indent", "truncate"]))
        if op == "delete":
            text = text[:i] + text[j:]
        elif op == "insert":
            text = text[:i] + draw(st.sampled_from(PUNCTUATION) | st.text(max_size=8)) + text[i:]
        elif op == "duplicate":
            text = text[:j] + text[i:j] * draw(st.integers(1, 3)) + text[j:]
        elif op == "replace" and i < n:
            text = text[:i] + draw(st.sampled_from(PUNCTUATION)) + text[i + 1:]
        elif op == "swap_lines":
            lines = text.split("\n")
            a, b = draw(st.integers(0, len(lines) - 1)), draw(st.integers(0, len(lines) - 1))
            lines[a], lines[b] = lines[b], lines[a]
            text = "\n".join(lines)
        elif op == "indent":
            lines = text.split("\n")
            k = draw(st.integers(0, len(lines) - 1))
            lines[k] = " " * draw(st.integers(0, 3)) + lines[k][draw(st.integers(0, 3)):]
            text = "\n".join(lines)
        elif op == "truncate":
            text = text[:i]
    return text


@given(_mutated())
def test_mutated_task_files(workdir: Path, text: str) -> None:
    _check(workdir, text.encode("utf-8", "surrogatepass"))


# ------------------------------------------------------------------ random trees

_NAMES = sorted(NODE_TYPES) + ["navgate", "Sequence", "children", "child", "x" * 100, ""]
_KEYS = sorted({k for t in NODE_TYPES.values() for k in t.param_names}) + ["children", "child", "timout_s", "pose",
                                                                           "alpha", "translation_m", "rotation_deg"]
_NUMBERS = (st.integers(min_value=-10**30, max_value=10**30) | st.sampled_from([0, 1, 100, 101, 86_400, 86_401])
            | st.integers(3000, 4200).map(lambda n: 10**n)     # thousands of digits (Python reads up to 4300)
            | st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([math.nan, math.inf, -0.0, 1e-320]))
_SCALARS = st.none() | st.booleans() | _NUMBERS | st.text(max_size=12) | st.sampled_from(["stow", "home", "2024-02-30"])
_VALUES = st.recursive(_SCALARS, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                                             max_size=3), max_leaves=12)


def _node(children: st.SearchStrategy) -> st.SearchStrategy:
    params = st.dictionaries(st.sampled_from(_KEYS) | st.text(max_size=6), _VALUES | st.lists(children, max_size=3)
                             | children, max_size=4)
    return st.builds(lambda name, p: {name: p}, st.sampled_from(_NAMES), st.none() | params) | st.sampled_from(_NAMES)


_TREES = st.recursive(st.builds(lambda n: {n: {}}, st.sampled_from(sorted(NODE_TYPES))), _node, max_leaves=25)


@given(_TREES, st.booleans(), st.dictionaries(st.sampled_from(["version", "task", "bundle", "extra"]), _SCALARS,
                                              max_size=2))
def test_random_trees(workdir: Path, tree, flow: bool, header: dict) -> None:
    doc = {"version": 1, "task": "fuzz", "bundle": "open_valve.bundle", **header, "tree": tree}
    _check(workdir, yaml.safe_dump(doc, default_flow_style=flow, allow_unicode=True, sort_keys=False).encode())


# ------------------------------------------------------------------ random text and bytes

@given(st.binary(max_size=400))
def test_random_bytes(workdir: Path, data: bytes) -> None:
    _check(workdir, data)


@given(st.lists(st.sampled_from(PUNCTUATION + ["version: 1\n", "tree:\n", "  ", "- ", "sequence", "children",
                                               "retry", "attempts", "navigate", "\n"]), max_size=60))
def test_random_yaml_tokens(workdir: Path, tokens: list[str]) -> None:
    _check(workdir, "".join(tokens).encode("utf-8"))
