"""The project's exceptions: one root, ``MmpaError``, and a few kinds under it.

Every exception the project raises on purpose derives from one kind, so a caller (the
``mmpa`` command) can map kinds to exit statuses instead of catching ``ValueError``.
Classes that were ``ValueError`` / ``RuntimeError`` before keep that base as well
(``class URConfigError(ConfigurationError, ValueError)``), so existing ``except`` clauses
catch what they caught.
"""

from __future__ import annotations

__all__ = [
    "MmpaError",
    "ConfigurationError",
    "TaskDefinitionError",
    "TaughtDataError",
    "DriverFault",
    "RegistrationError",
]


class MmpaError(Exception):
    """Root of every exception that mmpa-bt raises on purpose."""


class ConfigurationError(MmpaError):
    """A config file, a config section or a command-line value is missing or invalid;
    the message names file and field."""


class TaskDefinitionError(MmpaError):
    """A task file (or the tree built from it) is invalid; the message lists the problems."""


class TaughtDataError(MmpaError):
    """Taught data (a bundle and its files) is missing, malformed or corrupted."""


class DriverFault(MmpaError):
    """A driver, the bus or a device failed: unreachable, refused, malformed traffic."""


class RegistrationError(MmpaError):
    """Registration could not produce a result (bad input clouds, a failed stage)."""
