"""The JSON Schema of task files (``mmpa schema task``), for editor completion and inline errors.

Generated from the registry of node types (``mmpa_bt.app.tree.NODE_TYPES``): every node type's
parameter model gives its pydantic ``model_json_schema`` (descriptions, defaults, bounds, units
in the names); the structure is added around it: composites take ``children`` (a list of at least
one node), decorators one ``child``, leaves neither. ``$defs`` holds one ``node_<type>`` entry per
node type (a mapping with that single key) and ``node`` is the ``oneOf`` over them, plus the bare
type name shorthand (``- adapt_path``) of leaves that need no parameter. The top level holds
``version``, ``task``, ``bundle`` and ``tree`` (DESIGN.md §5).

Parameter checks written as pydantic ``field_validator`` functions are not in pydantic's schema;
:data:`VALIDATOR_SCHEMAS` adds each one's JSON Schema equivalent, and a validator it does not
know makes :func:`task_schema` raise :class:`SchemaGapError` (so a new validator cannot be
silently missing from the schema). What a schema cannot check at all (YAML tags, aliases,
duplicate keys, NaN, the bundle's contents, the robot's named poses) stays with ``mmpa validate``.

The committed copy is ``schemas/task.schema.json`` (:data:`COMMITTED_SCHEMA`); a test checks that
it equals :func:`schema_text`. ``mmpa teach`` points its task files at it
(:func:`schema_modeline`), which VS Code's YAML extension (yaml-language-server) follows.
"""

from __future__ import annotations

import copy
import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from mmpa_bt.task.nodes import NodeKind, NodeType
from mmpa_bt.task.taskfile import _TASK_NAME_RE, SUPPORTED_VERSION, TOP_LEVEL_KEYS

__all__ = ["COMMITTED_SCHEMA", "SchemaGapError", "VALIDATOR_SCHEMAS", "schema_modeline", "schema_text", "task_schema"]

#: the committed schema in the source tree (absent from an installed wheel)
COMMITTED_SCHEMA = Path(__file__).resolve().parents[2] / "schemas" / "task.schema.json"
SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
_REF = "#/$defs/{model}"


class SchemaGapError(RuntimeError):
    """A parameter model has a validator whose rule the schema generator does not know."""


def _one_line_pattern(field_schema: dict[str, Any]) -> None:
    """``NodeParams.name``: one line, no control characters (its string branch gets a pattern)."""
    for branch in field_schema.get("anyOf", [field_schema]):
        if branch.get("type") == "string":
            branch["pattern"] = "^[^\\u0000-\\u001f\\u007f]*$"


def _search_angles(field_schema: dict[str, Any]) -> None:
    """``IPEParams.search_yaw_deg``: every angle non-zero and within +-90 deg."""
    field_schema["items"] = {"type": "number", "minimum": -90.0, "maximum": 90.0, "not": {"const": 0}}


#: ``field_validator`` name -> (field it checks, how to write its rule into that field's schema)
VALIDATOR_SCHEMAS: dict[str, tuple[str, Callable[[dict[str, Any]], None]]] = {
    "_one_line": ("name", _one_line_pattern),
    "_search_angles": ("search_yaw_deg", _search_angles),
}


def _models_in(model: type[BaseModel]) -> list[type[BaseModel]]:
    """``model`` and every pydantic model its fields nest (depth first, each once)."""
    seen: list[type[BaseModel]] = []

    def visit(m: type[BaseModel]) -> None:
        if m in seen:
            return
        seen.append(m)
        for f in m.model_fields.values():
            if isinstance(f.annotation, type) and issubclass(f.annotation, BaseModel):
                visit(f.annotation)

    visit(model)
    return seen


def _params_schema(model: type[BaseModel], defs: dict[str, Any]) -> dict[str, Any]:
    """The JSON Schema of one parameter model with its validators' rules; nested models go to ``defs``."""
    schema = copy.deepcopy(model.model_json_schema(ref_template=_REF, mode="validation"))
    nested = schema.pop("$defs", {})
    for m in _models_in(model):
        decorators = m.__pydantic_decorators__
        if decorators.model_validators:
            raise SchemaGapError(f"{m.__name__} has model validators {sorted(decorators.model_validators)}: "
                                 "write their rule into mmpa_bt.app.task_schema")
        target = schema if m is model else nested.get(m.__name__)
        for name, dec in decorators.field_validators.items():
            if name not in VALIDATOR_SCHEMAS or VALIDATOR_SCHEMAS[name][0] not in dec.info.fields:
                raise SchemaGapError(f"{m.__name__}.{name} validates {list(dec.info.fields)}: add its rule to "
                                     "mmpa_bt.app.task_schema.VALIDATOR_SCHEMAS")
            field_name, write_rule = VALIDATOR_SCHEMAS[name]
            if target is not None and field_name in target.get("properties", {}):
                write_rule(target["properties"][field_name])
    for name, sub in nested.items():
        if name in defs and defs[name] != sub:
            raise SchemaGapError(f"two different parameter models are both named {name!r}")
        defs[name] = sub
    return schema


