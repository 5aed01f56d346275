"""The task-file JSON Schema: committed copy current, check-jsonschema agrees with `mmpa validate`.

``check-jsonschema`` runs as its command line, offline: a local ``--schemafile`` (no remote
``$ref``), the metaschema of draft 2020-12 that the jsonschema library carries, and every proxy
pointed at a closed local port so that any download attempt would fail the run.

Invalid task files that `mmpa validate` rejects but the schema cannot express (:data:`BEYOND_SCHEMA`):

- the bundle: a directory that does not exist, a file instead of a directory, the bundle's
  contents (bundle.yaml fields, checksums, path.csv rows);
- ``move_named`` poses that are not named poses of the robot (robot configuration);
- YAML-level rules: aliases (``*ref``) and merge keys (``<<``) (resolved by the YAML parser, so the
  schema sees valid data); duplicate keys and tags (``!!python/...``, ``!secs``) make
  check-jsonschema's YAML parser fail, which rejects the file but not through the schema;
- NaN (``.nan``) for a number (JSON has no NaN; every comparison with it is false) and ``.inf``
  for a number without an upper bound (``alpha.translation_m``);
- a whole float for an integer (``attempts: 2.0``, ``version: 1.0``): JSON Schema's ``integer``
  is any number with a zero fraction, mmpa's models are strict;
- the file's size and nesting limits (``MAX_TASK_FILE_BYTES``, ``safe_yaml.MAX_DEPTH``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from typer.testing import CliRunner

from mmpa_bt.app import task_schema as ts
from mmpa_bt.app.cli import app
from mmpa_bt.app.tree import NODE_TYPES
from mmpa_bt.task.bundle import save_bundle
from mmpa_bt.task.nodes import NodeKind, NodeParams, NodeType
from tests.fakes.fake_bundle import make_small_bundle
from tests.paths import REPO

CHECK_JSONSCHEMA = Path(sys.executable).with_name("check-jsonschema")
HEADER = "version: 1\ntask: t\nbundle: t.bundle\ntree:\n"


def _tree(tree_yaml: str) -> str:
    return HEADER + textwrap.indent(textwrap.dedent(tree_yaml).lstrip("\n"), "  ")


#: rejected by `mmpa validate` for structure or parameters: the schema must reject each (most from test_taskfile.py)
STRUCTURE_OR_PARAMETERS: dict[str, str] = {
    "top_level_unknown_key": "version: 1\ntask: t\nbundle: t.bundle\nbundel: x\ntree: {fail: }\n",
    "top_level_missing_keys": "version: 1\ntask: t\n",
    "top_level_not_a_mapping": "- version: 1\n",
    "version_2": "version: 2\ntask: t\nbundle: t.bundle\ntree: {fail: }\n",
    "version_quoted": 'version: "1"\ntask: t\nbundle: t.bundle\ntree: {fail: }\n',
    "version_bool": "version: true\ntask: t\nbundle: t.bundle\ntree: {fail: }\n",
    "task_name_with_space": "version: 1\ntask: open valve\nbundle: t.bundle\ntree: {fail: }\n",
    "bundle_blank": "version: 1\ntask: t\nbundle: '  '\ntree: {fail: }\n",
    "bundle_not_a_string": "version: 1\ntask: t\nbundle: 3\ntree: {fail: }\n",
    "tree_empty": "version: 1\ntask: t\nbundle: t.bundle\ntree:\n",
    "tree_is_a_list": _tree("- navigate: {}\n- fail: {}\n"),
    "unknown_node_type": _tree("sequence:\n  children:\n    - navgate: {timeout_s: 120}\n"),
    "unknown_composite": _tree("sequnce:\n  children:\n    - navigate: {}\n"),
    "unknown_bare_type": _tree("sequence:\n  children:\n    - xyzzy\n"),
    "unknown_parameter": _tree("navigate: {timout_s: 120}\n"),
    "misspelt_required_parameter": _tree("move_named: {pos: stow}\n"),
    "unknown_nested_parameter": _tree("ipe:\n  alpha:\n    translation_mm: 0.002\n"),
    "parameter_of_node_without_parameters": _tree("fail: {reason: NAV_FAILED}\n"),
    "timeout_quoted": _tree('navigate: {timeout_s: "120"}\n'),
    "timeout_not_a_number": _tree('navigate: {timeout_s: "abc"}\n'),
    "timeout_negative": _tree("navigate: {timeout_s: -1}\n"),
    "timeout_infinite": _tree("navigate: {timeout_s: .inf}\n"),
    "timeout_over_24_h": _tree("navigate: {timeout_s: 86401}\n"),
    "speed_scale_over_1": _tree("plan_and_execute: {speed_scale: 1.5}\n"),
    "alpha_not_a_mapping": _tree("ipe: {alpha: 3}\n"),
    "alpha_zero": _tree("ipe: {alpha: {translation_m: 0}}\n"),
    "alpha_bool": _tree("ipe: {alpha: {rotation_deg: true}}\n"),
    "search_angle_zero": _tree("ipe: {search_yaw_deg: [25, 0]}\n"),
    "search_angle_over_90": _tree("ipe: {search_yaw_deg: [95]}\n"),
    "search_angles_too_many": _tree("ipe: {search_yaw_deg: [1, 2, 3, 4, 5, 6, 7, 8, 9]}\n"),
    "pose_not_a_string": _tree("move_named: {pose: 3}\n"),
    "name_two_lines": _tree('stop_arm: {name: "a\\nb"}\n'),
    "name_empty": _tree("stop_arm: {name: ''}\n"),
    "name_too_long": _tree(f"stop_arm: {{name: {'n' * 81}}}\n"),
    "retry_attempts_zero": _tree("retry: {attempts: 0, child: {fail: }}\n"),
    "retry_attempts_bool": _tree("retry: {attempts: true, child: {fail: }}\n"),
    "retry_attempts_fraction": _tree("retry: {attempts: 2.5, child: {fail: }}\n"),
    "retry_attempts_over_max": _tree("retry: {attempts: 101, child: {fail: }}\n"),
    "retry_without_attempts": _tree("retry: {child: {fail: }}\n"),
    "move_named_without_pose": _tree("move_named: {}\n"),
    "move_named_null_parameters": _tree("sequence:\n  children:\n    - move_named:\n"),
    "move_named_bare": _tree("sequence:\n  children:\n    - move_named\n"),
    "parameters_not_a_mapping": _tree("navigate: 120\n"),
    "leaf_with_children": _tree("navigate:\n  timeout_s: 3\n  children:\n    - fail: {}\n"),
    "leaf_with_child": _tree("navigate: {child: {fail: }}\n"),
    "composite_without_children": _tree("sequence: {name: empty}\n"),
    "composite_null_parameters": _tree("sequence:\n"),
    "composite_bare": _tree("selector:\n  children:\n    - sequence\n"),
    "composite_children_empty": _tree("sequence: {children: []}\n"),
    "composite_children_a_mapping": _tree("sequence:\n  children: {fail: }\n"),
    "composite_children_null": _tree("sequence:\n  children:\n"),
    "composite_with_child": _tree("sequence: {child: {fail: }}\n"),
    "decorator_child_a_list": _tree("retry:\n  attempts: 3\n  child:\n    - ipe: {}\n"),
    "decorator_with_children": _tree("retry: {attempts: 3, children: [ipe: {}]}\n"),
    "decorator_without_child": _tree("retry: {attempts: 3}\n"),
    "decorator_child_null": _tree("retry: {attempts: 3, child: }\n"),
    "node_with_two_type_keys": _tree("sequence:\n  children:\n    - navigate: {}\n      ipe: {}\n"),
    "parameter_at_node_level": _tree("sequence:\n  children:\n    - navigate:\n      timeout_s: 3\n"),
    "node_a_number": _tree("sequence:\n  children:\n    - 5\n"),
    "node_a_list": _tree("sequence:\n  children:\n    - [fail]\n"),
    "node_empty_mapping": _tree("sequence:\n  children:\n    - {}\n"),
    "deep_error": _tree("selector:\n  children:\n    - sequence:\n        children:\n"
                        "          - retry: {attempts: 2, child: {ipe: {timeout_s: 0}}}\n"),
}

#: rejected by `mmpa validate`, beyond what the schema can express: (file text, "schema accepts" | "YAML parse fails")
BEYOND_SCHEMA: dict[str, tuple[str, str]] = {
    "bundle_missing": ("version: 1\ntask: t\nbundle: none.bundle\ntree: {fail: }\n", "schema accepts"),
    "bundle_is_a_file": ("version: 1\ntask: t\nbundle: t.yaml\ntree: {fail: }\n", "schema accepts"),
    "bundle_contents_broken": ("version: 1\ntask: t\nbundle: broken.bundle\ntree: {fail: }\n", "schema accepts"),
    "named_pose_unknown_to_the_robot": (_tree("move_named: {pose: stwo}\n"), "schema accepts"),
    "alias": (_tree("sequence:\n  children:\n    - navigate: &nav {timeout_s: 3}\n    - navigate: *nav\n"),
              "schema accepts"),
    "merge_key": (_tree("stop_arm: {<<: {timeout_s: 2}}\n"), "schema accepts"),
    "nan": (_tree("navigate: {timeout_s: .nan}\n"), "schema accepts"),
    "inf_without_upper_bound": (_tree("ipe: {alpha: {translation_m: .inf}}\n"), "schema accepts"),
    "whole_float_attempts": (_tree("retry: {attempts: 2.0, child: {fail: }}\n"), "schema accepts"),
    "whole_float_version": ("version: 1.0\ntask: t\nbundle: t.bundle\ntree: {fail: }\n", "schema accepts"),
    "duplicate_key": (_tree("navigate: {timeout_s: 1, timeout_s: 2}\n"), "YAML parse fails"),
    "python_tag": (_tree("fail: !!python/object/apply:os.getcwd []\n"), "YAML parse fails"),
    "custom_tag": (_tree("navigate: {timeout_s: !secs 3}\n"), "YAML parse fails"),
}


def _check_jsonschema(schema: Path, files: list[Path]) -> dict[str, str]:
    """check-jsonschema's verdict per file name: "ok", "invalid" (schema) or "unparsable" (YAML), offline."""
    closed = "http://127.0.0.1:9"
    env = {**os.environ, "HTTP_PROXY": closed, "HTTPS_PROXY": closed, "http_proxy": closed, "https_proxy": closed,
           "NO_PROXY": "", "no_proxy": ""}
    proc = subprocess.run([str(CHECK_JSONSCHEMA), "--output-format", "json", "--color", "never", "--schemafile",
                           str(schema), *map(str, files)], capture_output=True, text=True, env=env, timeout=120)
    out = json.loads(proc.stdout)
    verdict = {Path(f).name: "ok" for f in files}
    for e in out.get("errors", []):
        verdict[Path(e["filename"]).name] = "invalid"
    for e in out.get("parse_errors", []):
        verdict[Path(e["filename"]).name] = "unparsable"
    assert proc.returncode == (0 if set(verdict.values()) == {"ok"} else 1), proc.stderr
    return verdict


