"""The ChArUco calibration board of a world (``calibration_board``): a thin printed box.

The board image (mmpa_bt.calibration.board.board_image, white margin included) is mapped onto
the box's faces by a ``PlanarMap`` in OpenCV's board frame (x, y on the printed surface, z
into the board; drivers.sim.config.CalibrationBoardConfig.T_map_board), at
``texels_per_square`` texels per square; the box's sides show the margin's white.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from drivers.sim.scene.base import SceneObject
from drivers.sim.scene.shapes import _box
from drivers.sim.textures import PlanarMap
from mmpa_bt.calibration.board import board_image
from mmpa_bt.geometry import inv_T, make_T

if TYPE_CHECKING:
    from drivers.sim.config import CalibrationBoardConfig

__all__ = ["calibration_board_object"]


def calibration_board_object(cfg: CalibrationBoardConfig) -> SceneObject:
    """The board as a scene object named ``calibration_board`` (map frame, metres)."""
    spec = cfg.board_spec()
    texel_m = spec.square_m / cfg.texels_per_square
    margin_px = int(round(cfg.margin_m / texel_m))
    grey = board_image(spec, cfg.texels_per_square, margin_px)
    # printed paper: not quite black and white (and the light shades it)
    tex = (0.06 + 0.86 * (grey.astype(np.float32) / 255.0))[..., None].repeat(3, axis=2)
    margin_m = margin_px * texel_m
    w, h = spec.size_m
    T_map_board = cfg.T_map_board()
    T_map_box = T_map_board @ make_T(None, (w / 2, h / 2, cfg.thickness_m / 2))
    mesh = _box((w + 2 * margin_m, h + 2 * margin_m, cfg.thickness_m), T_map_box)
    color = PlanarMap(inv_T(T_map_board), tex.astype(np.float32), texel_m, axes=(0, 1),
                      origin=(-margin_m, -margin_m), wrap=False)
    return SceneObject("calibration_board", mesh, color)
