"""What every command module of the CLI shares (cli.py and the sub-apps it registers, e.g.
calibrate_cli.py): an error line on stderr, and the robot config or exit 2 naming the file and field."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from mmpa_bt.errors import ConfigurationError

__all__ = ["_err", "_robot"]


def _err(msg: str) -> None:
    print(msg, file=sys.stderr)


def _robot(robot: Path | None):
    """The robot config (default: the embedded simulated robot); exit 2 naming the file and field when it is bad."""
    from mmpa_bt.robot_config import load_robot_config

    try:
        return load_robot_config(robot)
    except ConfigurationError as exc:
        _err(str(exc))
        raise typer.Exit(2) from None