def _mmpa_validate(files: list[Path]) -> dict[str, bool]:
    """`mmpa validate` (sim robot's named poses, bundle checks) per file name: True when valid."""
    result = CliRunner().invoke(app, ["validate", *map(str, files)])
    lines = result.output.splitlines()
    valid = {f.name: f"{f}: ok" in lines for f in files}
    assert result.exit_code == (0 if all(valid.values()) else 1), result.output
    return valid


@pytest.fixture()
def fixture_dir(tmp_path: Path) -> Path:
    """A directory with a sound bundle ``t.bundle`` and a broken one ``broken.bundle``."""
    save_bundle(make_small_bundle(task="t"), tmp_path / "t.bundle")
    broken = save_bundle(make_small_bundle(task="t"), tmp_path / "broken.bundle")
    csv = broken / "path.csv"
    csv.write_text(csv.read_text().replace("0.5", "0.6", 1))          # checksum mismatch
    (tmp_path / "t.yaml").write_text(HEADER + "  fail: {}\n")           # a file where a bundle should be
    return tmp_path


def _write(directory: Path, cases: dict[str, str]) -> list[Path]:
    paths = []
    for name, text in cases.items():
        path = directory / f"{name}.yaml"
        path.write_text(text)
        paths.append(path)
    return paths


