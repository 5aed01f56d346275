"""Which builder makes which scene: ``config.scene`` -> objects, and ``build_scene``."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from drivers.sim.scene.ablation import ABLATION_SCENES, ablation_objects
from drivers.sim.scene.base import TEXTURE_SEED, Scene, SceneObject
from drivers.sim.scene.mesh import mesh_scene_objects
from drivers.sim.scene.shapes import _Rz
from drivers.sim.scene.sites import site1_objects, site2_objects
from drivers.sim.scene.workbench import workbench_objects
from drivers.sim.textures import TriplanarMap, stripes_texture
from mmpa_bt.geometry import inv_T, make_T

if TYPE_CHECKING:
    from drivers.sim.config import WorldConfig

__all__ = ["SCENE_BUILDERS", "SceneBuilder", "build_scene", "speed_bump_object"]

#: Builds a scene's objects from the world config; textures are drawn from the generator.
SceneBuilder = Callable[["WorldConfig", np.random.Generator], list[SceneObject]]

#: Scene name (drivers.sim.config.SCENE_NAMES) -> builder.
SCENE_BUILDERS: dict[str, SceneBuilder] = {
    "workbench": workbench_objects,
    "site1": site1_objects,
    "site2": site2_objects,
    "mesh": lambda cfg, rng: mesh_scene_objects(cfg.mesh, rng),
    **{name: (lambda cfg, rng: ablation_objects(cfg.scene, rng)) for name in ABLATION_SCENES},
}


def speed_bump_object(config: WorldConfig) -> SceneObject | None:
    """The terrain's speed bump (rubber: black with yellow stripes), or None."""
    from drivers.sim.terrain import speed_bump_mesh

    b = config.terrain.speed_bump
    if b is None:
        return None
    T = make_T(_Rz(b.yaw_deg), (b.center_xy[0], b.center_xy[1], 0.0))
    tex = stripes_texture(64, 256, (0.1, 0.1, 0.1), (0.9, 0.75, 0.1), 24, 90)
    return SceneObject("speed_bump", speed_bump_mesh(b), TriplanarMap(inv_T(T), tex, 0.004))


def build_scene(config: WorldConfig | None = None, stage: str = "teaching") -> Scene:
    """The scene named by ``config.scene`` (drivers.sim.config.SCENE_NAMES), plus the terrain's
    speed bump and the calibration board (drivers.sim.scene.board) when there are. Textures come
    from ``TEXTURE_SEED``, not the world's seed.

    ``stage`` ``automation`` applies the world's ``errors.scene_change`` when it is enabled
    (drivers.sim.scene_change: objects moved, an occluder, the light turned); ``teaching``
    (default) is the scene as taught."""
    from drivers.sim.config import WorldConfig

    if stage not in ("teaching", "automation"):
        raise ValueError(f"stage: expected 'teaching' or 'automation', got {stage!r}")
    cfg = config if config is not None else WorldConfig()
    rng = np.random.default_rng(TEXTURE_SEED)
    builder = SCENE_BUILDERS.get(cfg.scene)
    # an unknown name goes to the ablation builder, which names it in its ValueError
    objs = builder(cfg, rng) if builder is not None else ablation_objects(cfg.scene, rng)
    bump = speed_bump_object(cfg)
    if bump is not None:
        objs.append(bump)
    if cfg.calibration_board is not None:
        from drivers.sim.scene.board import calibration_board_object

        objs.append(calibration_board_object(cfg.calibration_board))
    change = cfg.errors.scene_change
    if stage == "automation" and change.enabled:
        from drivers.sim.scene_change import changed_light_dir, changed_scene_objects

        scene = Scene.from_objects(changed_scene_objects(objs, change, cfg.demo))
        scene.light_dir_map = changed_light_dir(scene.light_dir_map, change)
        return scene
    return Scene.from_objects(objs)
