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
from services.planner.config import EXPECT_LENGTH, EXPECT_RADIUS, RADIUS_TOLERANCE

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


class PriorConfig(BaseModel):
    """What the object looks like: the priors that pick it among the clusters (the configured pipe: 75 mm
    outer diameter, 2.5 m long; a campaign's pipes are 50-85 mm across and 1-4 m long)."""

    model_config = _STRICT

    radius: tuple[float, float] = Field(default=EXPECT_RADIUS, description="expected radius, min and max [m]")
    length: tuple[float, float] = Field(
        default=EXPECT_LENGTH, description="expected visible length along the axis, min and max [m]"
    )
    colour_weight: float = Field(
        default=0.5,
        ge=0,
        lt=1,
        description="how much colour scales a cluster's score: by 1 - w when under 20% of its points lie in "
        "the colour window, 1 + w over 80% (linear between): colour raises or lowers, never picks alone",
    )

    @model_validator(mode="after")
    def _ordered(self) -> PriorConfig:
        for name, (lo, hi) in (("radius", self.radius), ("length", self.length)):
            if not 0 < lo <= hi:
                raise ValueError(f"prior.{name} must be 0 < min <= max, got {lo}:{hi}")
        return self


class VoxelConfig(BaseModel):
    """Voxel grid (thesis 3.3.1): plane removal and clustering run on voxel centroids."""

    model_config = _STRICT

    enabled: bool = True
    size: float = Field(
        default=0.02, gt=0, description="largest voxel edge [m]; never more than 0.75 x the smallest expected radius"
    )


class PlanesConfig(BaseModel):
    """Iterative RANSAC removal of support and background planes (table, tank floor, walls, the water surface;
    thesis 3.4.1), whatever their fill: a plane is background when it spans ``span_factor`` x the largest
    expected diameter both ways (no side of the object can)."""

    model_config = _STRICT

    apply: Literal["always", "never"] = Field(default="always", description="remove background planes or not")
    max_planes: int = Field(default=6, ge=0)
    distance: float = Field(default=0.02, gt=0, description="RANSAC inlier distance to the plane [m]")
    min_inliers: int = Field(default=100, ge=3, description="smaller planes are kept [voxels]")
    big_share: float = Field(
        default=0.08,
        ge=0,
        le=1,
        description="planes holding this share of all voxels are taken away before the pipe is looked for; "
        "after them, the pipe is looked for before each smaller plane goes",
    )
    min_share: float = Field(
        default=0.05, ge=0, le=1, description="smaller planes are kept [share of the voxels still in play]"
    )
    span_factor: float = Field(default=3.0, gt=1, description="background: spans this x the largest diameter")
    min_coverage: float = Field(
        default=0.3,
        ge=0,
        le=1,
        description="background: its inliers touch this share of a coarse 10 x 10 grid over their extent (a "
        "table with things on it covers most; a plane that only cuts through other surfaces does not)",
    )
    min_flat_share: float = Field(
        default=0.5,
        ge=0,
        le=1,
        description="background: this share of its points sit in a locally flat neighbourhood along it",
    )
    band_sigmas: float = Field(
        default=3.0,
        gt=0,
        description="points within this many sigmas of the plane's own measured thickness (range-dependent "
        "when the sensor position is known) are removed with it",
    )
    max_band: float = Field(default=0.15, gt=0, description="the removal band never grows beyond this [m]")
    iterations: int = Field(default=120, ge=1, description="RANSAC hypotheses per plane")
    sample: int = Field(default=2500, ge=10, description="points scored per hypothesis")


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
    """Which cluster is the object: cylinder evidence scored against the priors; pieces on its axis merged."""

    model_config = _STRICT

    select: Literal["pipe", "all"] = Field(
        default="pipe",
        description="'all' keeps every cluster (the thesis' plane-only baseline, no shape choice)",
    )
    max_clusters: int = Field(default=12, ge=1, description="the largest clusters scored [clusters]")
    score_points: int = Field(default=1200, ge=60, description="points of a cluster its cylinder is fitted on")
    min_inlier_ratio: float = Field(default=0.6, gt=0, le=1, description="cylinder inliers among its points")
    min_arc_deg: float = Field(default=40.0, ge=0, le=360, description="circumference a cluster must show [deg]")
    radius_tolerance: float = Field(
        default=RADIUS_TOLERANCE, ge=0, description="a fitted radius may miss the prior's range by this share of it"
    )
    max_hidden_share: float = Field(
        default=0.1,
        ge=0,
        le=1,
        description="a cluster whose arc exceeds what its cameras can see is noise when more than this share of its "
        "points lies beyond every camera's silhouette by more than the angle its noise turns a point round it",
    )
    merge_gap: float = Field(
        default=1.0,
        ge=0,
        description="largest gap along the axis to a piece only partly on the cylinder [m]; a piece that lies on it "
        "(merge_share of its points in the band) joins across any gap the length prior allows",
    )
    redetect_seconds: float = Field(
        default=10.0,
        ge=0,
        description="a stream of frames tracks the last pipe found (its band, refitted) and runs the full "
        "detection again once the clouds' stamps are this much newer than the detection's [s], when a vehicle "
        "that was not in it joins, or when tracking fails; 0: detect every frame",
    )
    track_share: float = Field(
        default=0.6, gt=0, le=1, description="tracking holds while the band keeps this share of the last count"
    )
    merge_share: float = Field(
        default=0.6, gt=0, le=1, description="a piece joins when this share of its points lies on the cylinder"
    )