# ------------------------------------------------------------------------------ the committed schema

def test_committed_schema_is_current() -> None:
    """CI: `mmpa schema task` equals schemas/task.schema.json (regenerate it when node types change)."""
    assert ts.COMMITTED_SCHEMA == REPO / "schemas" / "task.schema.json"
    assert ts.COMMITTED_SCHEMA.read_text() == ts.schema_text(), \
        "schemas/task.schema.json is stale: run `mmpa schema task > schemas/task.schema.json`"


def test_mmpa_schema_task_prints_the_schema() -> None:
    result = CliRunner().invoke(app, ["schema", "task"])
    assert result.exit_code == 0
    assert result.output == ts.schema_text()
    assert CliRunner().invoke(app, ["schema", "nope"]).exit_code == 2


def test_schema_has_a_def_per_node_type_and_is_recursive() -> None:
    schema = ts.task_schema()
    defs = schema["$defs"]
    assert schema["required"] == ["version", "task", "bundle", "tree"] and schema["additionalProperties"] is False
    assert [r["$ref"] for r in defs["node"]["oneOf"]] == [f"#/$defs/node_{n}" for n in NODE_TYPES] + ["#/$defs/node_bare"]
    for name, node_type in NODE_TYPES.items():
        params = defs[f"params_{name}"]
        assert params["additionalProperties"] is False
        assert set(params["properties"]) - {"children", "child"} == set(node_type.param_names)
    assert defs["params_sequence"]["properties"]["children"]["items"] == {"$ref": "#/$defs/node"}
    assert defs["params_retry"]["properties"]["child"]["$ref"] == "#/$defs/node"
    assert defs["params_retry"]["required"] == ["attempts", "child"]
    assert defs["params_navigate"]["properties"]["timeout_s"]["default"] == 120.0       # pydantic's defaults, for hover
    assert defs["node_bare"]["enum"] == ["navigate", "ipe", "adapt_path", "plan_and_execute", "stop_arm", "fail"]


