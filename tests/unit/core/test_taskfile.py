"""Task file parsing and validation: every problem collected, each with file:line:col."""

from __future__ import annotations

import shutil
import textwrap
from functools import partial
from pathlib import Path

import pytest

from mmpa_bt.app.tree import NODE_TYPES
from mmpa_bt.ipe import Alpha
from mmpa_bt.task import taskfile
from mmpa_bt.task.nodes import IPEParams, MoveNamedParams, NavigateParams, NodeKind, NodeType, RetryParams
from mmpa_bt.task.taskfile import NodeSpec, Problem, TaskFileError, TaskSpec
from tests.paths import REPO

# the core takes the node types as an argument; these tests use the application's
validate_task = partial(taskfile.validate_task, node_types=NODE_TYPES)
load_task = partial(taskfile.load_task, node_types=NODE_TYPES)

EXAMPLE = REPO / "tasks" / "open_valve.yaml"

HEADER = "version: 1\ntask: t\nbundle: t.bundle\ntree:\n"  # the tree starts on line 5


def write(tmp_path: Path, text: str, *, bundle: bool = True, name: str = "t.yaml") -> Path:
    """Write a task file (dedented) next to an (empty) bundle directory ``t.bundle``."""
    if bundle:
        (tmp_path / "t.bundle").mkdir(exist_ok=True)
    path = tmp_path / name
    path.write_text(textwrap.dedent(text).lstrip("\n"))
    return path


def tree(tmp_path: Path, tree_yaml: str, **kw) -> Path:
    """A task file with the standard header and ``tree_yaml`` (dedented) from line 5."""
    return write(tmp_path, HEADER + textwrap.indent(textwrap.dedent(tree_yaml).lstrip("\n"), "  "),
                 **kw)


def only(problems: list[Problem]) -> Problem:
    assert len(problems) == 1, "\n".join(map(str, problems))
    return problems[0]


def at(problem: Problem) -> tuple[int | None, int | None]:
    return problem.line, problem.col


# ----------------------------------------------------------------------- valid files


def test_example_from_design_validates(tmp_path: Path) -> None:
    shutil.copy(EXAMPLE, tmp_path / "open_valve.yaml")
    (tmp_path / "open_valve.bundle").mkdir()
    assert validate_task(tmp_path / "open_valve.yaml") == []
    spec = load_task(tmp_path / "open_valve.yaml", named_poses={"stow", "home"})

    assert isinstance(spec, TaskSpec)
    assert spec.version == 1 and spec.task == "open_valve"
    assert spec.bundle == (tmp_path / "open_valve.bundle").resolve()
    assert spec.path == (tmp_path / "open_valve.yaml").resolve()
    types = [(n.type, n.name) for n in spec.nodes()]
    assert types == [
        ("selector", "do_or_recover"),
        ("sequence", "open_valve"),
        ("navigate", "navigate"),
        ("retry", "retry"),
        ("ipe", "ipe"),
        ("adapt_path", "adapt_path"),
        ("plan_and_execute", "plan_and_execute"),
        ("sequence", "recover"),
        ("stop_arm", "stop_arm"),
        ("move_named", "move_named"),
        ("fail", "fail"),
    ]
    root = spec.tree
    assert root.kind is NodeKind.COMPOSITE and (root.pos.line, root.pos.col) == (6, 3)   # line 1: the editor schema
    do_branch, recover = root.children
    navigate, retry, adapt, plan = do_branch.children
    assert isinstance(navigate.params, NavigateParams) and navigate.params.timeout_s == 120.0
    assert retry.kind is NodeKind.DECORATOR and retry.params.attempts == 5
    (ipe,) = retry.children
    assert isinstance(ipe.params, IPEParams)
    assert ipe.params.alpha == Alpha(translation_m=0.002, rotation_deg=0.5)
    assert ipe.params.timeout_s == 60.0  # default
    assert (ipe.pos.line, ipe.pos.col) == (16, 19)
    assert plan.params.speed_scale == 0.5 and plan.params.timeout_s == 300.0
    move = recover.children[1]
    assert isinstance(move.params, MoveNamedParams) and move.params.pose == "stow"
    assert adapt.children == () and adapt.params.name is None


