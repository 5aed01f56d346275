"""The simulated world's configuration (pydantic, unknown keys forbidden).

A world config fixes everything the simulator needs: the robot id, the TRUE
mounting transforms (``T_mobile_base``, ``T_tcp_camera``), the start pose of the
base, the camera model and its noise, the parking-error distribution of the base,
the sim clock's speed-up, a seed, and the demo world's landmarks (LAYOUT.md).

Poses in the YAML are 6-vectors ``[x, y, z, roll, pitch, yaw]`` (m, degrees,
extrinsic xyz, as ``mmpa_bt.geometry.T_from_xyzrpy``) or 4x4 nested lists; the
``*_T()`` methods return 4x4 numpy arrays.

The parking-error presets are the paper's "Initial Parking Pose Accuracy" table
(shared/paper/results.json, ``initial_parking_pose``): mean and standard deviation
per axis ``[tx, ty, tz, roll, pitch, yaw]`` in metres and degrees.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from mmpa_bt.geometry import T_from_xyzrpy, is_rigid, make_T
from mmpa_bt.rgbd import Intrinsics

__all__ = [
    "PARKING_PRESETS",
    "CameraNoiseConfig",
    "CameraConfig",
    "ArmConfig",
    "BaseConfig",
    "ParkingErrorConfig",
    "SamplingCameraLandmark",
    "ValveLandmark",
    "DemoLandmarks",
    "WorldConfig",
    "CONFIGS_DIR",
    "DEFAULT_WORLD_PATH",
    "load_world_config",
]

#: repo root / configs (drivers/sim/config.py -> parents[2])
CONFIGS_DIR: Path = Path(__file__).resolve().parents[2] / "configs"
DEFAULT_WORLD_PATH: Path = CONFIGS_DIR / "sim" / "demo_world.yaml"

#: The paper's initial parking pose accuracy per site: axes [tx, ty, tz, roll, pitch, yaw], m and deg.
PARKING_PRESETS: dict[str, dict[str, list[float]]] = {
    "site1": {
        "mean": [0.0011, -0.0995, -0.0012, 0.2151, -0.0036, 0.0023],
        "std": [0.0281, 0.0179, 0.0013, 0.1593, 0.1439, 2.9214],
    },
    "site2": {
        "mean": [0.0505, 0.0539, -0.0011, 0.1155, -0.1733, 1.6706],
        "std": [0.0287, 0.0287, 0.0014, 0.0784, 0.1295, 2.7079],
    },
    "site2p": {
        "mean": [0.0779, 0.0261, -0.0042, 0.0079, 0.7932, -1.9701],
        "std": [0.0569, 0.1060, 0.0054, 1.2595, 2.6967, 14.7211],
    },
}

_UR5E_HOME_Q = [0.0, -1.9, 2.2, -1.87, -1.5708, 0.0]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _pose_to_matrix(v: Any, name: str) -> list[list[float]]:
    """A 6-vector [x,y,z,roll,pitch,yaw] (m, deg) or a 4x4 nested list -> validated 4x4 list."""
    arr = np.asarray(v, dtype=float)
    if arr.shape == (6,):
        T = T_from_xyzrpy(arr)
    elif arr.shape == (4, 4):
        T = arr
    else:
        raise ValueError(f"{name}: expected [x, y, z, roll, pitch, yaw] (m, deg) or a 4x4 matrix, got shape {arr.shape}")
    if not is_rigid(T, tol=1e-5):
        raise ValueError(f"{name}: not a rigid transform")
    return T.tolist()


def _vec(v: Any, n: int, name: str) -> list[float]:
    arr = np.asarray(v, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected {n} finite numbers, got {v!r}")
    return arr.tolist()


class CameraNoiseConfig(_Model):
    """Sensor noise of the simulated D435-like camera.

    Depth noise: Gaussian with RMS ``depth_k_per_m * z**2`` (stereo error grows with
    the square of the depth). The default 0.0028 1/m gives 1.0 mm at 0.6 m (wrist
    range), 2.5 mm at 0.95 m and 11 mm at 2 m, the order of a D435 at 640x480.
    """

    depth_k_per_m: float = Field(0.0028, ge=0.0)
    color_sigma: float = Field(2.0, ge=0.0, description="std of additive colour noise, uint8 levels")
    grazing_cos_min: float = Field(0.1, ge=0.0, lt=1.0,
                                   description="drop a depth reading when |cos(incidence)| is below this")


class CameraConfig(_Model):
    """Pinhole camera (colour and registered depth), optical frame x right, y down, z forward."""

    width: int = Field(640, gt=0)
    height: int = Field(480, gt=0)
    fx: float = Field(615.0, gt=0)
    fy: float = Field(615.0, gt=0)
    cx: float = 319.5
    cy: float = 239.5
    depth_min_m: float = Field(0.15, gt=0)
    depth_max_m: float = Field(4.0, gt=0)
    noise: CameraNoiseConfig = CameraNoiseConfig()

    @model_validator(mode="after")
    def _check_range(self) -> "CameraConfig":
        if self.depth_max_m <= self.depth_min_m:
            raise ValueError("camera: depth_max_m must exceed depth_min_m")
        return self

    def intrinsics(self) -> Intrinsics:
        return Intrinsics(fx=self.fx, fy=self.fy, cx=self.cx, cy=self.cy, width=self.width, height=self.height)


class ArmConfig(_Model):
    """The simulated arm: model, start joints (rad), joint speed limit and start tolerance."""

    model: Literal["ur5e"] = "ur5e"
    initial_q: list[float] = Field(default_factory=lambda: list(_UR5E_HOME_Q))
    max_joint_speed_rad_s: float = Field(float(np.pi), gt=0)
    start_tolerance_rad: float = Field(1e-3, gt=0)

    @field_validator("initial_q", mode="before")
    @classmethod
    def _q(cls, v: Any) -> list[float]:
        return _vec(v, 6, "arm.initial_q")


class BaseConfig(_Model):
    """The simulated mobile base: how long (simulated seconds) a navigation takes."""

    navigation_duration_s: float = Field(5.0, gt=0)


class ParkingErrorConfig(_Model):
    """Where the base parks relative to its goal: ``T_map_mobile = goal @ T_from_xyzrpy(error)``.

    ``error`` is drawn per navigation, each axis independently Gaussian with ``mean`` and
    ``std`` ([tx, ty, tz, roll, pitch, yaw], m and degrees). Give either ``preset``
    (site1, site2, site2p: the paper's table) or ``mean`` and ``std``; nothing = site1.
    ``fixed_xy_yaw`` [x, y, yaw] (m, m, deg), when set, replaces the draw by exactly
    ``[x, y, 0, 0, 0, yaw]``.
    """

    preset: Literal["site1", "site2", "site2p"] | None = None
    mean: list[float]
    std: list[float]
    fixed_xy_yaw: list[float] | None = None

    @model_validator(mode="before")
    @classmethod
    def _resolve_preset(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        data = dict(data)
        preset = data.get("preset")
        has_explicit = "mean" in data or "std" in data
        if preset is not None:
            if has_explicit:
                raise ValueError("parking_error: give either preset or mean/std, not both")
            if preset not in PARKING_PRESETS:
                raise ValueError(f"parking_error.preset: unknown {preset!r}; choose one of {sorted(PARKING_PRESETS)}")
            data["mean"] = list(PARKING_PRESETS[preset]["mean"])
            data["std"] = list(PARKING_PRESETS[preset]["std"])
        elif not has_explicit:
            data["preset"] = "site1"
            data["mean"] = list(PARKING_PRESETS["site1"]["mean"])
            data["std"] = list(PARKING_PRESETS["site1"]["std"])
        elif "mean" not in data or "std" not in data:
            raise ValueError("parking_error: mean and std must be given together")
        return data

    @field_validator("mean", mode="before")
    @classmethod
    def _mean(cls, v: Any) -> list[float]:
        return _vec(v, 6, "parking_error.mean")

    @field_validator("std", mode="before")
    @classmethod
    def _std(cls, v: Any) -> list[float]:
        out = _vec(v, 6, "parking_error.std")
        if min(out) < 0:
            raise ValueError("parking_error.std: must be >= 0")
        return out

    @field_validator("fixed_xy_yaw", mode="before")
    @classmethod
    def _fixed(cls, v: Any) -> list[float] | None:
        return None if v is None else _vec(v, 3, "parking_error.fixed_xy_yaw")

    @classmethod
    def from_preset(cls, name: str, fixed_xy_yaw: list[float] | None = None) -> "ParkingErrorConfig":
        return cls(preset=name, fixed_xy_yaw=fixed_xy_yaw)

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        """One parking error [tx, ty, tz, roll, pitch, yaw] (m, deg)."""
        if self.fixed_xy_yaw is not None:
            x, y, yaw = self.fixed_xy_yaw
            return np.array([x, y, 0.0, 0.0, 0.0, yaw])
        return rng.normal(np.asarray(self.mean), np.asarray(self.std))


class SamplingCameraLandmark(_Model):
    """Camera pose at teaching in the map: optical z toward ``look_at``, optical x = z x up(+z map)."""

    position: list[float]
    look_at: list[float]

    @field_validator("position", "look_at", mode="before")
    @classmethod
    def _p(cls, v: Any) -> list[float]:
        return _vec(v, 3, "demo.sampling_camera")

    def T_map_camera(self) -> np.ndarray:
        p = np.asarray(self.position)
        z = np.asarray(self.look_at) - p
        if np.linalg.norm(z) < 1e-9:
            raise ValueError("demo.sampling_camera: look_at equals position")
        z = z / np.linalg.norm(z)
        x = np.cross(z, [0.0, 0.0, 1.0])
        if np.linalg.norm(x) < 1e-6:
            raise ValueError("demo.sampling_camera: looking straight up or down; optical x undefined")
        x = x / np.linalg.norm(x)
        y = np.cross(z, x)
        return make_T(np.stack([x, y, z], axis=1), p)


class ValveLandmark(_Model):
    """The valve handwheel in the map: centre (m), unit axis (facing the robot), rim radius (m)."""

    center: list[float]
    axis: list[float]
    radius: float = Field(gt=0)

    @field_validator("center", mode="before")
    @classmethod
    def _c(cls, v: Any) -> list[float]:
        return _vec(v, 3, "demo.valve.center")

    @field_validator("axis", mode="before")
    @classmethod
    def _a(cls, v: Any) -> list[float]:
        a = np.asarray(_vec(v, 3, "demo.valve.axis"))
        n = np.linalg.norm(a)
        if n < 1e-9:
            raise ValueError("demo.valve.axis: zero vector")
        return (a / n).tolist()


class DemoLandmarks(_Model):
    """Landmarks of the demo world (LAYOUT.md) used by the teach script and the tests."""

    sampling_camera: SamplingCameraLandmark = SamplingCameraLandmark(
        position=[0.50, 0.0, 0.95], look_at=[0.50 + 0.9 * np.cos(np.radians(30)), 0.0, 0.50])
    valve: ValveLandmark = ValveLandmark(center=[0.79, 0.15, 0.70], axis=[-1.0, 0.0, 0.0], radius=0.05)


class WorldConfig(_Model):
    """One simulated world: robot, truth of the mounting transforms, camera, noise, clock, seed."""

    version: Literal[1] = 1
    robot_id: str = Field("sim", min_length=1, pattern=r"^[A-Za-z0-9_\-]+$")
    scene: Literal["workbench"] = "workbench"
    T_mobile_base: list[list[float]] = Field(default_factory=lambda: _pose_to_matrix([0.25, 0, 0.55, 0, 0, 0], "T_mobile_base"))
    T_tcp_camera: list[list[float]] = Field(default_factory=lambda: _pose_to_matrix([0.0, 0.07, 0.03, 0, 0, 0], "T_tcp_camera"))
    T_map_mobile_start: list[list[float]] = Field(default_factory=lambda: np.eye(4).tolist())
    camera: CameraConfig = CameraConfig()
    arm: ArmConfig = ArmConfig()
    base: BaseConfig = BaseConfig()
    parking_error: ParkingErrorConfig = Field(default_factory=ParkingErrorConfig)
    speedup: float = Field(10.0, gt=0, description="simulated seconds per wall second; 1.0 = real time")
    seed: int | None = 0
    demo: DemoLandmarks = DemoLandmarks()

    @field_validator("T_mobile_base", "T_tcp_camera", "T_map_mobile_start", mode="before")
    @classmethod
    def _pose(cls, v: Any, info) -> list[list[float]]:
        return _pose_to_matrix(v, info.field_name)

    def T_mobile_base_T(self) -> np.ndarray:
        return np.array(self.T_mobile_base, dtype=float)

    def T_tcp_camera_T(self) -> np.ndarray:
        return np.array(self.T_tcp_camera, dtype=float)

    def T_map_mobile_start_T(self) -> np.ndarray:
        return np.array(self.T_map_mobile_start, dtype=float)


def load_world_config(path: str | Path | None = None, **overrides: Any) -> WorldConfig:
    """Load a world YAML (None -> configs/sim/demo_world.yaml); ``overrides`` replace top-level keys.

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` (pydantic
    ``ValidationError``) naming the field for a bad one.
    """
    p = Path(path) if path is not None else DEFAULT_WORLD_PATH
    with open(p, encoding="utf-8") as f:
        data = yaml.safe_load(f)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ValueError(f"{p}: expected a mapping at the top level")
    data.update(overrides)
    return WorldConfig.model_validate(data)
