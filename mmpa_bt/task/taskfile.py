"""Task file (operator-edited YAML) -> validated :class:`TaskSpec`.

The format is DESIGN.md §5::

    version: 1
    task: open_valve
    bundle: open_valve.bundle        # directory, relative to this file
    tree:
      selector:
        name: do_or_recover
        children:
          - navigate: {timeout_s: 120}
          - retry: {attempts: 5, child: {ipe: {}}}
          - fail:                    # null parameters = all defaults

A node is a mapping with exactly one key, its type (one of the ``node_types`` the caller
passes; the application's are ``mmpa_bt.app.tree.NODE_TYPES``), whose value is the node's
parameters (a mapping, or empty for defaults); a bare type name (``- adapt_path``) is
accepted as shorthand for ``- adapt_path: {}``. Composites take ``children`` (a list of
at least one node), decorators one ``child`` node, leaves none.

Parsing composes the YAML with ``yaml.SafeLoader`` (no Python objects are ever
constructed) and keeps the line and column of every key and value. Limits (a task file is
written by hand, so anything near them is an attack or an accident): at most
``MAX_TASK_FILE_BYTES`` (refused before reading), ``safe_yaml.MAX_DEPTH`` nested YAML
collections (a tree level takes about three), integers that Python can read, and the bounds
of the node schemas (``mmpa_bt.task.nodes``: retry attempts, timeouts). The whole file is
checked and *every* problem is collected before anything is returned; each reads
``path:line:col: message`` with 1-based line and column. Rejected: tags other than
the plain YAML scalars/collections (``!!python/object``, ``!!binary``, custom ``!tags``),
aliases/anchors (``*ref``), merge keys (``<<``), duplicate keys and non-string keys.
Every YAML error (syntax, a character YAML forbids, nesting, a value that cannot be read,
text that is not UTF-8) is reported as ``path:line:col: message``.

Public: :func:`load_task` (raises :class:`TaskFileError`) and :func:`validate_task`
(returns the list of problems); both take the node types a tree may use as ``node_types``
(name -> :class:`~mmpa_bt.task.nodes.NodeType`, in the order "known: ..." lists them).
Imports only stdlib, yaml, pydantic and the bounded YAML loader (``mmpa_bt.task.safe_yaml``).
"""

from __future__ import annotations

import difflib
import os
import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError
from yaml.constructor import SafeConstructor
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from mmpa_bt.errors import TaskDefinitionError
from mmpa_bt.task.nodes import (
    STRUCTURAL_KEYS,
    NodeKind,
    NodeParams,
    NodeType,
    named_pose_fields,
)
from mmpa_bt.task.safe_yaml import (
    MAX_DEPTH,
    FileLimitError,
    LimitedLoader,
    YamlLimitError,
    error_position,
    read_text_limited,
    scalar_problem,
)

SUPPORTED_VERSION = 1
#: a task file larger than this is refused unread (the example is 1 KiB; 256 KiB composes in ~2 s)
MAX_TASK_FILE_BYTES = 256 * 1024
TOP_LEVEL_KEYS: tuple[str, ...] = ("version", "task", "bundle", "tree")
_TASK_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")

_YAML_TAG = "tag:yaml.org,2002:"
_ALLOWED_TAGS = frozenset(
    _YAML_TAG + t for t in ("null", "bool", "int", "float", "str", "timestamp", "map", "seq")
)
_NULL_TAG = _YAML_TAG + "null"
_STR_TAG = _YAML_TAG + "str"
_MERGE_TAG = _YAML_TAG + "merge"

#: Callback that checks a bundle directory; returns problems as "file: field: message".
BundleCheck = Callable[[Path], list[str]]


# --------------------------------------------------------------------------- results


@dataclass(frozen=True, order=True)
class Problem:
    """One problem in a task file; ``line``/``col`` are 1-based (None: whole file)."""

    file: str
    line: int | None
    col: int | None
    message: str

    def __str__(self) -> str:
        message = self.message.translate(_ONE_LINE)   # one line, whatever the file contained
        if self.line is None:
            return f"{self.file}: {message}"
        return f"{self.file}:{self.line}:{self.col}: {message}"


#: every character str.splitlines() breaks at (and DEL), written as an escape
_ONE_LINE = {c: f"\\x{c:02x}" if c < 256 else f"\\u{c:04x}" for c in [*range(32), 127, 0x85, 0x2028, 0x2029]}


