"""Planner settings: one frozen model, loadable from TOML or JSON.

Every length is metres, every angle degrees (named ``*_deg``) in the file and in the model, converted where
used. Defaults follow ``reference/vehicle_facts.md`` (Bravo 7 jaw closes on objects up to about 80-90 mm
across) and the thesis' section 3.5 (30 nearest neighbours for the surface projection).
"""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from services.configfile import read_config
from services.planner.errors import ConfigError

# The configured pipe (75 mm outer diameter, 2.5 m; a campaign's are 50-85 mm and 1-4 m): the priors' defaults,
# here and in perception's PriorConfig, which picks the object the planner then fits.
EXPECT_RADIUS = (0.022, 0.05)  # [m] min, max
EXPECT_LENGTH = (0.3, 6.0)  # [m] min, max visible length
RADIUS_TOLERANCE = 0.15  # share of the prior's range a measured radius may miss it by


class PlannerConfig(BaseModel):
    """Cylinder fit and grasp-candidate settings. Frozen; unknown keys are an error."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    # ----------------------------------------------------------------------------------------- input
    min_points: int = Field(default=50, ge=10, description="fewer valid points than this: 'too few points'")
    seed: int = Field(default=0, description="seed of the RANSAC sampler; equal inputs give equal outputs")

    # ------------------------------------------------------------------------------------ cylinder fit
    pool_size: int = Field(
        default=3000, ge=50, description="random points that every subset below is taken from (a prefix)"
    )
    sample_size: int = Field(default=600, ge=50, description="points of the shape tests and the visible arc")
    ransac_points: int = Field(default=500, ge=20, description="points given normals; RANSAC pairs come from them")
    normal_neighbours: int = Field(default=20, ge=5, description="k of the kNN-PCA normal estimate")
    ransac_hypotheses: int = Field(default=128, ge=8, description="axis hypotheses from point-normal pairs")
    ransac_score_points: int = Field(default=300, ge=50, description="points each hypothesis is scored on")
    inlier_threshold: float | None = Field(
        default=None,
        gt=0,
        description="|distance to surface| of an inlier [m]; None: inlier_sigmas x the noise measured in the data",
    )
    inlier_sigmas: float = Field(default=3.0, gt=0, description="inlier band in sigmas of the measured noise")
    noise_floor: float = Field(
        default=0.001, gt=0, description="the measured noise sigma is never taken below this [m]"
    )
    max_inlier_threshold: float = Field(
        default=0.06, gt=0, description="the inlier band never grows beyond this, however noisy the data [m]"
    )
    ray_fit: bool = Field(
        default=True,
        description="with the rays' origins known (camera positions), fit the range at which each ray meets "
        "the cylinder, weighted by range-dependent noise, instead of the isotropic distance",
    )
    silhouette_tolerance: float | None = Field(
        default=0.15,
        gt=0,
        description="after a ray fit, the radius the points show across their lines of sight (the silhouette, "
        "free of depth noise) is compared with the fitted one; when they differ by more than this share of it "
        "plus 2 mm, the depth profile is not trusted and the axis is fitted again with the silhouette's radius; "
        "None: no check",
    )
    stereo_relief_error: float | None = Field(
        default=0.25,
        gt=0,
        description="for points of a stereo matcher (their baseline known): its error in an object's depth relief "
        "[px of disparity] per pixel of error in the object's outline; the radius from the relief is then less sure "
        "than the silhouette's beyond range = baseline / this (0.48 m on a 0.12 m rig), and there the silhouette's "
        "radius is taken whenever it is whole (centred on the axis). None: only silhouette_tolerance decides",
    )
    stereo_resolvable_relief: float = Field(
        default=1.0,
        ge=0,
        description="the least depth relief a stereo matcher shows [px of disparity]: a strip of a matcher's "
        "points whose cylinder (of the silhouette's radius) would span less disparity from its near side to its "
        "silhouette is judged by its outline, not by its flatness (a matcher's sub-pixel estimate locks towards "
        "whole pixels and its smoothing flattens less than one: 0.5 px for a 37.5 mm pipe at 2 m on a 0.12 m rig)",
    )
    outline_when_flattened: bool = Field(
        default=True,
        description="a stereo matcher's points whose relief a cylinder of the depth fit's radius (at most the "
        "largest expected) would span less than stereo_resolvable_relief are judged by their outline even when the "
        "depth fit calls them a cylinder (its arc is then the matcher's noise). Perception's cluster judge keeps "
        "the depth's cylinder (its band gathers the pipe's points) and only stops reading an arc off it",
    )
    outline_edge_error: float = Field(
        default=1.0,
        ge=0,
        description="how far an object's outline may sit from its true edge, per edge [px]: a radius read off the "
        "outline is in doubt by this many pixels at the object's range (radius_doubt). An image's own edges: "
        "about a pixel",
    )
    stereo_outline_edge_error: float = Field(
        default=2.0,
        ge=0,
        description="the same for a stereo matcher's points (their baseline known) [px]: block matching fattens "
        "an object's edges on one side and thins them on the other by up to about half its window (OpenCV's "
        "StereoSGBM with a 5 px block, on the simulator's pipes at 1 m: +2.8 px at the lower edge, -1.2 px at "
        "the upper)",
    )
    expect_radius: tuple[float, float] = Field(
        default=EXPECT_RADIUS,
        description="radius the object is expected to have, min and max [m] (perception's prior; the configured "
        "pipe): a strip whose depth cannot show its curvature is a cylinder only when its silhouette is this "
        "wide, within radius_tolerance",
    )
    expect_length: tuple[float, float] = Field(
        default=EXPECT_LENGTH, description="visible length the object is expected to have, min and max [m]"
    )
    radius_tolerance: float = Field(
        default=RADIUS_TOLERANCE, ge=0, description="a silhouette radius may miss expect_radius by this share of it"
    )
    normal_threshold_deg: float = Field(
        default=35.0,
        gt=0,
        le=90,
        description="max angle between a point normal and the radial direction [deg]",
    )
    min_radius: float = Field(default=0.01, gt=0, description="smallest pipe radius considered [m]")
    max_radius: float = Field(default=0.5, gt=0, description="largest pipe radius considered [m]")
    refine_iterations: int = Field(default=10, ge=1, description="Gauss-Newton iterations of the refinement")
    refine_points: int = Field(default=2000, ge=100, description="random points whose inliers the refinement uses")
    extent_gap: float = Field(
        default=EXPECT_LENGTH[1],
        gt=0,
        description="axial gap that splits the points into pieces [m]; the longest expected pipe by default, "
        "because two vehicles see the two ends of a long pipe with over a metre of its middle unseen, a post or "
        "bar may hide a stretch of it, and perception joins a piece that lies on the cylinder across any gap "
        "its length prior allows: the planner must not split what perception joined",
    )
    arc_bin_deg: float = Field(default=10.0, gt=0, le=90, description="angular bin of the visible-arc count [deg]")

    # ------------------------------------------------------------------------------ shape decision
    min_inlier_ratio: float = Field(default=0.6, ge=0, le=1, description="cylinder needs this inlier share")
    max_residual: float | None = Field(
        default=None, gt=0, description="cylinder needs an inlier RMS below this [m]; None: no such limit"
    )
    model_penalty: float = Field(
        default=1.0,
        gt=0,
        description="cost of one model parameter in the shape choice, in units of ln(points) (1: BIC); a "
        "model with more parameters (cylinder 5 against plane 3) must lower the noise-normalised cost by that",
    )
    box_plane_share: float = Field(
        default=0.85, ge=0, le=1, description="2-3 near-perpendicular planes covering this share: a box"
    )
    com_fraction: float = Field(
        default=0.5,
        ge=0,
        le=1,
        description="centre of mass along the extent from ends[0] (0.5 = uniform pipe)",
    )
    axis_reference: tuple[float, float, float] = Field(
        default=(1.0, 0.0, 0.0),
        description="axis_direction points along this (then y, then z, when within 6 deg of perpendicular)",
    )

    # ------------------------------------------------------------------------------- candidates
    axial_spacing: float = Field(default=0.05, gt=0, description="spacing of grasp stations along the axis [m]")
    end_margin: float = Field(default=0.10, ge=0, description="no station closer than this to an end [m]")
    angle_step_deg: float = Field(default=15.0, gt=0, le=180, description="approach angle step about the axis")
    reach_window_deg: float = Field(
        default=180.0,
        gt=0,
        le=360,
        description="full width of the reachable window of gripper directions, centred on the reference",
    )
    up: tuple[float, float, float] = Field(
        default=(0.0, 0.0, -1.0),
        description="'up' in the cloud's frame (NED world: -z); reference side when no viewpoint is given",
    )
    jaw_max_opening: float = Field(
        default=0.09, gt=0, description="widest jaw opening [m] (Bravo 7: objects up to about 80-90 mm across)"
    )
    jaw_clearance: float = Field(
        default=0.005,
        ge=0,
        description="opening needed beyond the pipe diameter [m]: a pipe is refused when even its narrowest "
        "diameter within the fit's radius_doubt plus this exceeds jaw_max_opening",
    )
    finger_width: float = Field(default=0.04, gt=0, description="axial width of the jaw's footprint [m]")
    palm_distance: float = Field(
        default=0.05,
        ge=0,
        description="from the tool point back along the approach to the jaw's palm, the first body behind the "
        "fingers [m] (Bravo 7: the tool point is 0.10 m ahead of the jaw base, the wrist's body 0.05 m in radius "
        "about it): a pipe whose axis sits at the tool point clears it by this less the radius",
    )
    finger_reach: float = Field(
        default=0.025,
        ge=0,
        description="how far ahead of the tool point along the approach the closing fingers still take the "
        "pipe's axis [m]. With the palm this bounds where the axis may sit; the tool point is placed short of the "
        "axis so that the axis sits mid-way between palm and finger tips when that is not at the tool point "
        "(wide pipes: the palm is near), so an axis fitted off along the approach by up to half that span is "
        "still grasped and the palm still clear",
    )
    footprint_half_angle_deg: float = Field(
        default=30.0, gt=0, le=90, description="half angle of the footprint around the approach [deg]"
    )
    standoff: float = Field(default=0.15, ge=0, description="pre-grasp distance along -approach [m]")
    surface_neighbours: int = Field(default=30, ge=3, description="k of the thesis' surface projection")
    fit_tolerance: float = Field(default=0.01, gt=0, description="local RMS at which the fit score is 0 [m]")
    min_support: float = Field(default=0.25, ge=0, le=1, description="candidates with less support are dropped")
    weight_support: float = Field(default=0.4, ge=0, description="weight of support in the total score")
    weight_fit: float = Field(default=0.2, ge=0, description="weight of the local fit in the total score")
    weight_com: float = Field(default=0.2, ge=0, description="weight of the centre-of-mass term")
    weight_normal: float = Field(default=0.2, ge=0, description="weight of normal agreement")

    @classmethod
    def load(cls, path: str | Path) -> PlannerConfig:
        """Read a TOML or JSON file; settings may sit under ``[planner]`` (see services/configfile.py)."""
        return read_config(path, cls, "planner", ConfigError)


def load_config(path: str | Path) -> PlannerConfig:
    """:meth:`PlannerConfig.load` as a function (the same name the perception area uses)."""
    return PlannerConfig.load(path)
