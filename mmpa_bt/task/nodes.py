"""Node types of the task tree: the :class:`NodeType` descriptor and the parameter schemas.

A node type is declared once, on what builds it (the BehaviorTree.CPP ``providedPorts``
idea): a leaf on its behaviour class, e.g. ``Navigate.NODE = NodeType("navigate",
NodeKind.LEAF, NavigateParams)``. The application collects the declarations into its
registry (``mmpa_bt.app.tree.NODE_TYPES``) and hands it to the task file
(``taskfile.load_task(path, node_types=...)``). This module is pure: pydantic only, no
py_trees, no registry, so ``mmpa validate`` stays fast.

Every node type has a *kind*:

- ``composite``: takes ``children`` (a list of at least one node); ``sequence``, ``selector``.
- ``decorator``: takes exactly one ``child`` node; ``retry``.
- ``leaf``: takes no children; ``navigate``, ``ipe``, ``adapt_path``, ``plan_and_execute``,
  ``stop_arm``, ``move_named``, ``fail``.

Structural keys (``children`` / ``child``) are handled by the task-file parser; the
parameter model holds everything else. All parameter models forbid unknown keys, are
strict (a quoted ``"120"`` is not a number, ``true`` is not an integer), reject
``inf``/``nan`` and are frozen. Units are part of the names (``timeout_s``,
``translation_m``, ``rotation_deg``); ``speed_scale`` is a fraction of the robot's
joint velocity and acceleration limits. Bounds: ``retry`` runs its child at most
``MAX_ATTEMPTS`` times and every ``timeout_s`` is at most ``MAX_TIMEOUT_S`` (24 h).
``describe()`` of a parameter model is the one-line summary that ``mmpa show`` prints
beside the node type (e.g. ``x5``).

Adding a node type: a parameter model here (or beside the behaviour), the declaration
on the behaviour class, and ``mmpa_bt.app.tree.register_behaviour(Cls)``::

    class WaitParams(NodeParams):
        duration_s: float = Field(gt=0)

        def describe(self) -> str:
            return f"{self.duration_s:g} s"

    class Wait(RobotBehaviour):
        NODE = NodeType("wait", NodeKind.LEAF, WaitParams)
"""

from __future__ import annotations

import keyword
import re
from dataclasses import dataclass
from enum import Enum
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from mmpa_bt.ipe import Alpha


class NodeKind(str, Enum):
    """How many children a node type takes."""

    COMPOSITE = "composite"  # 'children': list of >= 1 nodes
    DECORATOR = "decorator"  # 'child': exactly one node
    LEAF = "leaf"  # no children

    @property
    def child_key(self) -> str | None:
        """The task-file key that holds this kind's children (None for leaves)."""
        return {NodeKind.COMPOSITE: "children", NodeKind.DECORATOR: "child"}.get(self)


#: the most runs of a ``retry`` child (beta), and the longest timeout of any node (s, 24 h)
MAX_ATTEMPTS = 100
MAX_TIMEOUT_S = 86_400.0


def _timeout(default_s: float) -> Any:
    """A ``timeout_s`` field: seconds, > 0 and at most MAX_TIMEOUT_S."""
    return Field(default=default_s, gt=0, le=MAX_TIMEOUT_S)


#: Task-file keys that hold children; never parameter names.
STRUCTURAL_KEYS: frozenset[str] = frozenset({"children", "child"})


class NodeParams(BaseModel):
    """Base of every node's parameter model: strict, frozen, unknown keys forbidden.

    ``name`` is the node's display name in the tree and the run report (one line, at
    most 80 characters); it defaults to the node type and need not be unique.
    """

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)

    name: str | None = Field(default=None, min_length=1, max_length=80)

    @field_validator("name")
    @classmethod
    def _one_line(cls, value: str | None) -> str | None:
        if value is not None and any(ord(ch) < 32 or ord(ch) == 127 for ch in value):
            raise ValueError("must be one line without control characters")
        return value

    def describe(self) -> str:
        """``key value`` for every parameter that differs from its default (name excluded)."""
        parts = []
        for field_name, field in type(self).model_fields.items():
            if field_name == "name":
                continue
            value = getattr(self, field_name)
            if field.is_required() or value != field.get_default(call_default_factory=True):
                parts.append(f"{field_name} {value}")
        return ", ".join(parts)


def _fmt_num(value: float) -> str:
    return f"{value:g}"


class _NamedPoseRef:
    """Marker in field metadata: the string names a pose from the robot configuration."""

    def __repr__(self) -> str:
        return "NamedPoseRef"


NAMED_POSE_REF = _NamedPoseRef()

#: A string field that names a robot named pose (checked against the robot's poses).
NamedPose = Annotated[str, Field(min_length=1), NAMED_POSE_REF]


def named_pose_fields(params_model: type[BaseModel]) -> list[str]:
    """Names of the fields of ``params_model`` declared as :data:`NamedPose`."""
    return [
        name
        for name, field in params_model.model_fields.items()
        if any(m is NAMED_POSE_REF for m in field.metadata)
    ]


# --------------------------------------------------------------------------- schemas


class SequenceParams(NodeParams):
    """``sequence``: ticks its children in order; fails at the first failure."""


class SelectorParams(NodeParams):
    """``selector``: ticks its children in order until one succeeds (fallback)."""


