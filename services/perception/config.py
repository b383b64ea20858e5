"""Configuration of the perception pipeline: one frozen pydantic model per stage, loadable from TOML or JSON.

Lengths are metres, angles degrees, colours 0-255. Every stage can be turned off. The defaults are tuned on
the simulated tank (``agents.scene``) and measured in ``benchmarks/bench_perception.py``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from services.configfile import read_config
from services.perception.errors import PerceptionConfigError

_STRICT = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
RGBTriple = tuple[int, int, int]


class GuardConfig(BaseModel):
    """Input guards: size limit and plausibility of ranges (camera frame)."""

    model_config = _STRICT

    max_points: int = Field(default=2_000_000, gt=0, description="largest cloud processed as is [points]")
    oversize: Literal["subsample", "reject"] = Field(
        default="subsample", description="what to do with a larger cloud: keep every k-th point, or refuse it"
    )
    max_plausible_range: float = Field(
        default=100.0, gt=0, description="a median range above this means wrong units (e.g. millimetres) [m]"
    )


class RangeConfig(BaseModel):
    """Keep points whose distance from the sensor is within [min_range, max_range]."""

    model_config = _STRICT

    enabled: bool = True
    min_range: float = Field(default=0.2, ge=0, description="[m]")
    max_range: float = Field(default=8.0, gt=0, description="[m]")


class ColourConfig(BaseModel):
    """Colour segmentation of the painted pipe.

    'rgb' is the thesis' box (section 3.4.2: [192, 192, 0]-[255, 255, 64]); 'hsv' keeps a hue window wide
    enough for yellow turned green by the water's red attenuation, with saturation and value floors; 'none'
    skips it. In the simulated tank the yellow paint (hue 51 deg in air) shows hue 78-98 deg at 2.2 m in clear
    water, 100-140 deg in turbid water and 99-117 deg at 4 m (0.5-99.5 percentiles); walls, floor, surface
    and snow stay above 165 deg.
    """

    model_config = _STRICT

    mode: Literal["hsv", "rgb", "none"] = "hsv"
    rgb_min: RGBTriple = (192, 192, 0)
    rgb_max: RGBTriple = (255, 255, 64)
    hue_min: float = Field(default=35.0, ge=0, le=360, description="[deg]")
    hue_max: float = Field(default=150.0, ge=0, le=360, description="[deg]; hue_min > hue_max wraps past 0")
    sat_min: float = Field(default=0.30, ge=0, le=1, description="(max - min) / max")
    val_min: float = Field(default=0.15, ge=0, le=1, description="max / 255")
    min_points: int = Field(default=50, ge=1, description="fewer colour matches than this: no pipe")


class VoxelConfig(BaseModel):
    """Voxel grid (thesis 3.3.1): clustering and shape tests run on voxel centroids."""

    model_config = _STRICT

    enabled: bool = True
    size: float = Field(default=0.02, gt=0, description="voxel edge [m]")


class PlanesConfig(BaseModel):
    """Iterative RANSAC removal of large planes (walls, floor, water surface; thesis 3.4.1)."""

    model_config = _STRICT

    apply: Literal["auto", "always", "never"] = Field(
        default="auto", description="'auto': only on the shape-only path (no colour segmentation)"
    )
    max_planes: int = Field(default=6, ge=0)
    distance: float = Field(default=0.03, gt=0, description="inlier distance to the plane [m]")
    min_inliers: int = Field(default=200, ge=3, description="smaller planes are kept [voxels]")
    min_extent: float = Field(
        default=0.5,
        gt=0,
        description="a plane is background only if its inliers span this in both directions [m]",
    )
    min_fill: float = Field(
        default=0.25, ge=0, le=1, description="a background plane's voxels fill this share of its extents"
    )
    remove_distance: float = Field(
        default=0.10,
        gt=0,
        description="points this close to a background plane are removed (noisy far walls are thick) [m]",
    )
    iterations: int = Field(default=300, ge=1, description="RANSAC hypotheses per plane")
    sample: int = Field(default=4000, ge=10, description="points scored per hypothesis")


class OutlierConfig(BaseModel):
    """Statistical outlier removal on the voxel centroids: mean distance to the k nearest neighbours."""

    model_config = _STRICT

    enabled: bool = True
    neighbours: int = Field(default=8, ge=1)
    std_ratio: float = Field(default=3.0, gt=0, description="drop above mean + std_ratio * std")


class ClusterConfig(BaseModel):
    """Euclidean clustering (connected components of voxels closer than ``tolerance``)."""

    model_config = _STRICT

    tolerance: float = Field(default=0.05, gt=0, description="[m]")
    min_points: int = Field(default=15, ge=1, description="smaller clusters are ignored [voxels]")


class ShapeConfig(BaseModel):
    """Which cluster is the pipe: elongated (PCA), of plausible length and width; collinear pieces merged."""

    model_config = _STRICT

    min_elongation: float = Field(default=4.0, gt=1, description="length / width along the PCA axes")
    min_length: float = Field(default=0.3, gt=0, description="[m]")
    max_length: float = Field(default=6.0, gt=0, description="[m]")
    max_width: float = Field(
        default=0.2, gt=0, description="largest extent across the axis: a ~90 mm pipe plus depth noise [m]"
    )
    min_width: float = Field(
        default=0.03, ge=0, description="smallest extent across the axis (rejects ropes and cables) [m]"
    )
    select: Literal["pipe", "all"] = Field(
        default="pipe",
        description="'all' keeps every cluster (the thesis' plane-only baseline, no shape choice)",
    )
    split_lines: bool = Field(
        default=True, description="try the dominant line of a cluster too wide to be a pipe (pipe on a bar)"
    )
    line_radius: float = Field(default=0.06, gt=0, description="inlier distance of that line [m]")
    trim_mad: float | None = Field(
        default=4.0,
        gt=0,
        description="drop chosen points farther from the axis than median + this many robust sigmas; None: off",
    )
    merge_collinear: bool = True
    merge_distance: float = Field(default=0.08, gt=0, description="a piece's points within this of the axis [m]")
    merge_angle: float = Field(default=15.0, ge=0, le=90, description="an elongated piece's axis within [deg]")
    merge_gap: float = Field(default=1.0, ge=0, description="largest gap along the axis between pieces [m]")


class PerceptionConfig(BaseModel):
    """The whole pipeline."""

    model_config = _STRICT

    guard: GuardConfig = GuardConfig()
    range: RangeConfig = RangeConfig()
    colour: ColourConfig = ColourConfig()
    voxel: VoxelConfig = VoxelConfig()
    planes: PlanesConfig = PlanesConfig()
    outliers: OutlierConfig = OutlierConfig()
    cluster: ClusterConfig = ClusterConfig()
    shape: ShapeConfig = ShapeConfig()
    seed: int = Field(default=0, ge=0, description="seed of RANSAC sampling")

    @model_validator(mode="after")
    def _consistent(self) -> PerceptionConfig:
        if self.range.min_range >= self.range.max_range:
            raise ValueError(f"range.min_range {self.range.min_range} >= max_range {self.range.max_range}")
        if self.shape.min_length >= self.shape.max_length:
            raise ValueError(f"shape.min_length {self.shape.min_length} >= max_length {self.shape.max_length}")
        return self


# The thesis' plane-only pipeline, kept to measure against: no colour stage, planes always removed, the rest kept.
PLANE_ONLY = PerceptionConfig.model_validate(
    {
        "colour": {"mode": "none"},
        "planes": {"apply": "always", "remove_distance": 0.03},
        "outliers": {"enabled": False},
        "cluster": {"min_points": 1},
        "shape": {"select": "all"},
    }
)


def load_config(path: str | Path) -> PerceptionConfig:
    """Read a PerceptionConfig from a TOML or JSON file (see services/configfile.py)."""
    return read_config(path, PerceptionConfig, "perception", PerceptionConfigError)
