"""An arm with freedrive and path recording, for guided teaching without hardware.

It wraps any ArmClient (e.g. the simulator's) and records its reported state at a fixed
rate in a thread while recording is on, like a real driver's teach recording.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np


@dataclass
class RecordedPath:
    t: np.ndarray
    T_base_tcp: np.ndarray
    q: np.ndarray


class FakeTeachableArm:
    def __init__(self, arm):
        self._arm = arm
        self.freedrive_calls: list[bool] = []
        self._samples: list[tuple[float, np.ndarray, np.ndarray]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __getattr__(self, name):          # everything else is the wrapped arm's
        return getattr(self._arm, name)

    @property
    def freedrive(self) -> bool:
        return bool(self.freedrive_calls and self.freedrive_calls[-1])

    def set_freedrive(self, on: bool) -> None:
        self.freedrive_calls.append(bool(on))

    def start_recording(self, rate_hz: float) -> None:
        if self._thread is not None:
            raise RuntimeError("already recording")
        self._samples = []
        self._stop.clear()
        period = 1.0 / rate_hz

        def loop() -> None:
            t0 = time.monotonic()
            while not self._stop.is_set():
                st = self._arm.get_state()
                self._samples.append((time.monotonic() - t0, st.q.copy(), st.T_base_tcp.copy()))
                self._stop.wait(period)

        self._thread = threading.Thread(target=loop, daemon=True)
        self._thread.start()

    def stop_recording(self) -> RecordedPath:
        if self._thread is None:
            raise RuntimeError("not recording")
        self._stop.set()
        self._thread.join(timeout=5)
        self._thread = None
        t = np.array([s[0] for s in self._samples])
        return RecordedPath(t=t, q=np.stack([s[1] for s in self._samples]),
                            T_base_tcp=np.stack([s[2] for s in self._samples]))
