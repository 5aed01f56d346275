"""Configuration of the RealSense camera driver: the ``realsense`` section of a robot config.

Units: pixels, frames per second, microseconds (exposure), milliseconds (frame timeout),
metres (depth range). Every field is optional; the defaults suit a D435 at a wrist.

Example (``configs/robots/<robot>.yaml``)::

    realsense:
      serial: "123456789012"      # omit to take the only attached device
      width: 1280                 # colour stream; depth is aligned to it
      height: 720
      fps: 30
      depth_width: 848            # omit to use the colour size
      depth_height: 480
      color_exposure_us: auto     # or e.g. 10000 (the D4xx RGB sensor works in 100 us steps)
      depth_exposure_us: auto     # or e.g. 8500
      filters:
        spatial: {enabled: true, magnitude: 2, smooth_alpha: 0.5, smooth_delta: 20}
        temporal: {enabled: true, smooth_alpha: 0.4, smooth_delta: 20, persistence: 3}
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from mmpa_bt.errors import ConfigurationError


class RealSenseConfigError(ConfigurationError, ValueError):
    """The ``realsense`` section is missing or invalid; the text names file and field."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class DecimationFilter(_Strict):
    """Sub-samples depth by ``magnitude`` (2..8) before alignment (fewer, smoother readings)."""

    enabled: bool = False
    magnitude: int = Field(default=2, ge=2, le=8)


class SpatialFilter(_Strict):
    """Edge-preserving spatial smoothing (librealsense ``spatial_filter``)."""

    enabled: bool = True
    magnitude: int = Field(default=2, ge=1, le=5)
    smooth_alpha: float = Field(default=0.5, ge=0.25, le=1.0)
    smooth_delta: float = Field(default=20.0, ge=1.0, le=50.0)
    holes_fill: int = Field(default=0, ge=0, le=5)


class TemporalFilter(_Strict):
    """Temporal smoothing over the ``frames_per_capture`` frames of one capture."""

    enabled: bool = False
    smooth_alpha: float = Field(default=0.4, ge=0.0, le=1.0)
    smooth_delta: float = Field(default=20.0, ge=1.0, le=100.0)
    persistence: int = Field(default=3, ge=0, le=8)


class HoleFillingFilter(_Strict):
    """Fills holes from neighbours: mode 0 fill_from_left, 1 farthest_from_around, 2 nearest."""

    enabled: bool = False
    mode: int = Field(default=1, ge=0, le=2)


class DepthFilters(_Strict):
    """Post-processing of the depth stream, applied in the order recommended by Intel:
    decimation, depth->disparity, spatial, temporal, disparity->depth, hole filling;
    then depth is aligned to colour."""

    decimation: DecimationFilter = DecimationFilter()
    spatial: SpatialFilter = SpatialFilter()
    temporal: TemporalFilter = TemporalFilter()
    hole_filling: HoleFillingFilter = HoleFillingFilter()
    disparity_domain: bool = True   # run spatial/temporal on disparity (recommended for stereo)


class RealSenseConfig(_Strict):
    """The ``realsense`` section (see the module docstring)."""

    serial: str | None = Field(default=None, min_length=1)
    width: int = Field(default=1280, gt=0)
    height: int = Field(default=720, gt=0)
    fps: int = Field(default=30, gt=0)
    depth_width: int | None = Field(default=None, gt=0)
    depth_height: int | None = Field(default=None, gt=0)
    #: "auto" or a fixed exposure; the RGB sensor of a D4xx is set in 100 us units.
    color_exposure_us: Literal["auto"] | float = "auto"
    depth_exposure_us: Literal["auto"] | float = "auto"
    #: Infrared projector on/off; None leaves the device's setting.
    emitter_enabled: bool | None = None
    filters: DepthFilters = DepthFilters()
    #: Frames read per capture (>1 lets the temporal filter work); the last one is returned.
    frames_per_capture: int = Field(default=1, ge=1, le=30)
    #: Frames dropped after the pipeline starts (auto exposure settles).
    warmup_frames: int = Field(default=15, ge=0, le=300)
    frame_timeout_ms: int = Field(default=5000, gt=0)
    #: The device's ``camera_info.product_line`` must equal this (D4xx cameras report "D400").
    expected_product_line: str = "D400"
    #: Depth readings outside [depth_min_m, depth_max_m] become 0 (no reading).
    depth_min_m: float = Field(default=0.1, ge=0.0)
    depth_max_m: float = Field(default=4.0, gt=0.0)

    @model_validator(mode="after")
    def _check(self) -> RealSenseConfig:
        for name in ("color_exposure_us", "depth_exposure_us"):
            v = getattr(self, name)
            if v != "auto" and not (isinstance(v, float) and v > 0):
                raise ValueError(f"{name}: expected 'auto' or a positive number of microseconds, got {v!r}")
        if (self.depth_width is None) != (self.depth_height is None):
            raise ValueError("depth_width and depth_height: give both or neither")
        if self.depth_min_m >= self.depth_max_m:
            raise ValueError(f"depth_min_m {self.depth_min_m} must be below depth_max_m {self.depth_max_m}")
        return self

    @property
    def depth_size(self) -> tuple[int, int]:
        """(width, height) of the depth stream before alignment."""
        if self.depth_width is not None and self.depth_height is not None:
            return self.depth_width, self.depth_height
        return self.width, self.height

    @classmethod
    def from_section(cls, section: dict[str, Any] | None, source: Path | str | None = None,
                     name: str = "realsense") -> RealSenseConfig:
        """Validate the raw ``realsense`` dict of a robot config; errors name
        ``<file>: realsense.<field>: <message>`` (one line per error)."""
        from mmpa_bt.robot_config import validate_section

        return validate_section(name, section, cls, RealSenseConfigError, source,
                                f"the RealSense driver needs it; '{name}: {{}}' takes every default")


