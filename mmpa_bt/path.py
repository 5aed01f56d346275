"""The taught TCP path and its adaptation by a base offset (paper eq. 21, full SE(3)).

Frames: ``T_base_tcp`` poses are in the arm-base frame of the stage they belong to
(taught: B_0; adapted: the current B_k). Times in seconds from the first sample,
joints in radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

TOOL_EVENTS = ("", "open", "close")


@dataclass
class TaughtPath:
    """A sampled TCP path: ``t`` (N,), ``T_base_tcp`` (N, 4, 4), ``q`` (N, 6) or None, events."""

    t: np.ndarray
    T_base_tcp: np.ndarray
    q: np.ndarray | None = None
    events: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=float).reshape(-1)
        self.T_base_tcp = np.asarray(self.T_base_tcp, dtype=float).reshape(-1, 4, 4)
        n = len(self.t)
        if self.T_base_tcp.shape[0] != n:
            raise ValueError(f"path: {n} times but {self.T_base_tcp.shape[0]} poses")
        if self.q is not None:
            self.q = np.asarray(self.q, dtype=float).reshape(-1, 6)
            if self.q.shape[0] != n:
                raise ValueError(f"path: {n} times but {self.q.shape[0]} joint rows")
        if not self.events:
            self.events = [""] * n
        if len(self.events) != n:
            raise ValueError(f"path: {n} times but {len(self.events)} tool events")
        bad = [e for e in self.events if e not in TOOL_EVENTS]
        if bad:
            raise ValueError(f"path: unknown tool event {bad[0]!r} (expected one of {TOOL_EVENTS})")
        if n and np.any(np.diff(self.t) <= 0):
            raise ValueError("path: times must increase strictly")

    def __len__(self) -> int:
        return len(self.t)

    @property
    def positions(self) -> np.ndarray:
        """(N, 3) TCP positions (m) in the path's base frame."""
        return self.T_base_tcp[:, :3, 3].copy()


def adapt_path(path: TaughtPath, dT_B: np.ndarray) -> TaughtPath:
    """``T_base_tcp_new(i) = dT_B @ T_base_tcp_taught(i)``: the same world path seen from
    the current arm base. Joints are dropped (they must be planned anew)."""
    dT_B = np.asarray(dT_B, dtype=float)
    if dT_B.shape != (4, 4) or not np.all(np.isfinite(dT_B)):
        raise ValueError("dT_B must be a finite 4x4 transform")
    return TaughtPath(t=path.t.copy(), T_base_tcp=np.einsum("ij,njk->nik", dT_B, path.T_base_tcp),
                      q=None, events=list(path.events))
