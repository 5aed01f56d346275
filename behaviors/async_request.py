"""One asynchronous driver request (an arm motion, a base navigation): start, poll, cancel.

The action-client pattern that the arm behaviours (``behaviors.robot_behaviour``),
``navigate`` and teaching (``mmpa_bt.app.teach``) share. A request is started by a call
that returns its id (``arm.move_joints``, ``base.navigate``); :meth:`AsyncRequest.poll`
asks the driver once for its status without blocking and says how it stands
(:class:`RequestOutcome`); :meth:`AsyncRequest.cancel` cancels it while it is believed
to run (on preemption, a timeout, a status error); :meth:`AsyncRequest.wait` polls until
it ends, for scripts that may block.

Deadline: an absolute time (s) on ``clock`` given at :meth:`AsyncRequest.start` (a
behaviour passes the deadline of its whole run); ``None`` waits forever.

What the outcome leaves to the caller: a request that ended (SUCCEEDED, FAILED, STOPPED)
or whose driver is gone (LOST) is forgotten, there is nothing left to cancel; one that
TIMED_OUT or whose status raised (ERROR) still counts as running, and the caller decides
whether to cancel it (the behaviours do). Only ``drivers.interfaces`` is imported here,
so behaviours and the application may both use it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

from drivers.interfaces import DriverError, MotionState, MotionStatus


class RequestOutcome(str, Enum):
    """How a polled request stands."""

    RUNNING = "running"        # still running, within the deadline
    SUCCEEDED = "succeeded"    # ended successfully
    FAILED = "failed"          # ended failed (``status.error_code`` / ``error_message``)
    STOPPED = "stopped"        # ended stopped or cancelled (by this caller or by someone else)
    LOST = "lost"              # the driver is not alive (the request is forgotten)
    ERROR = "error"            # the status request raised ``DriverError`` (``error``)
    TIMED_OUT = "timed_out"    # still running after the deadline


_ENDED = {MotionState.SUCCEEDED: RequestOutcome.SUCCEEDED, MotionState.FAILED: RequestOutcome.FAILED,
          MotionState.STOPPED: RequestOutcome.STOPPED}


@dataclass(frozen=True)
class RequestPoll:
    """One poll: the ``outcome``, the request's id, the driver's ``status`` (None for LOST and
    ERROR) and the ``error`` of an ERROR."""

    outcome: RequestOutcome
    request_id: str
    status: MotionStatus | None = None
    error: DriverError | None = None


class AsyncRequest:
    """At most one running request of one driver.

    ``status(id) -> MotionStatus`` and ``cancel(id)`` reach the driver (both may raise
    ``DriverError``); ``alive() -> bool``, when given, is checked before every poll;
    ``clock`` returns seconds (monotonic; tests inject a fake).
    """

    def __init__(self, status: Callable[[str], MotionStatus], cancel: Callable[[str], None], *,
                 alive: Callable[[], bool] | None = None, clock: Callable[[], float] = time.monotonic):
        self._status = status
        self._cancel = cancel
        self._alive = alive
        self.clock = clock
        self.request_id: str | None = None     # the request, while it is believed to run
        self.deadline: float | None = None

    @property
    def active(self) -> bool:
        """True while a started request is believed to run (not yet seen ended or cancelled)."""
        return self.request_id is not None

    def start(self, start: Callable[[], str], deadline: float | None = None) -> str:
        """Start a request with ``start() -> id`` and return its id; ``deadline`` (s on
        ``clock``, None: none). Raises what ``start`` raises (``DriverError``): nothing runs then."""
        if self.request_id is not None:
            raise RuntimeError(f"request {self.request_id!r} is still running: cancel or finish it first")
        self.deadline = deadline
        self.request_id = start()
        return self.request_id

    def expired(self) -> bool:
        """True when the deadline has passed."""
        return self.deadline is not None and self.clock() > self.deadline

    def poll(self) -> RequestPoll:
        """Ask the driver once how the request stands (non-blocking apart from the request).

        LOST when ``alive()`` is False, ERROR when the status raises, TIMED_OUT when it still
        runs past the deadline, RUNNING within it, else how it ended."""
        request_id = self.request_id
        if request_id is None:
            raise RuntimeError("poll without a running request")
        if self._alive is not None and not self._alive():
            self.request_id = None
            return RequestPoll(RequestOutcome.LOST, request_id)
        try:
            status = self._status(request_id)
        except DriverError as err:
            return RequestPoll(RequestOutcome.ERROR, request_id, error=err)
        if status.state == MotionState.RUNNING:
            outcome = RequestOutcome.TIMED_OUT if self.expired() else RequestOutcome.RUNNING
            return RequestPoll(outcome, request_id, status)
        self.request_id = None
        return RequestPoll(_ENDED[status.state], request_id, status)

    def cancel(self) -> str | None:
        """Cancel the request if it is believed to run; returns its id, or None when there was
        nothing to cancel. The request is forgotten first, so a ``DriverError`` raised by the
        driver's cancel (passed on) never leads to a second attempt."""
        request_id, self.request_id = self.request_id, None
        if request_id is not None:
            self._cancel(request_id)
        return request_id

    def wait(self, period_s: float = 0.01, sleep: Callable[[float], None] = time.sleep) -> RequestPoll:
        """Poll every ``period_s`` seconds until the outcome is not RUNNING, and return that poll
        (blocking: for scripts such as teaching, never for a behaviour's ``update``)."""
        while (polled := self.poll()).outcome is RequestOutcome.RUNNING:
            sleep(period_s)
        return polled
