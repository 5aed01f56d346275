"""The simulator: one world (drivers.sim.world) shared by its arm, base and camera drivers.

Heavy imports (open3d) happen only when a scene is built or a frame rendered.
"""

from drivers.sim.arm import SimArm
from drivers.sim.base import SimBase
from drivers.sim.camera import SimCamera, render
from drivers.sim.config import WorldConfig, load_world_config
from drivers.sim.world import SimWorld

__all__ = ["SimWorld", "SimArm", "SimBase", "SimCamera", "render", "WorldConfig", "load_world_config"]
