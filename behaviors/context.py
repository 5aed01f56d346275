"""What every behaviour is given: the robot clients, the nominal models and the taught task.

Frames: ``T_tcp_camera`` is the hand-eye (camera optical frame in the TCP frame) that the
software believes *now* (from the robot configuration); the bundle carries the one used
at teaching. ``named_poses`` are joint vectors in radians. ``clock`` returns seconds
(monotonic); tests inject a fake clock to drive timeouts without waiting.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from drivers.interfaces import ArmClient, BaseClient, CameraClient

if TYPE_CHECKING:  # heavy or not-needed-at-import modules
    from mmpa_bt.kinematics import URKinematics
    from mmpa_bt.planning import JointLimits
    from mmpa_bt.registration import PreparedReference, RegistrationConfig, RegistrationResult
    from mmpa_bt.task.bundle import Bundle

#: ``register(source, target, init_T_target_source=None, config=None) -> RegistrationResult``
RegisterFn = Callable[..., "RegistrationResult"]
#: Progress sink: receives one JSON-able dict per notable event (``{"type": ..., ...}``).
EventSink = Callable[[dict], None]


class IterationRecorder(Protocol):
    """Where IPE hands what it registered at each iteration (the run's flight record,
    mmpa_bt.app.record): the frame and the iteration's poses, registration and verdict (``data``:
    the keys of ``captures/ipe-kKK.json``; 4x4 transforms as arrays, metres, radians)."""

    def on_iteration(self, frame: Any, data: dict[str, Any]) -> None: ...


@dataclass
class RobotContext:
    """Shared, read-only inputs of the behaviours of one run.

    ``register_fn`` defaults to :func:`mmpa_bt.registration.pipeline.register` (imported when first
    used, so building a tree does not load open3d); tests inject a fake.
    ``prepared_reference``: the taught reference prepared for registration once per run
    (built by :meth:`registration_target` on first use, from the bundle's cache when valid).
    ``recorder``: the run's flight record (None: nothing is recorded, nothing else changes).
    """

    arm: ArmClient
    camera: CameraClient
    base: BaseClient
    kinematics: URKinematics
    bundle: Bundle
    T_tcp_camera: np.ndarray
    named_poses: dict[str, np.ndarray]
    limits: JointLimits
    registration_config: RegistrationConfig | None = None
    on_event: EventSink | None = None
    register_fn: RegisterFn | None = None
    clock: Callable[[], float] = field(default=time.monotonic)
    prepared_reference: PreparedReference | None = None
    recorder: IterationRecorder | None = None

    def __post_init__(self) -> None:
        self.T_tcp_camera = np.asarray(self.T_tcp_camera, dtype=float)
        if self.T_tcp_camera.shape != (4, 4):
            raise ValueError(f"T_tcp_camera: expected a 4x4 transform, got shape {self.T_tcp_camera.shape}")
        self.named_poses = {name: np.asarray(q, dtype=float).reshape(6) for name, q in self.named_poses.items()}

    def register(self, source: Any, target: Any, config: RegistrationConfig | None = None,
                 init_T_target_source: np.ndarray | None = None) -> RegistrationResult:
        """Register ``source`` (current capture, camera k) against ``target`` (reference, camera 0)."""
        fn = self.register_fn
        if fn is None:
            from mmpa_bt.registration import register as fn
        return fn(source=source, target=target, init_T_target_source=init_T_target_source, config=config)

    def registration_target(self) -> Any:
        """What to register against: the prepared reference for the real registration
        (prepared once, cached in the bundle), the taught cloud itself for an injected one."""
        if self.register_fn is not None:
            return self.bundle.reference
        if self.prepared_reference is None:
            from mmpa_bt.task.bundle_cache import prepared_reference_for

            self.prepared_reference = prepared_reference_for(self.bundle, self.registration_config)
        return self.prepared_reference

    def emit(self, event: dict) -> None:
        """Send one progress event to ``on_event`` (no-op when there is no sink)."""
        if self.on_event is not None:
            self.on_event(event)
