"""``retry``: re-run a child after a *retryable* failure, at most ``attempts`` runs (IPE's beta).

The child's failure reason is read from the blackboard key ``last_failure``, which the
retry clears before every run of its child (so a child that fails without recording a
reason is not retried). When it retries, the retry restores ``reason`` /
``reason_message`` to what they were before that run: a retried failure does not pin
the run's first-failure ``reason``. When it gives up (fatal reason, no reason, or
attempts exhausted) the child's reason stays, e.g. ``IPE_NOT_CONVERGED`` after the
last attempt.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import py_trees
from py_trees.common import Status

from behaviors import blackboard
from mmpa_bt.reasons import is_retryable
from mmpa_bt.task.nodes import NodeKind, NodeType, RetryParams


class ReasonAwareRetry(py_trees.decorators.Decorator):
    """Re-run ``child`` after FAILURE while its reason is retryable and runs < ``attempts``.

    SUCCESS and RUNNING pass through; preemption stops the child (py_trees Decorator).
    ``runs`` counts the child's runs in the current activation.
    """

    NODE = NodeType("retry", NodeKind.DECORATOR, RetryParams)

    def __init__(self, name: str, child: py_trees.behaviour.Behaviour, attempts: int,
                 on_event: Callable[[dict], None] | None = None):
        if not isinstance(attempts, int) or isinstance(attempts, bool) or attempts < 1:
            raise ValueError(f"retry {name!r}: attempts must be an integer >= 1, got {attempts!r}")
        super().__init__(name=name, child=child)
        self.attempts = attempts
        self.on_event = on_event
        self.runs = 0
        self._saved_reason: tuple[Any, Any] = (None, None)
        self.bb = blackboard.make_client(name, write=("reason", "reason_message", "last_failure"))

    def _begin_run(self) -> None:
        self.runs += 1
        self._saved_reason = (self.bb.reason, self.bb.reason_message)
        self.bb.last_failure = None

    def initialise(self) -> None:
        self.runs = 0
        self._begin_run()

    def update(self) -> Status:
        status = self.decorated.status
        if status != Status.FAILURE:
            self.feedback_message = f"run {self.runs}/{self.attempts}: {status.value}"
            return status
        last = self.bb.last_failure
        reason = last.get("reason") if last else None
        if not is_retryable(reason):
            self.feedback_message = f"run {self.runs}/{self.attempts} failed ({reason or 'no reason recorded'}): not retried"
            return Status.FAILURE
        if self.runs >= self.attempts:
            self.feedback_message = f"run {self.runs}/{self.attempts} failed ({reason}): attempts exhausted"
            return Status.FAILURE
        self.bb.reason, self.bb.reason_message = self._saved_reason
        if self.on_event is not None:
            self.on_event({"type": "retry", "node": self.name, "run": self.runs, "attempts": self.attempts,
                           "reason": reason, "message": last.get("message")})
        self._begin_run()
        self.feedback_message = f"retrying after {reason}: run {self.runs}/{self.attempts}"
        return Status.RUNNING