def test_repository_example_is_the_design_example() -> None:
    spec = load_task(EXAMPLE, require_bundle=False)
    assert spec.bundle == (EXAMPLE.parent / "open_valve.bundle").resolve()
    assert [n.type for n in spec.nodes()].count("retry") == 1
    retry = next(n for n in spec.nodes() if n.type == "retry")
    assert retry.params.attempts == 5


def test_null_params_and_bare_type_name_mean_defaults(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        sequence:
          children:
            - fail:
            - adapt_path
            - navigate: {}
    """)
    spec = load_task(path)
    fail, adapt, navigate = spec.tree.children
    assert (fail.type, adapt.type, navigate.type) == ("fail", "adapt_path", "navigate")
    assert navigate.params.timeout_s == 120.0
    assert (adapt.pos.line, adapt.pos.col) == (8, 9)


def test_parameters_are_frozen(tmp_path: Path) -> None:
    spec = load_task(tree(tmp_path, "navigate: {timeout_s: 3}\n"))
    with pytest.raises(ValueError, match="frozen"):
        spec.tree.params.timeout_s = 5.0  # type: ignore[misc]


# ---------------------------------------------------------------------- file / YAML


def test_missing_file_is_a_problem(tmp_path: Path) -> None:
    problem = only(validate_task(tmp_path / "nope.yaml"))
    assert at(problem) == (None, None)
    assert str(problem) == f"{tmp_path / 'nope.yaml'}: no such task file"
    with pytest.raises(TaskFileError):
        load_task(tmp_path / "nope.yaml")


def test_empty_file(tmp_path: Path) -> None:
    assert "empty" in only(validate_task(write(tmp_path, ""))).message


def test_yaml_syntax_error_has_its_mark(tmp_path: Path) -> None:
    path = write(tmp_path, "version: 1\ntask: t\n  bundle: t.bundle\n")
    problem = only(validate_task(path))
    assert at(problem) == (3, 9)
    assert "YAML syntax error" in problem.message
    assert "mapping values are not allowed" in problem.message
    assert str(problem) == f"{path}:3:9: {problem.message}"


def test_unclosed_flow_mapping(tmp_path: Path) -> None:
    path = tree(tmp_path, "navigate: {timeout_s: 3\n")
    problem = only(validate_task(path))
    assert problem.line == 6 and "YAML syntax error" in problem.message
    assert "flow mapping at line 5" in problem.message


def test_python_object_tag_is_rejected_not_executed(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    path = tree(tmp_path, f"""
        sequence:
          children:
            - fail: !!python/object/apply:os.mkdir ["{marker}"]
            - navigate: {{timeout_s: !!python/name:os.system }}
    """)
    problems = validate_task(path)
    assert not marker.exists()
    assert [at(p) for p in problems] == [(7, 15), (8, 31)]
    assert "tag '!!python/object/apply:os.mkdir' is not allowed" in problems[0].message
    assert "tag '!!python/name:os.system' is not allowed" in problems[1].message


def test_custom_tag_and_alias_and_merge_key_rejected(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        sequence:
          children:
            - navigate: &nav {timeout_s: !secs 3}
            - navigate: *nav
            - stop_arm: {<<: {timeout_s: 2}}
    """)
    problems = validate_task(path)
    assert [at(p) for p in problems] == [(7, 36), (8, 19), (9, 20)]
    assert "tag '!secs' is not allowed" in problems[0].message
    assert "aliases" in problems[1].message
    assert "merge keys" in problems[2].message


