"""Failure reasons of the tree and error codes of bus replies: one vocabulary.

``Reason``: named codes that flow through the blackboard into the report.
``ErrorCode``: the ``code`` of a driver's error reply (and of ``DriverError``); the bus's
own codes plus the reason codes that drivers reply with.

DESIGN.md §5 lists the codes. Three are added here: ``NOT_IN_CONTROL`` (DESIGN.md §7:
the runner does not hold, or lost, the claim on the robot's drivers), and
``IPE_REGISTRATION_FAILED`` (the taught scene was not recognised in the capture:
low fitness, too few points) and ``SENSOR_FAULT`` (the camera returned no usable
data, e.g. an empty cloud). Both are fatal for the IPE retry: moving again without
a new estimate would capture the same view. ``DRIVER_CONFLICT`` (DESIGN.md §7): more than one
driver answered a request, or a reply came from another zenoh session than the driver the
client bound to at connect (an impostor, or a second driver under the same key); the reply is
never obeyed and, like ``DRIVER_LOST``, nothing is retried.
"""

from __future__ import annotations

from enum import Enum, StrEnum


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
    NOT_IN_CONTROL = "NOT_IN_CONTROL"   # another runner controls the robot, or this one lost its claim
    DRIVER_CONFLICT = "DRIVER_CONFLICT"  # two drivers answer one key, or a reply not from the bound driver


class ErrorCode(StrEnum):
    """Code of an error reply on the bus and of ``DriverError``. A ``StrEnum``: a member
    equals, formats and serialises (JSON) as its plain string, so the wire format is the
    string and code that compares codes with strings keeps working."""

    # the bus itself
    BAD_REQUEST = "BAD_REQUEST"        # the request was malformed; the driver did nothing
    BAD_REPLY = "BAD_REPLY"            # the reply was malformed (client side)
    DRIVER_ERROR = "DRIVER_ERROR"      # the driver raised an unexpected exception
    TIMEOUT = "TIMEOUT"                # no reply in time
    DRIVER_LOST = "DRIVER_LOST"        # the driver's liveliness token is gone
    NOT_SUPPORTED = "NOT_SUPPORTED"    # the served driver does not implement this method
    NOT_IN_CONTROL = "NOT_IN_CONTROL"  # a motion request from a session that does not hold the claim
    OUT_OF_BOUNDS = "OUT_OF_BOUNDS"    # a motion request beyond the bus's bounds (duration, size, goal)
    DRIVER_CONFLICT = "DRIVER_CONFLICT"  # more than one replier, or a replier other than the bound driver (client side)
    # reason codes that drivers reply with (the same strings as ``Reason``)
    EXECUTION_FAULT = "EXECUTION_FAULT"   # arm: a motion was refused or failed
    NAV_FAILED = "NAV_FAILED"             # base: a navigation was refused or failed
    SENSOR_FAULT = "SENSOR_FAULT"         # camera: no usable frame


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
