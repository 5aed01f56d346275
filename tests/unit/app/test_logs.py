"""Logging of the mmpa processes: INFO of the project's loggers kept, JSON lines, one handler."""

from __future__ import annotations

import io
import json
import logging

import pytest

from mmpa_bt.app.logs import configure_logging


@pytest.fixture(autouse=True)
def restore_logging():
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    levels = {n: logging.getLogger(n).level for n in ("mmpa_bt", "drivers", "behaviors")}
    yield
    root.handlers[:] = handlers
    root.setLevel(level)
    for n, lvl in levels.items():
        logging.getLogger(n).setLevel(lvl)


def test_json_lines_keep_info_of_the_project_and_drop_others_info() -> None:
    out = io.StringIO()
    configure_logging("INFO", json_lines=True, stream=out)
    logging.getLogger("drivers.bus.serve").info("motion %s ended", "arm-3")
    logging.getLogger("somebody.else").info("chatter")
    logging.getLogger("somebody.else").warning("careful")
    try:
        raise ValueError("boom")
    except ValueError:
        logging.getLogger("mmpa_bt.app").exception("failed")
    lines = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [(x["logger"], x["level"], x["message"]) for x in lines] == [
        ("drivers.bus.serve", "INFO", "motion arm-3 ended"), ("somebody.else", "WARNING", "careful"),
        ("mmpa_bt.app", "ERROR", "failed")]
    assert "ValueError: boom" in lines[-1]["exc"] and isinstance(lines[0]["time"], float)


def test_plain_lines_off_a_terminal_and_no_duplicate_handlers() -> None:
    out = io.StringIO()
    configure_logging("INFO", stream=io.StringIO())
    configure_logging("WARNING", stream=out)         # replaces the first handler
    logging.getLogger("behaviors.ipe").info("hidden")
    logging.getLogger("behaviors.ipe").warning("shown")
    assert out.getvalue().count("shown") == 1 and "hidden" not in out.getvalue()
    assert " WARNING behaviors.ipe: shown" in out.getvalue()


def test_unknown_level_is_refused() -> None:
    with pytest.raises(ValueError, match="log level 'LOUD'"):
        configure_logging("LOUD")


def test_the_default_stream_is_stderr_at_the_time_of_each_record(monkeypatch, capsys) -> None:
    """A CLI test runner swaps sys.stderr and closes its capture afterwards: records still land."""
    import sys

    configure_logging("INFO")
    swapped = io.StringIO()
    monkeypatch.setattr(sys, "stderr", swapped)
    logging.getLogger("drivers.bus.control").info("claimed")
    monkeypatch.undo()
    logging.getLogger("drivers.bus.control").info("released")
    assert "claimed" in swapped.getvalue() and "released" in capsys.readouterr().err
