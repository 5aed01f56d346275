"""The simulator's scenes: one module per scene family and a registry of builders.

``build_scene(config)`` builds the scene named by ``config.scene``
(drivers.sim.config.SCENE_NAMES) with the builder that ``SCENE_BUILDERS`` names for it:

- ``base``: ``SceneObject`` and the ray-castable, shaded ``Scene``;
- ``shapes``: mesh primitives and textured objects made of them;
- ``workbench``: the demo workbench, and the floor and table the other scenes share;
- ``sites``: the paper's sites 1 and 2; ``ablation``: its ablation scenes A.0 .. B.3;
- ``mesh``: a user mesh file (``scene: mesh``);
- ``registry``: scene name -> builder, the terrain's speed bump, ``build_scene``.

Geometry is in the map frame (z up, metres); textures come from ``TEXTURE_SEED``.
"""

from drivers.sim.scene.base import TEXTURE_SEED, Scene, SceneObject
from drivers.sim.scene.registry import SCENE_BUILDERS, SceneBuilder, build_scene, speed_bump_object
from drivers.sim.scene.workbench import build_workbench_scene, floor_object, table_objects, workbench_objects

__all__ = [
    "SCENE_BUILDERS",
    "TEXTURE_SEED",
    "Scene",
    "SceneBuilder",
    "SceneObject",
    "build_scene",
    "build_workbench_scene",
    "floor_object",
    "speed_bump_object",
    "table_objects",
    "workbench_objects",
]
