"""The declared blackboard keys of an MMPA run (namespace ``/mmpa/``) and their helpers.

Keys (value types; frames per DESIGN.md §3):

- ``reason`` (str | None): the FIRST failure reason code (:class:`mmpa_bt.reasons.Reason`
  value) of the run; later failures (e.g. in the recover branch) never overwrite it.
  Only :func:`init_blackboard` resets it, and :class:`behaviors.retry.ReasonAwareRetry`
  restores it to its value before the child ran when it retries a retryable failure,
  so a retried-and-then-successful ``IPE_NOT_CONVERGED`` leaves no reason behind.
- ``reason_message`` (str | None): human-readable detail of ``reason``.
- ``last_failure`` (dict | None): ``{"reason", "message", "node"}`` of the most recent
  failure, always overwritten; this is what the retry decorator reads.
- ``dT_B`` (4x4 ndarray | None): current base-offset estimate, ``p_base_k = dT_B @ p_base_0``.
- ``ipe_iterations`` (list[dict]): one record per IPE iteration that produced an estimate:
  ``{k, dT_C: [x, y, z, roll, pitch, yaw] (m, deg), translation_m, rotation_deg, fitness,
  inlier_rmse, register_s, dT_B: 4x4 nested list}``.
- ``ipe_search`` (list[dict]): the views from which IPE did not recognise the scene before it
  had any estimate (the taught view, then the search views turned about the arm base):
  ``{k, yaw_deg, failure}``.
- ``ipe_converged`` (bool): the last IPE iteration's camera offset was within alpha.
- ``adapted_path`` (TaughtPath | None): the taught path in the current arm-base frame.
- ``path_motion_id`` (str | None): the arm motion id of the executed path.
- ``motions`` (list[dict]): EVERY arm motion started by any behaviour:
  ``{id, purpose, q_final (list, rad), node}`` (+ ``pose`` for ``move_named``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import py_trees

from mmpa_bt.reasons import Reason

NAMESPACE = "/mmpa"

#: key -> factory of its initial value
KEYS: dict[str, Callable[[], Any]] = {
    "reason": lambda: None,
    "reason_message": lambda: None,
    "last_failure": lambda: None,
    "dT_B": lambda: None,
    "ipe_iterations": list,
    "ipe_search": list,
    "ipe_converged": lambda: False,
    "adapted_path": lambda: None,
    "path_motion_id": lambda: None,
    "motions": list,
}


def key(name: str) -> str:
    """Absolute blackboard key of a declared key name (``"reason"`` -> ``"/mmpa/reason"``)."""
    if name not in KEYS:
        raise KeyError(f"undeclared blackboard key {name!r}; declared: {sorted(KEYS)}")
    return f"{NAMESPACE}/{name}"


def make_client(name: str, read: Iterable[str] = (), write: Iterable[str] = ()) -> py_trees.blackboard.Client:
    """A blackboard client in ``/mmpa`` with the given declared keys registered."""
    client = py_trees.blackboard.Client(name=name, namespace=NAMESPACE)
    write = set(write)
    for k in write:
        key(k)
        client.register_key(key=k, access=py_trees.common.Access.WRITE)
    for k in set(read) - write:
        key(k)
        client.register_key(key=k, access=py_trees.common.Access.READ)
    return client


_admin: py_trees.blackboard.Client | None = None


def _admin_client() -> py_trees.blackboard.Client:
    global _admin
    if _admin is None:
        _admin = make_client("mmpa_blackboard", write=KEYS)
    return _admin


def init_blackboard() -> None:
    """Set every declared key to its initial value (start of a run)."""
    bb = _admin_client()
    for name, factory in KEYS.items():
        bb.set(name, factory())


def get(name: str) -> Any:
    """Current value of a declared key (KeyError when the blackboard was not initialised)."""
    return _admin_client().get(name)


def fail_with(reason: Reason | str, message: str, node: str | None = None) -> py_trees.common.Status:
    """Record a failure and return ``Status.FAILURE``.

    ``last_failure`` is always overwritten; ``reason`` / ``reason_message`` only when no
    reason has been recorded yet (the first failure wins).
    """
    code = Reason(reason).value
    bb = _admin_client()
    bb.set("last_failure", {"reason": code, "message": message, "node": node})
    if not bb.exists("reason") or bb.get("reason") is None:
        bb.set("reason", code)
        bb.set("reason_message", message)
    return py_trees.common.Status.FAILURE
