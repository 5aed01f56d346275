"""Configuration of the Nav2 base driver: the ``nav2`` section of a robot config.

Key expressions are templates filled with ``{ns}`` (the namespace with a trailing "/",
or "" when there is none), ``{action}`` (``action_name``), ``{domain}`` (``domain_id``),
``{pose_topic}`` and ``{tf_topic}``. Defaults by ``flavour``:

============ ========================================== ===================================================
key          ros2dds (zenoh-bridge-ros2dds)             rmw_zenoh
============ ========================================== ===================================================
send_goal    {ns}{action}/_action/send_goal             {domain}/{ns}{action}/_action/send_goal/*/*
get_result   {ns}{action}/_action/get_result            {domain}/{ns}{action}/_action/get_result/*/*
cancel_goal  {ns}{action}/_action/cancel_goal           {domain}/{ns}{action}/_action/cancel_goal/*/*
feedback     {ns}{action}/_action/feedback              {domain}/{ns}{action}/_action/feedback/*/*
status       {ns}{action}/_action/status                {domain}/{ns}{action}/_action/status/*/*
pose         {ns}{pose_topic}                           {domain}/{ns}{pose_topic}/*/*
tf           {ns}{tf_topic}                             {domain}/{ns}{tf_topic}/*/*
============ ========================================== ===================================================

zenoh-bridge-ros2dds names a ROS 2 entity ``/ns/name`` ``ns/name`` in zenoh (after its own
``namespace`` option strips the bridge's namespace); rmw_zenoh uses
``<domain>/<name>/<type>/<type hash>``: the two ``*`` match the type name and the
RIHS01 hash, which depend on the distro's definitions. Set a key explicitly under ``keys``
to override a default (e.g. a bridge with a zenoh namespace prefix).

Example::

    nav2:
      flavour: ros2dds
      distro: jazzy
      namespace: ""               # e.g. robot1 for /robot1/navigate_to_pose
      pose_source: amcl_pose      # or tf (map -> odom -> base_link)
      goal_timeout_s: 600
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from mmpa_bt.errors import ConfigurationError


class Nav2ConfigError(ConfigurationError, ValueError):
    """The ``nav2`` section is missing or invalid; the text names file and field."""


_DEFAULT_KEYS = {
    "ros2dds": {
        "send_goal": "{ns}{action}/_action/send_goal",
        "get_result": "{ns}{action}/_action/get_result",
        "cancel_goal": "{ns}{action}/_action/cancel_goal",
        "feedback": "{ns}{action}/_action/feedback",
        "status": "{ns}{action}/_action/status",
        "pose": "{ns}{pose_topic}",
        "tf": "{ns}{tf_topic}",
    },
    "rmw_zenoh": {
        "send_goal": "{domain}/{ns}{action}/_action/send_goal/*/*",
        "get_result": "{domain}/{ns}{action}/_action/get_result/*/*",
        "cancel_goal": "{domain}/{ns}{action}/_action/cancel_goal/*/*",
        "feedback": "{domain}/{ns}{action}/_action/feedback/*/*",
        "status": "{domain}/{ns}{action}/_action/status/*/*",
        "pose": "{domain}/{ns}{pose_topic}/*/*",
        "tf": "{domain}/{ns}{tf_topic}/*/*",
    },
}
KEY_NAMES: tuple[str, ...] = tuple(_DEFAULT_KEYS["ros2dds"])


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Nav2Keys(_Strict):
    """Explicit key expression templates (None: the flavour's default)."""

    send_goal: str | None = None
    get_result: str | None = None
    cancel_goal: str | None = None
    feedback: str | None = None
    status: str | None = None
    pose: str | None = None
    tf: str | None = None


class Nav2Config(_Strict):
    """The ``nav2`` section (see the module docstring). Times in seconds, lengths in metres."""

    flavour: Literal["ros2dds", "rmw_zenoh"] = "ros2dds"
    #: ROS 2 distro of the Nav2 stack: the NavigateToPose result differs (error code in jazzy).
    distro: Literal["jazzy", "humble"] = "jazzy"
    namespace: str = ""
    domain_id: int = Field(default=0, ge=0, le=232)
    action_name: str = "navigate_to_pose"
    keys: Nav2Keys = Nav2Keys()
    #: Where the robot pose comes from: amcl's PoseWithCovarianceStamped, or tf map->odom->base.
    pose_source: Literal["amcl_pose", "tf"] = "amcl_pose"
    pose_topic: str = "amcl_pose"
    tf_topic: str = "tf"
    frame_id: str = "map"
    odom_frame: str = "odom"
    base_frame: str = "base_link"
    #: A pose older than this (seconds, host clock since it arrived) is refused; None: any age.
    pose_max_age_s: float | None = Field(default=None, gt=0)
    #: Ask the pose key once at start (a bridge's cache of a transient-local topic answers).
    pose_query_on_start: bool = True
    behavior_tree: str = ""
    send_goal_timeout_s: float = Field(default=5.0, gt=0)
    cancel_timeout_s: float = Field(default=5.0, gt=0)
    #: One get_result query waits at most this long, then is asked again (the bridge's
    #: queries_timeout for get_result may be shorter than a navigation).
    result_query_timeout_s: float = Field(default=60.0, gt=0)
    #: A navigation without a result after this long is cancelled and FAILED (TIMEOUT).
    goal_timeout_s: float = Field(default=600.0, gt=0)
    #: Goal checks before anything is sent: Nav2 plans in the plane.
    max_goal_height_m: float = Field(default=0.05, ge=0)
    max_goal_tilt_deg: float = Field(default=2.0, ge=0)
    #: rmw_zenoh request attachment: "plain" (int64 seq, int64 stamp ns, 16-byte gid; rmw_zenoh
    #: >= 0.2 / Jazzy patch releases) or "named" (each field preceded by its name, early releases).
    rmw_zenoh_attachment: Literal["plain", "named"] = "plain"
    #: Optional liveliness key whose token shows the action server is reachable (is_alive).
    liveliness_key: str | None = None

    @field_validator("namespace")
    @classmethod
    def _ns(cls, v: str) -> str:
        v = v.strip("/")
        if any(c in v for c in "*$?#") or "//" in v:
            raise ValueError(f"namespace {v!r}: expected a ROS namespace such as 'robot1' or 'fleet/robot1'")
        return v

    @field_validator("action_name", "pose_topic", "tf_topic")
    @classmethod
    def _name(cls, v: str) -> str:
        v = v.strip("/")
        if not v or any(c in v for c in "*$?#"):
            raise ValueError(f"{v!r}: expected a ROS name such as 'navigate_to_pose'")
        return v

    def key(self, name: str) -> str:
        """The key expression of ``name`` (one of :data:`KEY_NAMES`)."""
        if name not in KEY_NAMES:
            raise KeyError(name)
        template = getattr(self.keys, name) or _DEFAULT_KEYS[self.flavour][name]
        ns = f"{self.namespace}/" if self.namespace else ""
        try:
            key = template.format(ns=ns, action=self.action_name, domain=self.domain_id,
                                  pose_topic=self.pose_topic, tf_topic=self.tf_topic)
        except (KeyError, IndexError, ValueError) as exc:
            raise Nav2ConfigError(f"nav2.keys.{name}: template {template!r}: {exc}") from None
        if not key or key.startswith("/") or key.endswith("/") or "//" in key:
            raise Nav2ConfigError(f"nav2.keys.{name}: {key!r} is not a valid zenoh key expression")
        return key

    def all_keys(self) -> dict[str, str]:
        return {n: self.key(n) for n in KEY_NAMES}

    @classmethod
    def from_section(cls, section: dict[str, Any] | None, source: Path | str | None = None) -> Nav2Config:
        """Validate the raw ``nav2`` dict; errors name ``<file>: nav2.<field>: <message>``."""
        from mmpa_bt.robot_config import validate_section

        where = str(source) if source is not None else "<robot config>"
        cfg = validate_section("nav2", section, cls, Nav2ConfigError, source,
                               "the Nav2 driver needs it; 'nav2: {}' takes every default")
        try:
            cfg.all_keys()
        except Nav2ConfigError as exc:
            raise Nav2ConfigError(f"{where}: {exc}") from None
        return cfg