class TaskFileError(TaskDefinitionError):
    """The task file is invalid; ``problems`` lists everything that is wrong."""

    def __init__(self, problems: Sequence[Problem]):
        self.problems: list[Problem] = list(problems)
        super().__init__("\n".join(str(p) for p in self.problems))


@dataclass(frozen=True)
class SourcePos:
    """Where a node is written: task file and 1-based line/column of its type key."""

    file: str
    line: int
    col: int

    def __str__(self) -> str:
        return f"{self.file}:{self.line}:{self.col}"


@dataclass(frozen=True)
class NodeSpec:
    """A validated tree node: its node type's name and kind, parameters, children, position."""

    type: str
    kind: NodeKind
    params: NodeParams
    children: tuple[NodeSpec, ...]
    pos: SourcePos

    @property
    def name(self) -> str:
        """Display name: the ``name`` parameter, else the node type."""
        return self.params.name or self.type

    def walk(self) -> Iterator[NodeSpec]:
        """This node and all its descendants, depth first, in file order."""
        yield self
        for child in self.children:
            yield from child.walk()


@dataclass(frozen=True)
class TaskSpec:
    """A validated task file. ``bundle`` is the resolved absolute bundle directory."""

    path: Path
    version: int
    task: str
    bundle: Path
    tree: NodeSpec

    def nodes(self) -> Iterator[NodeSpec]:
        return self.tree.walk()


# ------------------------------------------------------------------------- YAML layer


class _TaskLoader(LimitedLoader):
    """Depth-capped SafeLoader that records aliases instead of resolving them (no shared/cyclic nodes)."""

    def __init__(self, stream: str):
        super().__init__(stream)
        self.alias_marks: list[yaml.Mark] = []

    def compose_node(self, parent: Node | None, index: Any) -> Node:  # type: ignore[override]
        if self.check_event(yaml.AliasEvent):
            event = self.get_event()
            self.alias_marks.append(event.start_mark)
            return ScalarNode(_NULL_TAG, "", event.start_mark, event.end_mark)
        return self._compose_bounded(parent, index)


def _suggest(word: str, candidates: Sequence[str]) -> str:
    """'; did you mean 'x'?' for the closest candidate, or ''."""
    match = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.6)
    return f"; did you mean '{match[0]}'?" if match else ""


