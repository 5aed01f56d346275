"""Which zenoh session each process of a robot opens: its robot config's bus profile and its role.

``loopback``: the zenoh json5 file named by ``bus.config`` (every role the same).
``secure``: drivers.bus.secure with the certificates of ``bus.certs``; the role picks the
certificate and so what the router lets the process do (runner, monitor, arm, camera, base, sim,
router).
"""

from __future__ import annotations

from drivers.bus.secure import SecureProfile
from drivers.bus.session import BusConfig, BusConfigError
from mmpa_bt.robot_config import RobotConfig


def secure_profile(cfg: RobotConfig) -> SecureProfile | None:
    """The robot's secure profile, or None when it uses the loopback profile."""
    if cfg.bus.profile != "secure":
        return None
    certs_dir = cfg.resolve(cfg.bus.certs)
    assert certs_dir is not None and cfg.bus.router is not None   # checked by BusSection
    return SecureProfile(robot_id=cfg.robot_id, certs_dir=certs_dir, router=cfg.bus.router)


def bus_config_for(cfg: RobotConfig, role: str) -> BusConfig:
    """The session config of ``role`` on this robot. Raises a ConfigurationError naming the
    robot config's field when the profile cannot be used (no file, missing certificates)."""
    profile = secure_profile(cfg)
    if profile is not None:
        return BusConfig(settings=profile.zenoh_settings(role), secure=True)
    if cfg.bus.config is None:
        raise BusConfigError(f"{cfg.source}: bus.config: robot {cfg.robot_id!r} names no zenoh config file "
                             f"(or set bus.profile: secure)")
    path = cfg.resolve(cfg.bus.config)
    try:
        return BusConfig.from_file(path)
    except BusConfigError as exc:
        raise BusConfigError(f"{cfg.source}: bus.config: {exc}") from None
