"""A manual clock and a deadline wait, shared by the tests (never fixed sleeps)."""

from __future__ import annotations

import time
from collections.abc import Callable


class ManualClock:
    """A monotonic clock (seconds) that only moves when told to."""

    def __init__(self, start: float = 100.0):
        self.now = start

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


def wait_until(pred: Callable[[], bool], timeout_s: float = 5.0, poll_s: float = 0.005) -> bool:
    """Poll ``pred`` until it is true (True) or ``timeout_s`` passes (False)."""
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(poll_s)
    return True