def test_an_unknown_validator_is_a_gap_not_a_silent_omission() -> None:
    from pydantic import field_validator

    class EvenParams(NodeParams):
        count: int = 2

        @field_validator("count")
        @classmethod
        def _even(cls, v: int) -> int:
            if v % 2:
                raise ValueError("must be even")
            return v

    with pytest.raises(ts.SchemaGapError, match="EvenParams._even validates"):
        ts.task_schema({"even": NodeType("even", NodeKind.LEAF, EvenParams)})


# ------------------------------------------------------------------------- check-jsonschema vs mmpa validate

def test_check_jsonschema_accepts_every_task_in_the_repository() -> None:
    tasks = sorted((REPO / "tasks").glob("*.yaml"))
    assert tasks
    assert set(_check_jsonschema(ts.COMMITTED_SCHEMA, tasks).values()) == {"ok"}


def test_check_jsonschema_accepts_valid_shorthands(tmp_path: Path) -> None:
    valid = {"bare_leaves_and_null_parameters": _tree("sequence:\n  children:\n    - adapt_path\n    - fail:\n"
                                                      "    - navigate: {}\n    - ipe: {search_yaw_deg: []}\n"),
             "named_nodes": _tree("selector: {name: top, children: [{retry: {attempts: 100, child: {stop_arm: }}}]}\n")}
    save_bundle(make_small_bundle(task="t"), tmp_path / "t.bundle")
    files = _write(tmp_path, valid)
    assert all(_mmpa_validate(files).values())
    assert set(_check_jsonschema(ts.COMMITTED_SCHEMA, files).values()) == {"ok"}


def test_check_jsonschema_rejects_what_mmpa_validate_rejects_for_structure_or_parameters(fixture_dir: Path) -> None:
    files = _write(fixture_dir, STRUCTURE_OR_PARAMETERS)
    assert not any(_mmpa_validate(files).values())
    verdict = _check_jsonschema(ts.COMMITTED_SCHEMA, files)
    assert {n: v for n, v in verdict.items() if v != "invalid"} == {}


def test_what_the_schema_cannot_express_is_still_rejected_by_mmpa_validate(fixture_dir: Path) -> None:
    """:data:`BEYOND_SCHEMA` (module docstring): `mmpa validate` rejects each; the schema accepts it or
    check-jsonschema's YAML parser fails, exactly as listed (a schema that learns one fails this test: move it)."""
    files = _write(fixture_dir, {name: text for name, (text, _) in BEYOND_SCHEMA.items()})
    assert not any(_mmpa_validate(files).values())
    verdict = _check_jsonschema(ts.COMMITTED_SCHEMA, files)
    expected = {f"{name}.yaml": {"schema accepts": "ok", "YAML parse fails": "unparsable"}[how]
                for name, (_, how) in BEYOND_SCHEMA.items()}
    assert verdict == expected


# ------------------------------------------------------------------------------ the editor's first line

def test_modeline_is_relative_inside_the_source_tree_and_a_uri_outside(tmp_path: Path) -> None:
    assert ts.schema_modeline(REPO / "tasks") == "# yaml-language-server: $schema=../schemas/task.schema.json"
    assert ts.schema_modeline(REPO) == "# yaml-language-server: $schema=schemas/task.schema.json"
    assert ts.schema_modeline(tmp_path) == f"# yaml-language-server: $schema={ts.COMMITTED_SCHEMA.as_uri()}"
    assert ts.schema_modeline(tmp_path, schema=tmp_path / "absent.json") is None


def test_teach_writes_the_modeline_first_and_the_file_still_validates(tmp_path: Path) -> None:
    from mmpa_bt.app.progress import ProgressPrinter
    from mmpa_bt.app.teach import _write_task
    from mmpa_bt.robot_config import load_robot_config

    b = make_small_bundle(task="t")
    result = _write_task("t", tmp_path, load_robot_config(), b.T_map_mobile, b.sampling_q, b.T_base_tcp_sampling,
                         b.reference_frame, b.reference, b.path, demo="test", printer=ProgressPrinter(quiet=True))
    first = result.task_file.read_text().splitlines()[0]
    assert first == f"# yaml-language-server: $schema={ts.COMMITTED_SCHEMA.as_uri()}"
    assert _mmpa_validate([result.task_file]) == {"t.yaml": True}
    assert _check_jsonschema(ts.COMMITTED_SCHEMA, [result.task_file]) == {"t.yaml": "ok"}
