"""Logging of the ``mmpa`` processes (runner, drivers, simulator, monitor).

Without a configuration Python drops INFO records (a motion that ended, a claim, a refused
request); :func:`configure_logging` sends the project's loggers (``mmpa_bt``, ``drivers``,
``behaviors``) at ``level`` and everyone else's at WARNING to stderr: through rich's handler
on a terminal, plain ``time level logger: message`` lines otherwise, or with ``json_lines``
one JSON object per line (``time`` unix s, ``level``, ``logger``, ``message``, and
``exc`` when an exception is logged).
"""

from __future__ import annotations

import json
import logging
import sys
from typing import Any, TextIO

PROJECT_LOGGERS = ("mmpa_bt", "drivers", "behaviors")
_HANDLER_ATTR = "_mmpa_handler"


class JsonLineFormatter(logging.Formatter):
    """One JSON object per record, on one line."""

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, Any] = {"time": round(record.created, 6), "level": record.levelname, "logger": record.name,
                               "message": record.getMessage()}
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str)


class _StderrHandler(logging.StreamHandler):
    """A StreamHandler on whatever ``sys.stderr`` is when a record comes (a test runner may swap it)."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self) -> TextIO:  # type: ignore[override]
        return sys.stderr

    @stream.setter
    def stream(self, value: TextIO) -> None:
        pass


def configure_logging(level: str | int = "INFO", json_lines: bool = False, stream: TextIO | None = None) -> logging.Handler:
    """Install the handler on the root logger (replacing one installed before); returns it.
    Raises ValueError for an unknown level name."""
    lvl = logging.getLevelName(level.upper()) if isinstance(level, str) else int(level)
    if not isinstance(lvl, int):
        raise ValueError(f"log level {level!r}: expected DEBUG, INFO, WARNING, ERROR or CRITICAL")
    handler: logging.Handler
    if json_lines:
        handler = _StderrHandler() if stream is None else logging.StreamHandler(stream)
        handler.setFormatter(JsonLineFormatter())
    elif getattr(stream if stream is not None else sys.stderr, "isatty", lambda: False)():
        stream = stream if stream is not None else sys.stderr
        from rich.console import Console
        from rich.logging import RichHandler

        handler = RichHandler(console=Console(file=stream, stderr=stream is sys.stderr), show_path=False,
                              rich_tracebacks=False, markup=False)
    else:
        handler = _StderrHandler() if stream is None else logging.StreamHandler(stream)
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    setattr(handler, _HANDLER_ATTR, True)
    root = logging.getLogger()
    for old in [h for h in root.handlers if getattr(h, _HANDLER_ATTR, False)]:
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(logging.WARNING)
    for name in PROJECT_LOGGERS:
        logging.getLogger(name).setLevel(lvl)
    return handler
