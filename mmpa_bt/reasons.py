"""Failure reasons: named codes that flow through the blackboard into the report.

DESIGN.md §5 lists the codes. Two are added here (see the issue note):
``IPE_REGISTRATION_FAILED`` (the taught scene was not recognised in the capture:
low fitness, too few points) and ``SENSOR_FAULT`` (the camera returned no usable
data, e.g. an empty cloud). Both are fatal for the IPE retry: moving again without
a new estimate would capture the same view.
"""

from __future__ import annotations

from enum import Enum


class Reason(str, Enum):
    NAV_FAILED = "NAV_FAILED"
    IPE_UNREACHABLE = "IPE_UNREACHABLE"
    IPE_NOT_CONVERGED = "IPE_NOT_CONVERGED"
    IPE_DEGENERATE = "IPE_DEGENERATE"
    IPE_REGISTRATION_FAILED = "IPE_REGISTRATION_FAILED"
    SENSOR_FAULT = "SENSOR_FAULT"
    PATH_UNREACHABLE = "PATH_UNREACHABLE"
    EXECUTION_FAULT = "EXECUTION_FAULT"
    DRIVER_LOST = "DRIVER_LOST"
    TIMEOUT = "TIMEOUT"
    CANCELLED = "CANCELLED"


#: Reasons that the ``retry`` node may retry. Every other reason ends the retry at once.
RETRYABLE: frozenset[Reason] = frozenset({Reason.IPE_NOT_CONVERGED})


def is_retryable(reason: Reason | str | None) -> bool:
    """True when a failure with this reason may be retried."""
    if reason is None:
        return False
    try:
        return Reason(reason) in RETRYABLE
    except ValueError:
        return False