def test_duplicate_key(tmp_path: Path) -> None:
    path = tree(tmp_path, "navigate: {timeout_s: 1, timeout_s: 2}\n")
    problem = only(validate_task(path))
    assert at(problem) == (5, 28)
    assert problem.message == "duplicate key 'timeout_s' (first at line 5)"


# ------------------------------------------------------------------------ top level


def test_top_level_unknown_key_suggests(tmp_path: Path) -> None:
    path = write(tmp_path, "version: 1\ntask: t\nbundle: t.bundle\nbundel: x\ntree: {fail: }\n")
    problem = only(validate_task(path))
    assert at(problem) == (4, 1)
    assert problem.message == "unknown top-level key 'bundel'; did you mean 'bundle'?"


def test_top_level_missing_keys(tmp_path: Path) -> None:
    path = write(tmp_path, "version: 1\ntask: t\n")
    problems = validate_task(path)
    assert [(at(p), p.message) for p in problems] == [
        ((1, 1), "missing required top-level key 'bundle'"),
        ((1, 1), "missing required top-level key 'tree'"),
    ]


def test_top_level_not_a_mapping(tmp_path: Path) -> None:
    problem = only(validate_task(write(tmp_path, "- version: 1\n")))
    assert at(problem) == (1, 1) and "mapping with keys version, task, bundle, tree" in problem.message


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("2", "unsupported task file version 2; this mmpa reads version 1"),
        ('"1"', "version must be the integer 1, got '1'"),
        ("true", "version must be the integer 1, got True"),
    ],
)
def test_wrong_version(tmp_path: Path, value: str, message: str) -> None:
    path = write(tmp_path, f"version: {value}\ntask: t\nbundle: t.bundle\ntree: {{fail: }}\n")
    problem = only(validate_task(path))
    assert at(problem) == (1, 10)
    assert problem.message == message


def test_bad_task_name(tmp_path: Path) -> None:
    path = write(tmp_path, "version: 1\ntask: open valve\nbundle: t.bundle\ntree: {fail: }\n")
    problem = only(validate_task(path))
    assert at(problem) == (2, 7) and "'open valve'" in problem.message


def test_missing_bundle_directory_names_the_bundle_line(tmp_path: Path) -> None:
    path = write(tmp_path, HEADER + "  fail: {}\n", bundle=False)
    problem = only(validate_task(path))
    assert at(problem) == (3, 9)
    assert "bundle directory 't.bundle' not found" in problem.message
    assert str((tmp_path / "t.bundle").resolve()) in problem.message
    # accepted when the bundle is not required (e.g. drawing the tree before teaching)
    spec = load_task(path, require_bundle=False)
    assert spec.bundle == (tmp_path / "t.bundle").resolve()


def test_bundle_that_is_a_file(tmp_path: Path) -> None:
    (tmp_path / "t.bundle").write_text("not a dir")
    path = write(tmp_path, HEADER + "  fail: {}\n", bundle=False)
    problem = only(validate_task(path, require_bundle=False))
    assert at(problem) == (3, 9) and "is not a directory" in problem.message


def test_bundle_check_hook_problems_are_merged(tmp_path: Path) -> None:
    path = write(tmp_path, HEADER + "  navigate: {timout_s: 1}\n")
    seen: list[Path] = []

    def check_bundle(bundle_dir: Path) -> list[str]:
        seen.append(bundle_dir)
        return ["bundle.yaml: files.reference.ply.sha256: checksum mismatch",
                "path.csv: row 3: not a rigid transform"]

    problems = validate_task(path, check_bundle=check_bundle)
    assert seen == [(tmp_path / "t.bundle").resolve()]
    assert [at(p) for p in problems] == [(3, 9), (3, 9), (5, 14)]
    assert problems[0].message == (
        "bundle 't.bundle': bundle.yaml: files.reference.ply.sha256: checksum mismatch")
    assert problems[1].message == "bundle 't.bundle': path.csv: row 3: not a rigid transform"
    assert validate_task(write(tmp_path, HEADER + "  fail:\n"), check_bundle=lambda d: []) == []


