"""The simulated arm's TRUE kinematics: nominal UR DH parameters plus a fixed error.

Each link is ``Rz(q_i + dtheta_i) Tz(d_i + dd_i) Tx(a_i + da_i) Rx(alpha_i + dalpha_i)``
(standard DH, as mmpa_bt.kinematics) with the deltas of ``ArmConfig.true_dh_error``. The
world uses it for the TRUE tool pose (truth, camera pose); the software (and the arm
driver's reported ``T_base_tcp``) uses the nominal model, so absolute TCP accuracy is that of
an uncalibrated arm (1-2 mm with the defaults). Frames: base = DH frame 0, tcp = flange; m, rad.
"""

from __future__ import annotations

import numpy as np

from drivers.sim.config import DHErrorConfig
from mmpa_bt.kinematics import URKinematics

__all__ = ["TrueArmKinematics"]


class TrueArmKinematics:
    """FK of the real (perturbed) arm; ``fk(q)`` (4x4) and ``fk_many(Q)`` (N, 4, 4)."""

    def __init__(self, nominal: URKinematics, error: DHErrorConfig | None = None):
        e = error if error is not None else DHErrorConfig()
        self.nominal = nominal
        self.error = e
        self.theta_offset = np.radians(np.asarray(e.theta_deg, dtype=float))
        self.d = np.asarray(nominal.dh.d, dtype=float) + np.asarray(e.d_m, dtype=float)
        self.a = np.asarray(nominal.dh.a, dtype=float) + np.asarray(e.a_m, dtype=float)
        self.alpha = np.asarray(nominal.dh.alpha, dtype=float) + np.radians(np.asarray(e.alpha_deg, dtype=float))

    def fk_many(self, Q: np.ndarray) -> np.ndarray:
        """TRUE ``T_base_tcp`` (N, 4, 4) for joints ``Q`` (N, 6) rad."""
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        if Q.shape[1] != 6:
            raise ValueError(f"joints must have shape (N, 6), got {Q.shape}")
        n = len(Q)
        T = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
        for i in range(6):
            th = Q[:, i] + self.theta_offset[i]
            ct, st = np.cos(th), np.sin(th)
            ca, sa = np.cos(self.alpha[i]), np.sin(self.alpha[i])
            L = np.zeros((n, 4, 4))
            L[:, 0, 0], L[:, 0, 1], L[:, 0, 2], L[:, 0, 3] = ct, -st * ca, st * sa, self.a[i] * ct
            L[:, 1, 0], L[:, 1, 1], L[:, 1, 2], L[:, 1, 3] = st, ct * ca, -ct * sa, self.a[i] * st
            L[:, 2, 1], L[:, 2, 2], L[:, 2, 3] = sa, ca, self.d[i]
            L[:, 3, 3] = 1.0
            T = T @ L
        return T

    def fk(self, q: np.ndarray) -> np.ndarray:
        """TRUE ``T_base_tcp`` (4x4) for joints ``q`` (6,) rad."""
        return self.fk_many(np.asarray(q, dtype=float).reshape(1, 6))[0]