class PerceptionConfig(BaseModel):
    """The whole pipeline."""

    model_config = _STRICT

    guard: GuardConfig = GuardConfig()
    range: RangeConfig = RangeConfig()
    prior: PriorConfig = PriorConfig()
    colour: ColourConfig = ColourConfig()
    voxel: VoxelConfig = VoxelConfig()
    planes: PlanesConfig = PlanesConfig()
    outliers: OutlierConfig = OutlierConfig()
    cluster: ClusterConfig = ClusterConfig()
    shape: ShapeConfig = ShapeConfig()
    seed: int = Field(default=0, ge=0, description="seed of RANSAC sampling")
    stereo_edges: bool = Field(
        default=True,
        description="a stereo camera's pipe edges are placed by its colours: pixels beside the pipe that look like "
        "its surroundings are dropped, pipe-coloured ones next to it that carry another surface's depth are moved "
        "along their rays onto the pipe (services.perception.edges); only with colours, only for clouds with a "
        "stereo baseline",
    )

    @model_validator(mode="after")
    def _consistent(self) -> PerceptionConfig:
        if self.range.min_range >= self.range.max_range:
            raise ValueError(f"range.min_range {self.range.min_range} >= max_range {self.range.max_range}")
        return self

    def voxel_size(self) -> float:
        """The voxel edge used [m]: the configured one, at most 0.75 x the smallest expected radius."""
        return float(min(self.voxel.size, 0.75 * self.prior.radius[0]))

    def with_priors(
        self, radius: tuple[float, float] | None = None, length: tuple[float, float] | None = None,
        colour: bool | None = None, max_range: float | None = None, sensor_frame: bool | None = None,
    ) -> PerceptionConfig:  # fmt: skip
        """A copy with the object priors, the colour stage and the range window changed where given."""
        prior = self.prior.model_copy(
            update={k: v for k, v in (("radius", radius), ("length", length)) if v is not None}
        )
        update: dict[str, BaseModel] = {"prior": PriorConfig.model_validate(prior.model_dump())}
        if colour is False:
            update["colour"] = self.colour.model_copy(update={"mode": "none"})
        rng: dict[str, object] = {}
        if max_range is not None:
            rng["max_range"] = max_range
        if sensor_frame is False:
            rng["enabled"] = False
        if rng:
            update["range"] = self.range.model_copy(update=rng)
        return PerceptionConfig.model_validate({**self.model_dump(), **{k: v.model_dump() for k, v in update.items()}})


# The thesis' plane-only pipeline, kept to measure against: no colour stage, planes always removed, the rest kept.
PLANE_ONLY = PerceptionConfig.model_validate(
    {
        "colour": {"mode": "none"},
        "planes": {"apply": "always", "max_band": 0.03},
        "outliers": {"enabled": False},
        "cluster": {"min_points": 1},
        "shape": {"select": "all"},
    }
)


def load_config(path: str | Path) -> PerceptionConfig:
    """Read a PerceptionConfig from a TOML or JSON file (see services/configfile.py)."""
    return read_config(path, PerceptionConfig, "perception", PerceptionConfigError)
