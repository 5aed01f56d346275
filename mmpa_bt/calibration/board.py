"""A ChArUco calibration board: its specification and OpenCV's board object.

Board frame (OpenCV >= 4.7, ``cv2.aruco.CharucoBoard``): origin at the outer corner of the
chessboard where its printed image begins (top-left), x along the ``squares_x`` columns,
y along the ``squares_y`` rows (down the printed image), z into the board (away from a
camera that sees its printed side). Metres. The printed image of ``board_image`` has
``px_per_square`` pixels per square and a white margin of ``margin_px``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import cv2

__all__ = ["ARUCO_DICTIONARIES", "BoardSpec", "board_image", "charuco_board"]

#: OpenCV's predefined ArUco dictionaries (name -> number of markers).
ARUCO_DICTIONARIES: dict[str, int] = {
    **{f"DICT_{b}X{b}_{n}": n for b in (4, 5, 6, 7) for n in (50, 100, 250, 1000)},
    "DICT_ARUCO_ORIGINAL": 1024,
}


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board: ``squares_x`` x ``squares_y`` squares of ``square_m`` (m) with markers of
    ``marker_m`` (m) from ``dictionary`` (an OpenCV name, e.g. ``DICT_5X5_100``)."""

    squares_x: int = 7
    squares_y: int = 5
    square_m: float = 0.035
    marker_m: float = 0.026
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        problem = self.problem()
        if problem is not None:
            raise ValueError(problem)

    def problem(self) -> str | None:
        """Why this board is not valid, or None."""
        if self.squares_x < 3 or self.squares_y < 3:
            return f"board: at least 3 x 3 squares, got {self.squares_x} x {self.squares_y}"
        if not (np.isfinite(self.square_m) and self.square_m > 0):
            return f"board: square_m must be > 0, got {self.square_m!r}"
        if not (np.isfinite(self.marker_m) and 0 < self.marker_m < self.square_m):
            return f"board: marker_m must lie in (0, square_m = {self.square_m}), got {self.marker_m!r}"
        if self.dictionary not in ARUCO_DICTIONARIES:
            return f"board: unknown dictionary {self.dictionary!r} (e.g. DICT_5X5_100; known: {', '.join(ARUCO_DICTIONARIES)})"
        need = self.squares_x * self.squares_y // 2
        if need > ARUCO_DICTIONARIES[self.dictionary]:
            return (f"board: {self.squares_x} x {self.squares_y} squares need {need} markers, "
                    f"{self.dictionary} has {ARUCO_DICTIONARIES[self.dictionary]}")
        return None

    @property
    def size_m(self) -> tuple[float, float]:
        """Width (x) and height (y) of the chessboard (m)."""
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    @property
    def n_corners(self) -> int:
        """Inner chessboard corners (the ChArUco corners)."""
        return (self.squares_x - 1) * (self.squares_y - 1)

    def to_dict(self) -> dict[str, float | int | str]:
        return {"squares_x": self.squares_x, "squares_y": self.squares_y, "square_m": self.square_m,
                "marker_m": self.marker_m, "dictionary": self.dictionary}


def charuco_board(spec: BoardSpec) -> cv2.aruco.CharucoBoard:
    """OpenCV's board object of ``spec``."""
    import cv2

    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
    return cv2.aruco.CharucoBoard((spec.squares_x, spec.squares_y), float(spec.square_m), float(spec.marker_m),
                                  dictionary)


def board_image(spec: BoardSpec, px_per_square: int = 64, margin_px: int = 0) -> np.ndarray:
    """The printed board, uint8 greyscale (H, W): ``px_per_square`` px per square, a white margin
    of ``margin_px`` px on each side (pixel (u, v) covers board x in [u, u + 1) * texel - margin)."""
    if px_per_square < 8:
        raise ValueError(f"px_per_square must be >= 8, got {px_per_square}")
    w, h = spec.squares_x * px_per_square, spec.squares_y * px_per_square
    img = charuco_board(spec).generateImage((w, h), marginSize=0, borderBits=1)
    if margin_px > 0:
        img = np.pad(img, margin_px, mode="constant", constant_values=255)
    return img