# ----------------------------------------------------------------------------- nodes


def test_unknown_node_type_suggests(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        sequence:
          children:
            - navgate: {timeout_s: 120}
    """)
    problem = only(validate_task(path))
    assert at(problem) == (7, 9)
    assert problem.message == "unknown node type 'navgate'; did you mean 'navigate'?"


def test_unknown_node_type_without_close_match_lists_types(tmp_path: Path) -> None:
    problem = only(validate_task(tree(tmp_path, "xyzzy: {}\n")))
    assert at(problem) == (5, 3) and "known: sequence, selector, retry, navigate" in problem.message


def test_node_types_are_the_callers(tmp_path: Path) -> None:
    path = tree(tmp_path, "retry: {attempts: 2, child: {navigate: {}}}\n")
    only_retry = {"retry": NodeType("retry", NodeKind.DECORATOR, RetryParams)}
    problem = only(taskfile.validate_task(path, node_types=only_retry))
    assert at(problem) == (5, 32)
    assert problem.message == "unknown node type 'navigate' (known: retry)"
    with pytest.raises(TaskFileError, match="unknown node type 'retry'"):
        taskfile.load_task(path, node_types={})
    with pytest.raises(TypeError, match="node_types"):
        taskfile.validate_task(path)  # type: ignore[call-arg]


def test_children_of_unknown_composite_are_still_checked(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        sequnce:
          children:
            - navigate: {timout_s: 1}
    """)
    problems = validate_task(path)
    assert [at(p) for p in problems] == [(5, 3), (7, 20)]
    assert "did you mean 'sequence'?" in problems[0].message
    assert "did you mean 'timeout_s'?" in problems[1].message


def test_unknown_parameter_suggests(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        sequence:
          children:
            - navigate: {timout_s: 120}
    """)
    problem = only(validate_task(path))
    assert at(problem) == (7, 20)
    assert problem.message == "unknown parameter 'timout_s' for 'navigate'; did you mean 'timeout_s'?"


def test_misspelt_required_parameter_is_one_problem(tmp_path: Path) -> None:
    problem = only(validate_task(tree(tmp_path, "move_named: {pos: stow}\n")))
    assert at(problem) == (5, 16)
    assert problem.message == "unknown parameter 'pos' for 'move_named'; did you mean 'pose'?"


def test_unknown_nested_parameter_suggests(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        ipe:
          alpha:
            translation_mm: 0.002
    """)
    problem = only(validate_task(path))
    assert at(problem) == (7, 7)
    assert problem.message == (
        "unknown parameter 'alpha.translation_mm' for 'ipe'; did you mean 'translation_m'?")


def test_unknown_parameter_of_node_without_parameters(tmp_path: Path) -> None:
    problem = only(validate_task(tree(tmp_path, "fail: {reason: NAV_FAILED}\n")))
    assert at(problem) == (5, 10)
    assert problem.message == "unknown parameter 'reason' for 'fail' (parameters: name)"


@pytest.mark.parametrize(
    ("node", "col", "message"),
    [
        ('navigate: {timeout_s: "abc"}', 25,
         "'navigate' parameter 'timeout_s': input should be a valid number, got 'abc'"),
        ("navigate: {timeout_s: -1}", 25,
         "'navigate' parameter 'timeout_s': input should be greater than 0, got -1"),
        ("navigate: {timeout_s: .inf}", 25,
         "'navigate' parameter 'timeout_s': input should be a finite number, got inf"),
        ("plan_and_execute: {speed_scale: 1.5}", 35,
         "'plan_and_execute' parameter 'speed_scale': input should be less than or equal to 1, "
         "got 1.5"),
        ("ipe: {alpha: 3}", 16, "'ipe' parameter 'alpha': should be a mapping, got 3"),
        ("move_named: {pose: 3}", 22,
         "'move_named' parameter 'pose': input should be a valid string, got 3"),
        ('stop_arm: {name: "a\\nb"}', 20,
         "'stop_arm' parameter 'name': must be one line without control characters, got 'a\\nb'"),
        ("stop_arm: {name: ''}", 20,
         "'stop_arm' parameter 'name': string should have at least 1 character, got ''"),
    ],
)
def test_wrong_parameter_type_or_range(tmp_path: Path, node: str, col: int, message: str) -> None:
    problem = only(validate_task(tree(tmp_path, node + "\n")))
    assert at(problem) == (5, col)
    assert problem.message == message