class RetryParams(NodeParams):
    """``retry``: reruns its child after a *retryable* failure (IPE's beta).

    ``attempts`` is the total number of runs of the child (1 = no retry). A failure whose
    reason is not retryable (``mmpa_bt.reasons.is_retryable``) ends the retry at once.
    """

    attempts: int = Field(ge=1, le=MAX_ATTEMPTS)

    def describe(self) -> str:
        return f"x{self.attempts}"


class NavigateParams(NodeParams):
    """``navigate``: drive the mobile base to the bundle's taught parking pose."""

    timeout_s: float = _timeout(120.0)

    def describe(self) -> str:
        return f"timeout {_fmt_num(self.timeout_s)} s"


class BaseOffsetLimits(BaseModel):
    """The largest base offset dT_B an IPE estimate may imply for a parked ground vehicle:
    ``translation_m`` (m) and ``tilt_deg`` (deg, angle between the taught and the current
    arm-base z axes; a speed bump tilts a base by a few degrees)."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)

    translation_m: float = Field(default=1.0, gt=0)
    tilt_deg: float = Field(default=15.0, gt=0)


class IPEParams(NodeParams):
    """``ipe``: one IPE iteration: move to the sampling pose, capture, register, update dT_B.

    Succeeds when the camera offset is within ``alpha``; wrap it in ``retry`` for beta.
    ``timeout_s`` bounds the whole iteration (motion + capture + registration). An estimate
    beyond ``max_base_offset`` fails the iteration (``IPE_REGISTRATION_FAILED``) before the
    arm moves on it.
    """

    alpha: Alpha = Field(default_factory=Alpha)   # the one type of alpha (mmpa_bt.ipe)
    max_base_offset: BaseOffsetLimits = Field(default_factory=BaseOffsetLimits)
    search_yaw_deg: list[float] = Field(
        default_factory=lambda: [25.0, -25.0], max_length=8,
        description="when the taught view does not recognise the scene (a base turned far), look again "
                    "from the sampling pose turned by each of these angles about the arm base's z axis (deg), "
                    "one per retry attempt; [] turns the search off")
    timeout_s: float = _timeout(60.0)

    @field_validator("search_yaw_deg")
    @classmethod
    def _search_angles(cls, v: list[float]) -> list[float]:
        bad = [a for a in v if not 0.0 < abs(a) <= 90.0]
        if bad:
            raise ValueError(f"search angles must be non-zero and within +-90 deg, got {bad}")
        return v

    def describe(self) -> str:
        search = "/".join(f"{a:+g}" for a in self.search_yaw_deg)
        return (
            f"alpha {self.alpha.translation_m * 1000:.1f} mm / {_fmt_num(self.alpha.rotation_deg)} deg, "
            + (f"search {search} deg, " if search else "")
            + f"timeout {_fmt_num(self.timeout_s)} s"
        )


class AdaptPathParams(NodeParams):
    """``adapt_path``: transform the taught TCP path by the estimated base offset dT_B."""


class PlanAndExecuteParams(NodeParams):
    """``plan_and_execute``: plan joint motion for the adapted path and execute it."""

    speed_scale: float = Field(default=0.5, gt=0, le=1)
    timeout_s: float = _timeout(300.0)

    def describe(self) -> str:
        return f"speed {_fmt_num(self.speed_scale)}, timeout {_fmt_num(self.timeout_s)} s"


class StopArmParams(NodeParams):
    """``stop_arm``: stop any arm motion; succeeds once the arm reports standstill."""

    timeout_s: float = _timeout(5.0)

    def describe(self) -> str:
        return f"timeout {_fmt_num(self.timeout_s)} s"


class MoveNamedParams(NodeParams):
    """``move_named``: joint move to a named pose of the robot configuration (e.g. ``stow``)."""

    pose: NamedPose
    speed_scale: float = Field(default=0.5, gt=0, le=1)
    timeout_s: float = _timeout(60.0)

    def describe(self) -> str:
        return f"pose {self.pose}, speed {_fmt_num(self.speed_scale)}, timeout {_fmt_num(self.timeout_s)} s"


class FailParams(NodeParams):
    """``fail``: always fails, keeping the failure reason already on the blackboard."""


# ------------------------------------------------------------------------ node type


_NODE_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")


@dataclass(frozen=True)
class NodeType:
    """A node type: its task-file name (lower_snake_case), kind and parameter model.

    Declared on the class that builds it (``NODE = NodeType(...)``). Raises ValueError for
    a bad name or kind, a parameter model that does not derive from :class:`NodeParams`,
    or one that uses a structural key (``children``/``child``) as a parameter.
    """

    name: str
    kind: NodeKind
    params_model: type[NodeParams]

    def __post_init__(self) -> None:
        name, model = self.name, self.params_model
        if not (isinstance(name, str) and _NODE_NAME_RE.match(name)) or keyword.iskeyword(name):
            raise ValueError(f"node type name {name!r} must be lower_snake_case")
        object.__setattr__(self, "kind", NodeKind(self.kind))  # also accepts "leaf" etc.
        if not (isinstance(model, type) and issubclass(model, NodeParams)):
            raise ValueError(f"params model of {name!r} must derive from NodeParams")
        clash = STRUCTURAL_KEYS & set(model.model_fields)
        if clash:
            raise ValueError(f"params model of {name!r} uses structural key(s) {sorted(clash)}")

    @property
    def param_names(self) -> list[str]:
        """Parameter keys the task file may use for this node (structural keys excluded)."""
        return list(self.params_model.model_fields)