def _short(value: Any, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _is_null(node: Node | None) -> bool:
    return node is None or (isinstance(node, ScalarNode) and node.tag == _NULL_TAG)


def _kind_of(node: Node) -> str:
    if isinstance(node, MappingNode):
        return "a mapping"
    if isinstance(node, SequenceNode):
        return "a list"
    if _is_null(node):
        return "nothing (null)"
    return f"the scalar {node.value!r}"


class _Analysis:
    """One pass over a composed task document, collecting problems."""

    def __init__(
        self,
        label: str,
        base_dir: Path,
        node_types: Mapping[str, NodeType],
        named_poses: set[str] | None,
        check_bundle: BundleCheck | None,
        require_bundle: bool,
    ):
        self.label = label
        self.base_dir = base_dir
        self.node_types = node_types
        self.named_poses = named_poses
        self.check_bundle = check_bundle
        self.require_bundle = require_bundle
        self.problems: list[Problem] = []
        self._bad: set[int] = set()  # ids of nodes already reported (bad tag etc.)
        self._constructor = SafeConstructor()

    # -- reporting
    def add(self, node_or_mark: Node | yaml.Mark | None, message: str) -> None:
        if node_or_mark is None:
            self.problems.append(Problem(self.label, None, None, message))
            return
        mark = node_or_mark.start_mark if isinstance(node_or_mark, Node) else node_or_mark
        self.problems.append(Problem(self.label, mark.line + 1, mark.column + 1, message))

    # -- hygiene pass: tags, keys, values
    def check_hygiene(self, node: Node) -> None:
        """Report disallowed tags, unreadable values, merge keys, non-string and duplicate keys, everywhere."""
        if node.tag not in _ALLOWED_TAGS:
            tag = node.tag.replace(_YAML_TAG, "!!")
            self.add(node, f"tag '{tag}' is not allowed: task files use plain YAML values only")
            self._bad.add(id(node))
            return
        if isinstance(node, ScalarNode):
            try:
                self._constructor.construct_object(node)
            except (ValueError, OverflowError) as exc:   # a 5000-digit integer, an impossible date
                self.add(node, scalar_problem(node, exc))
                self._bad.add(id(node))
            return
        if isinstance(node, SequenceNode):
            for item in node.value:
                self.check_hygiene(item)
        elif isinstance(node, MappingNode):
            seen: dict[str, Node] = {}
            for key_node, value_node in node.value:
                if key_node.tag == _MERGE_TAG:
                    self.add(key_node, "merge keys ('<<') are not supported in task files")
                    self._bad.add(id(key_node))
                    continue
                self.check_hygiene(key_node)
                if id(key_node) in self._bad:
                    continue
                if not (isinstance(key_node, ScalarNode) and key_node.tag == _STR_TAG):
                    self.add(key_node, f"keys must be strings, got {_kind_of(key_node)}")
                    self._bad.add(id(key_node))
                    continue
                first = seen.get(key_node.value)
                if first is not None:
                    self.add(
                        key_node,
                        f"duplicate key '{key_node.value}' "
                        f"(first at line {first.start_mark.line + 1})",
                    )
                else:
                    seen[key_node.value] = key_node
                self.check_hygiene(value_node)

    # -- helpers
    def items(self, node: MappingNode) -> list[tuple[str, Node, Node]]:
        """(key, key node, value node) for every well-formed string key; first wins."""
        out: list[tuple[str, Node, Node]] = []
        seen: set[str] = set()
        for key_node, value_node in node.value:
            if id(key_node) in self._bad or key_node.value in seen:
                continue
            seen.add(key_node.value)
            out.append((key_node.value, key_node, value_node))
        return out

    def to_python(self, node: Node) -> Any:
        """Plain Python value of a hygienic node (reported nodes become None)."""
        if id(node) in self._bad:
            return None
        if isinstance(node, MappingNode):
            return {k: self.to_python(v) for k, _, v in self.items(node)}
        if isinstance(node, SequenceNode):
            return [self.to_python(item) for item in node.value]
        return self._constructor.construct_object(node)

    def is_bad(self, node: Node) -> bool:
        """True if this node or a descendant was already reported."""
        if id(node) in self._bad:
            return True
        if isinstance(node, SequenceNode):
            return any(self.is_bad(i) for i in node.value)
        if isinstance(node, MappingNode):
            return any(self.is_bad(k) or self.is_bad(v) for k, v in node.value)
        return False

    # -- top level
    def check_document(self, root: Node | None) -> TaskSpec | None:
        if root is None:
            self.add(None, "the task file is empty")
            return None
        self.check_hygiene(root)
        if not isinstance(root, MappingNode):
            self.add(root, "a task file is a mapping with keys " + ", ".join(TOP_LEVEL_KEYS))
            return None
        present: dict[str, tuple[Node, Node]] = {}
        for key, key_node, value_node in self.items(root):
            if key in TOP_LEVEL_KEYS:
                present[key] = (key_node, value_node)
            else:
                hint = _suggest(key, TOP_LEVEL_KEYS) or (
                    " (expected " + ", ".join(TOP_LEVEL_KEYS) + ")"
                )
                self.add(key_node, f"unknown top-level key '{key}'{hint}")
        for key in TOP_LEVEL_KEYS:
            if key not in present:
                self.add(root, f"missing required top-level key '{key}'")

        version = self.check_version(*present["version"]) if "version" in present else None
        task = self.check_task_name(*present["task"]) if "task" in present else None
        bundle = self.check_bundle_field(*present["bundle"]) if "bundle" in present else None
        tree = self.check_tree(*present["tree"]) if "tree" in present else None
        if self.problems or version is None or task is None or bundle is None or tree is None:
            return None
        return TaskSpec(
            path=(self.base_dir / Path(self.label).name).resolve(),
            version=version,
            task=task,
            bundle=bundle,
            tree=tree,
        )

    def check_version(self, key_node: Node, value_node: Node) -> int | None:
        if self.is_bad(value_node):
            return None
        value = self.to_python(value_node)
        if type(value) is not int:
            self.add(value_node, f"version must be the integer {SUPPORTED_VERSION}, "
                     f"got {_short(value)}")
            return None
        if value != SUPPORTED_VERSION:
            self.add(value_node, f"unsupported task file version {value}; "
                     f"this mmpa reads version {SUPPORTED_VERSION}")
            return None
        return value

    def check_task_name(self, key_node: Node, value_node: Node) -> str | None:
        if self.is_bad(value_node):
            return None
        value = self.to_python(value_node)
        if not isinstance(value, str) or not _TASK_NAME_RE.match(value):
            self.add(value_node, "task must be a name of letters, digits, '_', '-' or '.', "
                     f"got {_short(value)}")
            return None
        return value

    def check_bundle_field(self, key_node: Node, value_node: Node) -> Path | None:
        if self.is_bad(value_node):
            return None
        value = self.to_python(value_node)
        if not isinstance(value, str) or not value.strip() or "\0" in value:
            self.add(value_node, "bundle must be a directory path (relative to the task "
                     f"file), got {_short(value)}")
            return None
        bundle_dir = (self.base_dir / value).resolve()
        # os.path.exists/isdir: False (not an exception) for a name too long for the system
        if not os.path.exists(bundle_dir) and self.check_bundle is not None:
            recovered = self.check_bundle(bundle_dir)   # may restore an interrupted bundle swap
            if os.path.isdir(bundle_dir):
                for message in recovered:
                    self.add(value_node, f"bundle '{value}': {message}")
                return bundle_dir
        if not os.path.exists(bundle_dir):
            if self.require_bundle:
                self.add(value_node, f"bundle directory '{value}' not found ({bundle_dir}); "
                         "teach the task first (mmpa teach) or fix the path")
                return None
            return bundle_dir
        if not os.path.isdir(bundle_dir):
            self.add(value_node, f"bundle '{value}' is not a directory ({bundle_dir})")
            return None
        if self.check_bundle is not None:
            for message in self.check_bundle(bundle_dir):
                self.add(value_node, f"bundle '{value}': {message}")
        return bundle_dir

    def check_tree(self, key_node: Node, value_node: Node) -> NodeSpec | None:
        if _is_null(value_node):
            self.add(key_node, "tree is empty: give one root node, e.g. 'sequence: {children: "
                     "[...]}'")
            return None
        if isinstance(value_node, SequenceNode):
            self.add(value_node, "tree is one root node, not a list: wrap the nodes in "
                     "'sequence: {children: [...]}'")
            for item in value_node.value:
                self.check_node(item)
            return None
        return self.check_node(value_node)

    # -- nodes
    def check_node(self, node: Node) -> NodeSpec | None:
        """Validate one node (and its subtree); None if anything in it is wrong."""
        if id(node) in self._bad:
            return None  # already reported (disallowed tag)
        n_before = len(self.problems)
        if isinstance(node, ScalarNode) and node.tag == _STR_TAG and node.value:
            type_name, type_key, params_node = node.value, node, None
        elif isinstance(node, MappingNode):
            entries = self.items(node)
            if not entries:
                if not self.is_bad(node):
                    self.add(node, "empty node: write its type as the key, e.g. 'navigate: {}'")
                return None
            type_name, type_key, params_node = self.pick_type_key(entries)
        else:
            self.add(node, "expected a node (a mapping with one node-type key, e.g. "
                     f"'navigate: {{timeout_s: 120}}'), got {_kind_of(node)}")
            return None

        node_type = self.node_types.get(type_name)
        if node_type is None:
            hint = _suggest(type_name, list(self.node_types)) or (
                " (known: " + ", ".join(self.node_types) + ")"
            )
            self.add(type_key, f"unknown node type '{type_name}'{hint}")
            # keep looking for problems in what it would have contained
            if isinstance(params_node, MappingNode):
                for key, _, value in self.items(params_node):
                    if key == "children" and isinstance(value, SequenceNode):
                        for item in value.value:
                            self.check_node(item)
                    elif key == "child":
                        self.check_node(value)
            return None

        param_entries: list[tuple[str, Node, Node]] = []
        if params_node is None or _is_null(params_node):
            pass
        elif isinstance(params_node, MappingNode):
            param_entries = self.items(params_node)
        elif not self.is_bad(params_node):
            example = {
                NodeKind.COMPOSITE: f"{type_name}: {{children: [...]}}",
                NodeKind.DECORATOR: f"{type_name}: {{attempts: 3, child: {{...}}}}",
                NodeKind.LEAF: f"{type_name}: {{}}",
            }[node_type.kind]
            self.add(params_node, f"parameters of '{type_name}' must be a mapping "
                     f"(e.g. '{example}'), got {_kind_of(params_node)}")
            return None

        children = self.check_structure(node_type, type_key, param_entries)
        params = self.check_params(
            node_type, type_key, params_node,
            [(k, kn, vn) for k, kn, vn in param_entries if k not in STRUCTURAL_KEYS],
        )
        if len(self.problems) != n_before or params is None or children is None:
            return None
        mark = type_key.start_mark
        return NodeSpec(
            type=type_name,
            kind=node_type.kind,
            params=params,
            children=tuple(children),
            pos=SourcePos(self.label, mark.line + 1, mark.column + 1),
        )

    def pick_type_key(self, entries: list[tuple[str, Node, Node]]) -> tuple[str, Node, Node]:
        """Choose the node-type key of a node mapping; report any other keys."""
        primary = next((e for e in entries if e[0] in self.node_types), entries[0])
        primary_type = self.node_types.get(primary[0])
        for key, key_node, _ in entries:
            if key_node is primary[1]:
                continue
            if key in self.node_types:
                self.add(key_node, f"a node has exactly one type key, found '{primary[0]}' and "
                         f"'{key}': put each node in its own list item ('- {key}: ...')")
            elif primary_type is not None and (
                key in primary_type.param_names or key in STRUCTURAL_KEYS
            ):
                self.add(key_node, f"'{key}' belongs to '{primary[0]}': indent it under "
                         f"'{primary[0]}:' (parameters go inside the node's mapping)")
            else:
                self.add(key_node, f"unexpected key '{key}' beside node type '{primary[0]}': "
                         "a node mapping has exactly one key, its type"
                         + _suggest(key, list(self.node_types)))
        return primary

    def check_structure(
        self, node_type: NodeType, type_key: Node, entries: list[tuple[str, Node, Node]]
    ) -> list[NodeSpec] | None:
        """Children of a node according to its kind; None if any is wrong."""
        name = node_type.name
        found = {k: (kn, vn) for k, kn, vn in entries if k in STRUCTURAL_KEYS}
        children: list[NodeSpec | None] = []
        ok = True
        if node_type.kind is NodeKind.LEAF:
            for key, (key_node, value_node) in found.items():
                self.add(key_node, f"'{name}' is a leaf node: it takes no '{key}'")
                ok = False
                items = value_node.value if isinstance(value_node, SequenceNode) else [value_node]
                for item in items:
                    self.check_node(item)
            return [] if ok else None

        if node_type.kind is NodeKind.COMPOSITE:
            if "child" in found:
                key_node, value_node = found["child"]
                self.add(key_node, f"'{name}' is a composite: it takes 'children' (a list of "
                         "nodes), not 'child'")
                self.check_node(value_node)
                ok = False
            if "children" not in found:
                if "child" not in found:
                    self.add(type_key, f"'{name}' needs 'children': a list of at least one node")
                return None
            key_node, value_node = found["children"]
            if self.is_bad(value_node) and not isinstance(value_node, SequenceNode):
                return None
            if not isinstance(value_node, SequenceNode):
                self.add(_value_or_key(key_node, value_node),
                         f"'children' of '{name}' must be a list of nodes ('- navigate: {{}}'), "
                         f"got {_kind_of(value_node)}")
                if isinstance(value_node, MappingNode):
                    self.check_node(value_node)
                return None
            if not value_node.value:
                self.add(value_node, f"'children' of '{name}' is empty: give at least one node")
                return None
            children = [self.check_node(item) for item in value_node.value]
        else:  # decorator
            if "children" in found:
                key_node, value_node = found["children"]
                self.add(key_node, f"'{name}' is a decorator: it takes exactly one 'child', "
                         "not 'children'")
                if isinstance(value_node, SequenceNode):
                    for item in value_node.value:
                        self.check_node(item)
                ok = False
            if "child" not in found:
                if "children" not in found:
                    self.add(type_key, f"'{name}' needs 'child': exactly one node")
                return None
            key_node, value_node = found["child"]
            if isinstance(value_node, SequenceNode):
                hint = " (drop the '-')" if len(value_node.value) == 1 else ""
                self.add(value_node, f"'child' of '{name}' is a single node, not a list{hint}")
                for item in value_node.value:
                    self.check_node(item)
                return None
            if _is_null(value_node):
                self.add(key_node, f"'child' of '{name}' is empty: give exactly one node")
                return None
            children = [self.check_node(value_node)]
        if not ok or any(c is None for c in children):
            return None
        return [c for c in children if c is not None]

    def check_params(
        self,
        node_type: NodeType,
        type_key: Node,
        params_node: Node | None,
        entries: list[tuple[str, Node, Node]],
    ) -> NodeParams | None:
        """Validate parameters with the node's pydantic model, mapping errors to marks."""
        data = {key: self.to_python(value) for key, _, value in entries}
        try:
            params = node_type.params_model.model_validate(data)
        except ValidationError as exc:
            errors = exc.errors()
            # a misspelt required key: report the spelling, not also the missing key
            suggested: set[tuple[Any, ...]] = set()
            for e in errors:
                if e["type"] == "extra_forbidden":
                    prefix = tuple(e["loc"][:-1])
                    fields = _fields_at(node_type.params_model, prefix)
                    for match in difflib.get_close_matches(str(e["loc"][-1]), fields, n=1,
                                                           cutoff=0.6):
                        suggested.add(prefix + (match,))
            for error in errors:
                if error["type"] == "missing" and tuple(error["loc"]) in suggested:
                    continue
                self.report_param_error(node_type, type_key, params_node, error)
            return None
        if self.named_poses is not None:
            for field_name in named_pose_fields(node_type.params_model):
                pose = getattr(params, field_name)
                if pose not in self.named_poses:
                    value_node = _locate(params_node, (field_name,))[1] or type_key
                    known = ", ".join(sorted(self.named_poses)) or "none"
                    self.add(value_node, f"'{pose}' is not a named pose of the robot"
                             + _suggest(pose, sorted(self.named_poses))
                             + f" (known: {known})")
                    return None
        return params

    def report_param_error(
        self, node_type: NodeType, type_key: Node, params_node: Node | None, error: dict
    ) -> None:
        loc = tuple(error["loc"])
        dotted = ".".join(str(p) for p in loc)
        name = node_type.name
        key_node, value_node = _locate(params_node, loc)
        if error["type"] == "extra_forbidden":
            fields = _fields_at(node_type.params_model, loc[:-1])
            hint = _suggest(str(loc[-1]), fields) or (
                " (parameters: " + ", ".join(fields) + ")" if fields else " (it takes none)"
            )
            self.add(key_node or type_key, f"unknown parameter '{dotted}' for '{name}'{hint}")
            return
        if error["type"] == "missing":
            parent_key = _locate(params_node, loc[:-1])[0] if len(loc) > 1 else None
            self.add(parent_key or type_key,
                     f"'{name}' needs parameter '{dotted}'")
            return
        target = value_node or key_node or type_key
        if value_node is not None and self.is_bad(value_node):
            return  # already reported (disallowed tag)
        if error["type"] in ("model_type", "model_attributes_type", "dict_type"):
            message = "should be a mapping"
        else:
            message = str(error["msg"])
            if error["type"] == "value_error":
                message = message.removeprefix("Value error, ")
            message = message[:1].lower() + message[1:]
        self.add(target, f"'{name}' parameter '{dotted}': {message}, got "
                 f"{_short(error.get('input'))}")


def _value_or_key(key_node: Node, value_node: Node) -> Node:
    """The value node when it is written in the file, else the key (null values)."""
    return key_node if _is_null(value_node) and value_node.start_mark == value_node.end_mark \
        else value_node


def _locate(node: Node | None, loc: tuple[Any, ...]) -> tuple[Node | None, Node | None]:
    """(key node, value node) for a pydantic location under ``node``; deepest found."""
    key_node: Node | None = None
    for part in loc:
        if isinstance(node, MappingNode):
            match = next((kv for kv in node.value if kv[0].value == part), None)
            if match is None:
                return key_node, None
            key_node, node = match
        elif isinstance(node, SequenceNode) and isinstance(part, int) and part < len(node.value):
            node = node.value[part]
        else:
            return key_node, None
    return key_node, node


def _fields_at(model: type[BaseModel], loc: tuple[Any, ...]) -> list[str]:
    """Field names of the (nested) pydantic model at ``loc``; [] if not a model."""
    current: Any = model
    for part in loc:
        if not (isinstance(current, type) and issubclass(current, BaseModel)):
            return []
        field_info = current.model_fields.get(str(part))
        if field_info is None:
            return []
        current = field_info.annotation
    if isinstance(current, type) and issubclass(current, BaseModel):
        return list(current.model_fields)
    return []


# ---------------------------------------------------------------------------- public


@dataclass
class _Outcome:
    spec: TaskSpec | None
    problems: list[Problem] = field(default_factory=list)


def _analyse(
    path: str | Path,
    node_types: Mapping[str, NodeType],
    named_poses: set[str] | None,
    check_bundle: BundleCheck | None,
    require_bundle: bool,
) -> _Outcome:
    label = str(path)
    file_path = Path(path)
    try:
        text = read_text_limited(file_path, MAX_TASK_FILE_BYTES)
    except FileNotFoundError:
        return _Outcome(None, [Problem(label, None, None, "no such task file")])
    except IsADirectoryError:
        return _Outcome(None, [Problem(label, None, None, "is a directory, not a task file")])
    except FileLimitError as exc:
        return _Outcome(None, [Problem(label, exc.line, exc.col, f"task file {exc.message}")])
    except OSError as exc:
        return _Outcome(None, [Problem(label, None, None, f"cannot read: {exc.strerror}")])

    analysis = _Analysis(label, file_path.resolve().parent, node_types, named_poses, check_bundle,
                         require_bundle)
    loader: _TaskLoader | None = None
    try:
        loader = _TaskLoader(text)          # checks the characters first (ReaderError)
        root = loader.get_single_node()
    except YamlLimitError as exc:
        analysis.add(exc.problem_mark, f"{exc.problem}: a task file nests at most {MAX_DEPTH} YAML collections "
                     f"(a tree level takes about 3)")
        return _Outcome(None, analysis.problems)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        message = f"YAML syntax error: {exc.problem or exc.context}"
        if exc.context and exc.problem and exc.context_mark is not None:
            message += f" ({exc.context} at line {exc.context_mark.line + 1})"
        analysis.add(mark, message)
        return _Outcome(None, analysis.problems)
    except yaml.YAMLError as exc:          # a character YAML does not allow (ReaderError)
        where = error_position(exc, text)
        if isinstance(exc, yaml.reader.ReaderError) and isinstance(exc.character, int):
            reason = f"character #x{exc.character:04x} is not allowed ({exc.reason})"
        else:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        analysis.problems.append(Problem(label, *(where or (None, None)), f"YAML error: {reason}"))
        return _Outcome(None, analysis.problems)
    finally:
        if loader is not None:
            loader.dispose()
    for mark in loader.alias_marks:
        analysis.add(mark, "aliases ('*name') are not supported in task files: write the "
                     "values out")
    spec = analysis.check_document(root)
    unique = list(dict.fromkeys(analysis.problems))  # drop repeats, keep report order
    problems = sorted(unique, key=lambda p: (p.line or 0, p.col or 0))
    return _Outcome(None if problems else spec, problems)


def validate_task(
    path: str | Path,
    check_bundle: BundleCheck | None = None,
    named_poses: set[str] | None = None,
    require_bundle: bool = True,
    *,
    node_types: Mapping[str, NodeType],
) -> list[Problem]:
    """Every problem in the task file at ``path`` (empty list: valid).

    ``node_types``: the node types the tree may use, by task-file name (the
    application's registry ``mmpa_bt.app.tree.NODE_TYPES``; the core keeps none).
    ``check_bundle(bundle_dir)`` is called for an existing bundle directory and returns
    its problems as strings ("file: field: message"); they are reported at the task
    file's ``bundle`` value. ``named_poses``: the robot's named poses; when given, every
    ``move_named`` pose must be one of them. ``require_bundle=False`` accepts a bundle
    directory that does not exist yet (e.g. for ``mmpa show``).
    """
    return _analyse(path, node_types, named_poses, check_bundle, require_bundle).problems


def load_task(
    path: str | Path,
    named_poses: set[str] | None = None,
    check_bundle: BundleCheck | None = None,
    require_bundle: bool = True,
    *,
    node_types: Mapping[str, NodeType],
) -> TaskSpec:
    """Load and validate the task file at ``path``; raises :class:`TaskFileError`.

    Arguments as for :func:`validate_task`.
    """
    outcome = _analyse(path, node_types, named_poses, check_bundle, require_bundle)
    if outcome.problems or outcome.spec is None:
        raise TaskFileError(outcome.problems or [Problem(str(path), None, None, "invalid")])
    return outcome.spec
