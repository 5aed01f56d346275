"""FakeBase: a BaseClient whose navigation succeeds after N polls, fails, or never finishes."""

from __future__ import annotations

import itertools

import numpy as np

from drivers.interfaces import DriverError, MotionState, MotionStatus


class FakeBase:
    """``polls_to_finish``: status polls until SUCCEEDED (None: never finishes).

    ``fail_code``: the navigation ends FAILED with this code at that poll instead.
    ``parked_offset``: ``T_goal_parked``, where the base really ends relative to the goal.
    Records ``navigate_calls`` (goals) and ``cancel_calls`` (ids).
    """

    def __init__(self, polls_to_finish: int | None = 2, fail_code: str | None = None,
                 fail_message: str = "no path to the goal", parked_offset: np.ndarray | None = None):
        self.polls_to_finish = polls_to_finish
        self.fail_code = fail_code
        self.fail_message = fail_message
        self.parked_offset = np.eye(4) if parked_offset is None else np.asarray(parked_offset, dtype=float)
        self.alive = True
        self.pose = np.eye(4)
        self.navigate_calls: list[np.ndarray] = []
        self.cancel_calls: list[str] = []
        self._navs: dict[str, dict] = {}
        self._ids = itertools.count(1)
        self._refuse: tuple[str, str] | None = None

    def refuse_next(self, code: str = "REFUSED", message: str = "goal rejected") -> None:
        self._refuse = (code, message)

    def drop(self) -> None:
        self.alive = False

    def _check_alive(self) -> None:
        if not self.alive:
            raise DriverError("DRIVER_LOST", "fake base driver is gone")

    def is_alive(self) -> bool:
        return self.alive

    def navigate(self, T_map_mobile: np.ndarray) -> str:
        self._check_alive()
        goal = np.array(T_map_mobile, dtype=float)
        self.navigate_calls.append(goal)
        if self._refuse is not None:
            code, message = self._refuse
            self._refuse = None
            raise DriverError(code, message)
        nav_id = f"nav-{next(self._ids)}"
        self._navs[nav_id] = {"goal": goal, "state": MotionState.RUNNING, "polls": 0}
        return nav_id

    def navigation_status(self, nav_id: str) -> MotionStatus:
        self._check_alive()
        nav = self._navs.get(nav_id)
        if nav is None:
            raise DriverError("UNKNOWN_NAVIGATION", f"no navigation {nav_id!r}")
        error = None
        if nav["state"] == MotionState.RUNNING:
            nav["polls"] += 1
            if self.polls_to_finish is not None and nav["polls"] >= self.polls_to_finish:
                if self.fail_code is not None:
                    nav["state"] = MotionState.FAILED
                else:
                    nav["state"] = MotionState.SUCCEEDED
                    self.pose = nav["goal"] @ self.parked_offset
        if nav["state"] == MotionState.FAILED:
            error = (self.fail_code, self.fail_message)
        progress = 1.0 if nav["state"] == MotionState.SUCCEEDED else 0.0
        return MotionStatus(id=nav_id, state=nav["state"], progress=progress,
                            error_code=error[0] if error else None, error_message=error[1] if error else None)

    def cancel(self, nav_id: str) -> None:
        self._check_alive()
        self.cancel_calls.append(nav_id)
        nav = self._navs.get(nav_id)
        if nav is not None and nav["state"] == MotionState.RUNNING:
            nav["state"] = MotionState.STOPPED

    def get_pose(self) -> np.ndarray:
        self._check_alive()
        return self.pose.copy()
