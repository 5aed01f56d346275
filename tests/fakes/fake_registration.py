"""A scripted ``register_fn`` that knows the truth.

It computes the exact camera offset from a known true base offset and the fake arm's
joints at capture time: ``dT_C = inv(T_base_camera_k_true) @ dT_B_true @ T_base_camera_0_true``
(``p_cam_k = dT_C @ p_cam_0``), with ``T_base_camera_k_true = fk(q) @ T_tcp_camera_true``.
With a correct hand-eye IPE therefore recovers ``dT_B_true`` at k = 1 and converges at
k = 2. Scripted outcomes per call: ``"exact"``, ``"not_converged"``, ``"degenerate"``, or a
4x4 ``dT_C`` to report verbatim (e.g. a view that never gets closer).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mmpa_bt.geometry import inv_T
from mmpa_bt.registration import RegistrationResult


@dataclass
class FakeRegistrationResult(RegistrationResult):
    """A RegistrationResult that can carry the ``degenerate`` flag the IPE behaviour reads."""

    degenerate: bool = False


class ScriptedRegistration:
    """Callable like ``mmpa_bt.registration.pipeline.register``; records every call in ``calls``."""

    def __init__(self, arm: Any, kinematics: Any, dT_B_true: np.ndarray, T_base_tcp_sampling: np.ndarray,
                 T_tcp_camera_true: np.ndarray, script: Sequence[Any] = (), default: Any = "exact",
                 fitness: float = 0.92, inlier_rmse: float = 0.004, seconds: float = 0.01):
        self.arm = arm
        self.kinematics = kinematics
        self.dT_B_true = np.asarray(dT_B_true, dtype=float)
        self.T_tcp_camera_true = np.asarray(T_tcp_camera_true, dtype=float)
        self.T_base_camera_0_true = np.asarray(T_base_tcp_sampling, dtype=float) @ self.T_tcp_camera_true
        self.script = list(script)
        self.default = default
        self.fitness = fitness
        self.inlier_rmse = inlier_rmse
        self.seconds = seconds
        self.calls: list[dict[str, Any]] = []

    def true_dT_C(self) -> np.ndarray:
        """The exact camera offset at the arm's current joints."""
        q = self.arm.get_state().q
        T_base_camera_k = self.kinematics.fk(q) @ self.T_tcp_camera_true
        return inv_T(T_base_camera_k) @ self.dT_B_true @ self.T_base_camera_0_true

    def __call__(self, source: Any, target: Any, init_T_target_source: np.ndarray | None = None,
                 config: Any = None) -> FakeRegistrationResult:
        outcome = self.script.pop(0) if self.script else self.default
        dT_C = self.true_dT_C() if isinstance(outcome, str) else np.asarray(outcome, dtype=float)
        self.calls.append({"source": source, "target": target, "config": config,
                           "outcome": outcome if isinstance(outcome, str) else "fixed", "dT_C": dT_C})
        common = dict(inlier_rmse=self.inlier_rmse, seconds=self.seconds)
        if isinstance(outcome, str) and outcome == "not_converged":
            return FakeRegistrationResult(T_target_source=None, fitness=0.05, converged=False,
                                          failure="fitness 0.05 below the minimum 0.3", **common)
        if isinstance(outcome, str) and outcome not in ("exact", "degenerate"):
            raise ValueError(f"unknown scripted outcome {outcome!r}")
        return FakeRegistrationResult(T_target_source=inv_T(dT_C), fitness=self.fitness, converged=True,
                                      failure=None, degenerate=isinstance(outcome, str) and outcome == "degenerate", **common)
