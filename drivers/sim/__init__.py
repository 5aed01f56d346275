"""The simulator: one world (drivers.sim.world) shared by its arm, base and camera drivers.

Sensor model: drivers.sim.sensor; true arm kinematics: drivers.sim.arm_model; terrain:
drivers.sim.terrain; scenes: drivers.sim.scene (one module per scene family).
Heavy imports (open3d, cv2) happen only when a scene is built or a frame rendered.
"""

from drivers.sim.arm import SimArm
from drivers.sim.base import SimBase
from drivers.sim.camera import SimCamera, render
from drivers.sim.config import WorldConfig, load_world_config, world_names
from drivers.sim.sensor import noise_model_dict
from drivers.sim.world import SimWorld

__all__ = [
           "SimArm",
           "SimBase",
           "SimCamera",
           "SimWorld",
           "WorldConfig",
           "load_world_config",
           "noise_model_dict",
           "render",
           "world_names",
]