def _node_def(node_type: NodeType, params_ref: str, has_required: bool) -> dict[str, Any]:
    """``node_<type>``: a mapping whose one key is the type; its value the parameters (null: defaults)."""
    value: dict[str, Any] = {"$ref": params_ref}
    if node_type.kind is NodeKind.LEAF and not has_required:
        value = {"anyOf": [{"$ref": params_ref}, {"type": "null"}]}
    return {"type": "object", "description": node_type.params_model.__doc__ or node_type.name,
            "properties": {node_type.name: value}, "required": [node_type.name], "additionalProperties": False}


def task_schema(node_types: Mapping[str, NodeType] | None = None) -> dict[str, Any]:
    """The task-file JSON Schema (draft 2020-12) for ``node_types`` (default: the application's registry)."""
    if node_types is None:
        from mmpa_bt.app.tree import NODE_TYPES

        node_types = NODE_TYPES
    defs: dict[str, Any] = {}
    node_refs: list[dict[str, str]] = []
    bare: list[str] = []
    for node_type in node_types.values():
        params = _params_schema(node_type.params_model, defs)
        required = list(params.get("required", []))
        if node_type.kind is NodeKind.COMPOSITE:
            params["properties"]["children"] = {"type": "array", "minItems": 1, "items": {"$ref": "#/$defs/node"},
                                                "description": "the child nodes, ticked in order"}
            params["required"] = [*required, "children"]
        elif node_type.kind is NodeKind.DECORATOR:
            params["properties"]["child"] = {"$ref": "#/$defs/node", "description": "the one child node"}
            params["required"] = [*required, "child"]
        params_name = f"params_{node_type.name}"
        defs[params_name] = params
        has_required = bool(params.get("required"))
        defs[f"node_{node_type.name}"] = _node_def(node_type, f"#/$defs/{params_name}", has_required)
        node_refs.append({"$ref": f"#/$defs/node_{node_type.name}"})
        if node_type.kind is NodeKind.LEAF and not has_required:
            bare.append(node_type.name)
    defs["node_bare"] = {"enum": bare, "description": "a leaf that needs no parameter, by its type alone"}
    defs["node"] = {"description": "a tree node: a mapping with exactly one key, its node type (known: "
                                   + ", ".join(node_types) + ")",
                    "oneOf": [*node_refs, {"$ref": "#/$defs/node_bare"}]}
    assert tuple(TOP_LEVEL_KEYS) == ("version", "task", "bundle", "tree"), "update the top-level schema"
    return {
        "$schema": SCHEMA_DIALECT,
        "$comment": "generated by `mmpa schema task` (mmpa_bt.app.task_schema); do not edit by hand",
        "title": "mmpa-bt task file",
        "description": "A task tree (DESIGN.md §5). `mmpa validate` also checks what a schema cannot: "
                       "the bundle's contents, the robot's named poses, YAML tags, aliases and duplicate keys.",
        "type": "object",
        "properties": {
            "version": {"type": "integer", "const": SUPPORTED_VERSION, "description": "task file format version"},
            "task": {"type": "string", "pattern": _TASK_NAME_RE.pattern,
                     "description": "the task's name: letters, digits, '_', '-' or '.'"},
            "bundle": {"type": "string", "pattern": "^[^\\u0000]*\\S[^\\u0000]*$",
                       "description": "the taught bundle directory, relative to this file"},
            "tree": {"$ref": "#/$defs/node", "description": "the root node"},
        },
        "required": list(TOP_LEVEL_KEYS),
        "additionalProperties": False,
        "$defs": defs,
    }


def schema_text(node_types: Mapping[str, NodeType] | None = None) -> str:
    """:func:`task_schema` as the committed file's text (2-space JSON, a final newline)."""
    return json.dumps(task_schema(node_types), indent=2, ensure_ascii=False) + "\n"


def schema_modeline(task_dir: Path, schema: Path = COMMITTED_SCHEMA) -> str | None:
    """The ``# yaml-language-server: $schema=...`` line for a task file written in ``task_dir``.

    The path is relative to ``task_dir`` when both lie in the same source tree (the schema's
    repository), else the schema's absolute ``file://`` URI; None when ``schema`` does not exist
    (an installed package without the source tree: run ``mmpa schema task`` to get one).
    """
    if not schema.is_file():
        return None
    root = schema.resolve().parents[1]
    task_dir = Path(task_dir).resolve()
    if task_dir == root or root in task_dir.parents:
        ref = Path(os.path.relpath(schema.resolve(), task_dir)).as_posix()
    else:
        ref = schema.resolve().as_uri()
    return f"# yaml-language-server: $schema={ref}"
