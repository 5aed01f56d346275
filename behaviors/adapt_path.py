"""``adapt_path``: the taught TCP path in the current arm-base frame (eq. 21, full SE(3)).

``T_base_tcp_new(i) = dT_B @ T_base_tcp_taught(i)`` with the converged IPE estimate.
Never adapts with a missing or failed estimate: FAILURE ``IPE_NOT_CONVERGED`` then.
"""

from __future__ import annotations

import numpy as np
import py_trees
from py_trees.common import Status

from behaviors import blackboard
from behaviors.context import RobotContext
from mmpa_bt.geometry import xyzrpy_from_T
from mmpa_bt.path import adapt_path
from mmpa_bt.reasons import Reason
from mmpa_bt.task.nodes import AdaptPathParams, NodeKind, NodeType


class AdaptPath(py_trees.behaviour.Behaviour):
    """Write ``adapted_path`` from ``bundle.path`` and the converged ``dT_B`` (no waiting)."""

    NODE = NodeType("adapt_path", NodeKind.LEAF, AdaptPathParams)

    def __init__(self, name: str, ctx: RobotContext, params: AdaptPathParams | None = None):
        super().__init__(name=name)
        self.ctx = ctx
        self.params = params
        self.bb = blackboard.make_client(name, read=("dT_B", "ipe_converged"), write=("adapted_path",))

    def update(self) -> Status:
        self.bb.adapted_path = None
        dT_B = self.bb.dT_B
        if dT_B is None or not self.bb.ipe_converged:
            message = "no converged estimate of the base offset (IPE did not converge)"
            self.feedback_message = message
            self.ctx.emit({"type": "failure", "node": self.name, "reason": Reason.IPE_NOT_CONVERGED.value,
                           "message": message})
            return blackboard.fail_with(Reason.IPE_NOT_CONVERGED, message, node=self.name)
        dT_B = np.asarray(dT_B, dtype=float)
        adapted = adapt_path(self.ctx.bundle.path, dT_B)
        self.bb.adapted_path = adapted
        self.ctx.emit({"type": "adapt_path", "node": self.name, "samples": len(adapted),
                       "dT_B": xyzrpy_from_T(dT_B).tolist()})
        self.feedback_message = f"adapted {len(adapted)} samples"
        return Status.SUCCESS
