"""Bounded YAML for files an operator or another machine wrote: size, nesting and value limits.

PyYAML's composer recurses once per nesting level, so a few hundred nested ``[`` end in a
``RecursionError``; its constructor raises a bare ``ValueError`` for a 5000-digit integer or
an impossible date. :class:`LimitedLoader` (a ``yaml.SafeLoader``) stops composing at
``MAX_DEPTH`` nested nodes and turns every such failure into a ``yaml.MarkedYAMLError`` that
carries the line and column, so callers map all YAML problems one way. ``read_text_limited``
refuses a file over its size cap before reading it (and never reads more than the cap).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

import yaml
from yaml.constructor import ConstructorError
from yaml.nodes import Node, ScalarNode

__all__ = ["MAX_DEPTH", "LimitedLoader", "YamlLimitError", "FileLimitError", "read_text_limited",
           "load_limited", "scalar_problem", "error_position"]

#: nested collections (and their scalars) allowed in one document; a task tree uses about 3 a level
MAX_DEPTH = 64
_INT_TAG = "tag:yaml.org,2002:int"


class YamlLimitError(yaml.MarkedYAMLError):
    """A limit of :class:`LimitedLoader` was exceeded at ``problem_mark``."""

    def __init__(self, problem: str, mark: yaml.Mark | None):
        super().__init__(problem=problem, problem_mark=mark)


class FileLimitError(ValueError):
    """The file cannot be read as bounded text (size, kind, encoding); ``line``/``col`` 1-based or None."""

    def __init__(self, message: str, line: int | None = None, col: int | None = None):
        super().__init__(message)
        self.message, self.line, self.col = message, line, col


def _human(n: int) -> str:
    return f"{n / 2**20:.1f} MiB" if n >= 2**20 else f"{n / 1024:.0f} KiB" if n >= 1024 else f"{n} bytes"


def read_text_limited(path: str | os.PathLike[str], max_bytes: int) -> str:
    """The UTF-8 text of the regular file ``path``, refused (``FileLimitError``) when larger than
    ``max_bytes``; the size is checked before reading. OSError passes through."""
    path = Path(path)
    with open(path, "rb") as f:
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise FileLimitError("not a regular file")
        if st.st_size > max_bytes:
            raise FileLimitError(f"{_human(st.st_size)}, over the {_human(max_bytes)} limit: refused unread")
        data = f.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise FileLimitError(f"over the {_human(max_bytes)} limit: refused")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        before = data[: exc.start]
        line = before.count(b"\n") + 1
        col = len(before) - (before.rfind(b"\n") + 1) + 1
        raise FileLimitError(f"not UTF-8 text (byte 0x{data[exc.start]:02x})", line, col) from None


def scalar_problem(node: ScalarNode, error: Exception) -> str:
    """The message for a scalar that SafeConstructor cannot turn into a value."""
    if node.tag == _INT_TAG:
        return f"integer out of range ({len(node.value)} characters)"
    tag = node.tag.replace("tag:yaml.org,2002:", "")
    return f"invalid {tag} value {node.value[:40]!r}: {str(error)[:80]}"


def error_position(exc: yaml.YAMLError, text: str) -> tuple[int, int] | None:
    """1-based (line, column) of a YAML error in ``text``, or None when it has no position."""
    if isinstance(exc, yaml.MarkedYAMLError):
        mark = exc.problem_mark or exc.context_mark
        return None if mark is None else (mark.line + 1, mark.column + 1)
    if isinstance(exc, yaml.reader.ReaderError):     # a character YAML does not allow, by offset
        before = text[: exc.position]
        return before.count("\n") + 1, len(before) - (before.rfind("\n") + 1) + 1
    return None


class LimitedLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` with a nesting cap, no aliases, and marked errors for bad scalar values."""

    max_depth = MAX_DEPTH

    def __init__(self, stream: str):
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: Node | None, index: Any) -> Node:  # type: ignore[override]
        if self.check_event(yaml.AliasEvent):
            raise YamlLimitError("aliases ('*name') are not supported: write the values out",
                                 self.peek_event().start_mark)
        return self._compose_bounded(parent, index)

    def _compose_bounded(self, parent: Node | None, index: Any) -> Node:
        self._depth += 1
        try:
            if self._depth > self.max_depth:
                raise YamlLimitError(f"nested deeper than {self.max_depth} levels", self.peek_event().start_mark)
            return super().compose_node(parent, index)  # type: ignore[arg-type]
        finally:
            self._depth -= 1

    def construct_object(self, node: Node, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep)
        except (ValueError, OverflowError) as exc:
            if isinstance(node, ScalarNode):
                raise ConstructorError(None, None, scalar_problem(node, exc), node.start_mark) from None
            raise


def load_limited(text: str) -> Any:
    """The single document of ``text`` as plain Python values; ``yaml.YAMLError`` (marked where it can be)."""
    loader = LimitedLoader(text)
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()
