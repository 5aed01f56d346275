"""Task-file limits: size, nesting, integer bounds, and every YAML error as ``file:line:col``."""

from __future__ import annotations

import sys
import time
from functools import partial
from pathlib import Path

import pytest

from mmpa_bt.app.tree import NODE_TYPES
from mmpa_bt.task import taskfile
from mmpa_bt.task.nodes import MAX_ATTEMPTS, MAX_TIMEOUT_S
from mmpa_bt.task.safe_yaml import MAX_DEPTH
from mmpa_bt.task.taskfile import MAX_TASK_FILE_BYTES, Problem

validate_task = partial(taskfile.validate_task, node_types=NODE_TYPES)
HEADER = "version: 1\ntask: t\nbundle: t.bundle\ntree:\n"     # the tree starts on line 5


def write(tmp_path: Path, text: str | bytes, name: str = "t.yaml") -> Path:
    (tmp_path / "t.bundle").mkdir(exist_ok=True)
    path = tmp_path / name
    (path.write_bytes if isinstance(text, bytes) else path.write_text)(text)
    return path


def only(problems: list[Problem]) -> Problem:
    assert len(problems) == 1, "\n".join(map(str, problems))
    return problems[0]


def test_an_oversized_file_is_refused_unread(tmp_path: Path) -> None:
    body = "".join(f"      - fail: {{name: n{i}}}\n" for i in range(2_500_000))     # ~60 MB, like the issue's
    path = write(tmp_path, HEADER + "  sequence:\n    children:\n" + body)
    t0 = time.perf_counter()
    problem = only(validate_task(path, require_bundle=False))
    assert time.perf_counter() - t0 < 1.0                     # not parsed (it took 27 s and more before)
    assert problem.line is None and "over the 256 KiB limit: refused unread" in problem.message


def test_a_file_just_under_the_limit_is_read(tmp_path: Path) -> None:
    pad = "#" * (MAX_TASK_FILE_BYTES - len(HEADER) - 40) + "\n"
    path = write(tmp_path, pad + HEADER + "  fail: {}\n")
    assert path.stat().st_size <= MAX_TASK_FILE_BYTES
    assert validate_task(path, require_bundle=False) == []


def _nested_sequences(n: int) -> str:
    return "sequence: {children: [" * n + "fail" + "]}" * n


def test_150_nested_sequences_are_a_located_error_not_a_recursion_error(tmp_path: Path) -> None:
    path = write(tmp_path, HEADER + "  " + _nested_sequences(150) + "\n")
    problem = only(validate_task(path, require_bundle=False))
    assert problem.line == 5 and problem.col is not None
    assert f"nested deeper than {MAX_DEPTH} levels" in problem.message


@pytest.mark.parametrize("text", ["[" * 10_000 + "]" * 10_000, "{a: " * 5000 + "1" + "}" * 5000,
                                  "".join("  " * i + "- \n" for i in range(400))])
def test_deep_yaml_of_any_shape_is_located(tmp_path: Path, text: str) -> None:
    path = write(tmp_path, HEADER + "  " + text + "\n")
    problem = only(validate_task(path, require_bundle=False))
    assert problem.line is not None and "nested deeper" in problem.message


def test_the_deepest_tree_the_limit_allows_validates_with_a_small_stack(tmp_path: Path) -> None:
    levels = (MAX_DEPTH - 2) // 3                            # mapping, parameters, children per level
    path = write(tmp_path, HEADER + "  " + _nested_sequences(levels) + "\n")
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(400)                               # far below Python's 1000: no deep recursion left
    try:
        assert validate_task(path, require_bundle=False) == []
    finally:
        sys.setrecursionlimit(limit)


def test_a_5000_digit_integer_is_a_located_error(tmp_path: Path) -> None:
    path = write(tmp_path, HEADER + "  retry:\n    attempts: " + "9" * 5000 + "\n    child: {fail: {}}\n")
    problem = only(validate_task(path, require_bundle=False))
    assert (problem.line, problem.col) == (6, 15) and problem.message == "integer out of range (5000 characters)"


def test_unreadable_values_anywhere_are_located(tmp_path: Path) -> None:
    path = write(tmp_path, "version: " + "1" * 4400 + "\ntask: t\nbundle: t.bundle\ntree:\n"
                 "  fail: {name: 2024-02-30}\n")
    problems = validate_task(path, require_bundle=False)
    assert [(p.line, p.col) for p in problems] == [(1, 10), (5, 16)]
    assert "invalid timestamp value '2024-02-30'" in problems[1].message


@pytest.mark.parametrize("node, key", [("navigate", "timeout_s"), ("ipe", "timeout_s"), ("stop_arm", "timeout_s"),
                                       ("plan_and_execute", "timeout_s"), ("move_named", "timeout_s")])
def test_every_timeout_is_at_most_24_h(tmp_path: Path, node: str, key: str) -> None:
    extra = ", pose: stow" if node == "move_named" else ""
    ok = write(tmp_path, HEADER + f"  {node}: {{{key}: {MAX_TIMEOUT_S:g}{extra}}}\n", "ok.yaml")
    assert validate_task(ok, require_bundle=False) == []
    bad = write(tmp_path, HEADER + f"  {node}: {{{key}: {MAX_TIMEOUT_S + 1:g}{extra}}}\n", "bad.yaml")
    problem = only(validate_task(bad, require_bundle=False))
    assert problem.line == 5 and "less than or equal to 86400" in problem.message


def test_retry_attempts_are_at_most_100(tmp_path: Path) -> None:
    ok = write(tmp_path, HEADER + f"  retry: {{attempts: {MAX_ATTEMPTS}, child: {{fail: {{}}}}}}\n", "ok.yaml")
    assert validate_task(ok, require_bundle=False) == []
    bad = write(tmp_path, HEADER + f"  retry: {{attempts: {MAX_ATTEMPTS + 1}, child: {{fail: {{}}}}}}\n", "bad.yaml")
    problem = only(validate_task(bad, require_bundle=False))
    assert (problem.line, problem.col) == (5, 21) and "less than or equal to 100" in problem.message


@pytest.mark.parametrize("text, where, needle", [
    (HEADER.encode() + b"  fail: {name: \x07}\n", (5, 16), "character #x0007 is not allowed"),
    (HEADER.encode() + b"  fail: {name: caf\xc3}\n", (5, 19), "not UTF-8 text (byte 0xc3)"),
    (HEADER.encode() + b"  fail: {name: 'x}\n", (6, 1), "YAML syntax error"),
    (b"\xef\xbb\xbf" + HEADER.encode() + b"  fail: {}\n  \tx: 1\n", (6, 3), "YAML syntax error"),
])
def test_every_yaml_error_is_located(tmp_path: Path, text: bytes, where: tuple[int, int], needle: str) -> None:
    problem = only(validate_task(write(tmp_path, text), require_bundle=False))
    assert (problem.line, problem.col) == where and needle in problem.message, problem


def test_a_problem_is_always_one_line(tmp_path: Path) -> None:
    path = write(tmp_path, HEADER + '  fail: {}\n"odd\\nkey": 1\n')
    problem = only(validate_task(path, require_bundle=False))
    assert "\n" not in str(problem) and "odd\\x0akey" in str(problem)