def test_retry_attempts_must_be_a_positive_integer(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        sequence:
          children:
            - retry: {attempts: 0, child: {fail: }}
            - retry: {attempts: true, child: {fail: }}
            - retry: {attempts: 2.5, child: {fail: }}
            - retry: {child: {fail: }}
    """)
    problems = validate_task(path)
    assert [(at(p), p.message) for p in problems] == [
        ((7, 27), "'retry' parameter 'attempts': input should be greater than or equal to 1, "
                  "got 0"),
        ((8, 27), "'retry' parameter 'attempts': input should be a valid integer, got True"),
        ((9, 27), "'retry' parameter 'attempts': input should be a valid integer, got 2.5"),
        ((10, 9), "'retry' needs parameter 'attempts'"),
    ]


def test_missing_required_parameter(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        sequence:
          children:
            - move_named: {}
            - move_named:
    """)
    problems = validate_task(path)
    assert [(at(p), p.message) for p in problems] == [
        ((7, 9), "'move_named' needs parameter 'pose'"),
        ((8, 9), "'move_named' needs parameter 'pose'"),
    ]


def test_parameters_must_be_a_mapping(tmp_path: Path) -> None:
    problem = only(validate_task(tree(tmp_path, "navigate: 120\n")))
    assert at(problem) == (5, 13)
    assert problem.message.startswith("parameters of 'navigate' must be a mapping")


def test_leaf_with_children(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        navigate:
          timeout_s: 3
          children:
            - fail: {}
    """)
    problem = only(validate_task(path))
    assert at(problem) == (7, 5)
    assert problem.message == "'navigate' is a leaf node: it takes no 'children'"


def test_composite_without_children(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        selector:
          children:
            - sequence: {name: empty}
            - sequence: {children: []}
    """)
    problems = validate_task(path)
    assert [(at(p), p.message) for p in problems] == [
        ((7, 9), "'sequence' needs 'children': a list of at least one node"),
        ((8, 30), "'children' of 'sequence' is empty: give at least one node"),
    ]


def test_composite_children_must_be_a_list(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        sequence:
          children: {fail: }
    """)
    problem = only(validate_task(path))
    assert at(problem) == (6, 15) and "must be a list of nodes" in problem.message


def test_decorator_child_shape(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        sequence:
          children:
            - retry:
                attempts: 3
                child:
                  - ipe: {}
            - retry: {attempts: 3, children: [ipe: {}]}
            - retry: {attempts: 3}
    """)
    problems = validate_task(path)
    assert [(at(p), p.message) for p in problems] == [
        ((10, 13), "'child' of 'retry' is a single node, not a list (drop the '-')"),
        ((11, 30), "'retry' is a decorator: it takes exactly one 'child', not 'children'"),
        ((12, 9), "'retry' needs 'child': exactly one node"),
    ]


def test_node_with_two_type_keys(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        sequence:
          children:
            - navigate: {}
              ipe: {}
    """)
    problem = only(validate_task(path))
    assert at(problem) == (8, 9)
    assert problem.message == (
        "a node has exactly one type key, found 'navigate' and 'ipe': put each node in its "
        "own list item ('- ipe: ...')")


def test_parameter_at_node_level_hints_indentation(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        sequence:
          children:
            - navigate:
              timeout_s: 3
    """)
    problem = only(validate_task(path))
    assert at(problem) == (8, 9)
    assert "'timeout_s' belongs to 'navigate': indent it under 'navigate:'" in problem.message


def test_tree_that_is_a_list(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        - navigate: {}
        - sequence:
            children:
    """)
    problems = validate_task(path)
    assert [(at(p), p.message) for p in problems] == [
        ((5, 3), "tree is one root node, not a list: wrap the nodes in "
                 "'sequence: {children: [...]}'"),
        ((7, 7), "'children' of 'sequence' must be a list of nodes ('- navigate: {}'), "
                 "got nothing (null)"),
    ]


def test_node_that_is_not_a_mapping(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        sequence:
          children:
            - 5
            - [fail]
    """)
    problems = validate_task(path)
    assert [at(p) for p in problems] == [(7, 9), (8, 9)]
    assert "got the scalar '5'" in problems[0].message and "got a list" in problems[1].message


def test_named_pose_must_exist_on_the_robot(tmp_path: Path) -> None:
    path = tree(tmp_path, """
        sequence:
          children:
            - move_named: {pose: stwo}
            - move_named: {pose: home}
    """)
    problem = only(validate_task(path, named_poses={"stow", "home"}))
    assert at(problem) == (7, 28)
    assert problem.message == (
        "'stwo' is not a named pose of the robot; did you mean 'stow'? (known: home, stow)")
    assert validate_task(path) == []  # not checked without the robot's poses


def test_all_problems_are_collected_at_once(tmp_path: Path) -> None:
    path = write(tmp_path, """
        version: 2
        task: t
        bundle: missing.bundle
        tree:
          selector:
            children:
              - navgate: {}
              - navigate: {timout_s: 1}
              - retry: {attempts: 0, child: {ipe: {timeout_s: "abc"}}}
              - adapt_path: {children: [fail: ]}
              - sequence: {}
              - move_named: {pose: nowhere}
    """)
    with pytest.raises(TaskFileError) as info:
        load_task(path, named_poses={"stow"})
    problems = info.value.problems
    assert [at(p) for p in problems] == [
        (1, 10), (3, 9), (7, 9), (8, 20), (9, 27), (9, 55), (10, 22), (11, 9), (12, 28)]
    assert str(info.value).splitlines() == [str(p) for p in problems]
    assert all(str(p).startswith(f"{path}:") for p in problems)
    assert validate_task(path, named_poses={"stow"}) == problems


def test_problem_format() -> None:
    assert str(Problem("a.yaml", 3, 7, "boom")) == "a.yaml:3:7: boom"
    assert str(Problem("a.yaml", None, None, "boom")) == "a.yaml: boom"


def test_node_spec_walk_order(tmp_path: Path) -> None:
    spec = load_task(tree(tmp_path, """
        sequence:
          children:
            - retry: {attempts: 2, child: {ipe: {}}}
            - fail:
    """))
    assert isinstance(spec.tree, NodeSpec)
    assert [n.type for n in spec.tree.walk()] == ["sequence", "retry", "ipe", "fail"]


def test_a_missing_bundle_is_given_to_check_bundle_which_may_restore_it(tmp_path: Path) -> None:
    """An interrupted bundle swap is repaired by the bundle check (verify_bundle): the task file
    is then valid, with the bundle's own problems reported at the bundle line."""
    path = write(tmp_path, HEADER + "  fail: {}\n", bundle=False)
    seen: list[Path] = []

    def restoring_check(bundle_dir: Path) -> list[str]:
        seen.append(bundle_dir)
        bundle_dir.mkdir(exist_ok=True)
        return []

    assert validate_task(path, check_bundle=restoring_check) == []
    assert seen == [(tmp_path / "t.bundle").resolve()]          # checked once, after it was restored
    (tmp_path / "t.bundle").rmdir()
    problem = only(validate_task(path, check_bundle=lambda d: [f"{d}: bundle directory not found"]))
    assert at(problem) == (3, 9) and "bundle directory 't.bundle' not found" in problem.message
