"""Every message that crosses the bus or lands in a recording.

Each model is frozen and forbids extra fields; each carries ``schema_version``, ``stamp`` (integer ns since the
Unix epoch), ``seq`` and, where it holds geometry, ``frame_id``. Lengths are metres, angles radians, times
seconds unless a name says otherwise. Floats must be finite, except inside packed point data where a missing
point of an organised cloud is NaN.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from enum import StrEnum
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas.arrays import PackedPoints
from schemas.candidates import POSE_FIELDS, CandidateArrays, PackedCandidates
from schemas.geometry import Capsule, Pose, Vector3, matrices_of
from schemas.ints import I64, U63
from schemas.reach import CandidateReach, PackedReach, reach_report_from_v1, solve_request_from_v2

SCHEMA_VERSION = 1
Upgrades = Mapping[int, Callable[[dict[str, Any]], dict[str, Any]]]  # version -> its parsed JSON made current
WireFormat = Literal["json", "packed"]

Stamp = Annotated[U63, Field(description="time of the data, integer nanoseconds since the Unix epoch")]
Seq = Annotated[U63, Field(description="per-publisher message counter, starting at 0")]


class Message(BaseModel):
    """Base of every bus message."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    SCHEMA: ClassVar[str]
    VERSION: ClassVar[int] = SCHEMA_VERSION
    UPGRADES: ClassVar[Upgrades] = {}  # older versions this build still reads
    WIRE: ClassVar[WireFormat] = "json"  # how publishers send it; readers take both (schemas.codec)

    schema_version: I64 = Field(default=SCHEMA_VERSION, description="version of this message's schema")
    stamp: Stamp = 0
    seq: Seq = 0

    @classmethod
    def __pydantic_init_subclass__(cls, **kwargs: Any) -> None:
        super().__pydantic_init_subclass__(**kwargs)
        cls.SCHEMA = cls.__name__

    @model_validator(mode="after")
    def _version(self) -> Message:
        if self.schema_version != self.VERSION:
            raise ValueError(
                f"{type(self).__name__} schema_version {self.schema_version} is not supported "
                f"(this build speaks version {self.VERSION})"
            )
        return self


# ---------------------------------------------------------------------------------------------------- agents


class CameraIntrinsics(BaseModel):
    """Pinhole intrinsics of the (rectified, left) camera, camera frame z forward, x right, y down."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    width: U63 = Field(gt=0, description="image width [px]")
    height: U63 = Field(gt=0, description="image height [px]")
    fx: float = Field(gt=0, description="focal length along x [px]")
    fy: float = Field(gt=0, description="focal length along y [px]")
    cx: float = Field(description="principal point x [px]")
    cy: float = Field(description="principal point y [px]")


class CameraCloud(Message):
    """An organised xyz+rgb cloud from a vehicle's stereo camera, row-major, missing points NaN.

    Travels packed on the bus (the JSON header, then the records' 4.9 MB raw at 640x480: schemas.packed)."""

    WIRE: ClassVar[WireFormat] = "packed"

    vehicle: str = Field(description="name of the vehicle that carries the camera")
    frame_id: str = Field(description="frame of the points, the camera's optical frame, e.g. 'alpha/camera'")
    intrinsics: CameraIntrinsics = Field(description="camera model of the organised cloud")
    T_world_camera: Pose = Field(description="pose of the camera optical frame in 'world' (NED) [m]")
    points: PackedPoints = Field(
        description="width*height records x,y,z float32 [m, camera frame] and red,green,blue uint8; NaN = no point"
    )
    stereo_baseline: float | None = Field(
        default=None,
        gt=0,
        exclude_if=lambda v: v is None,  # absent when unknown: the JSON of older clouds stays as it was
        description="when the depth comes from a stereo matcher: the distance between the optical centres of its "
        "rectified pair [m] (the depth of one pixel of disparity is z^2 / (fx * baseline)); None: another sensor, "
        "or not known",
    )

    @model_validator(mode="after")
    def _organised(self) -> CameraCloud:
        n = self.intrinsics.width * self.intrinsics.height
        if self.points.count != n:
            raise ValueError(
                f"organised cloud of {self.intrinsics.width}x{self.intrinsics.height} needs {n} points, "
                f"got {self.points.count}"
            )
        return self


class Health(StrEnum):
    OK = "ok"
    DEGRADED = "degraded"
    FAULT = "fault"


class TaskPhase(StrEnum):
    """What a vehicle is doing with the current plan."""

    IDLE = "idle"
    APPROACHING = "approaching"
    GRASPING = "grasping"
    GRASPED = "grasped"
    FAILED = "failed"
    ABORTED = "aborted"
    REFUSED = "refused"  # the vehicle refused the plan (AgentState.detail says why); its arms did not move


class ArmState(BaseModel):
    """One arm's configuration."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    arm: str = Field(description="arm name, unique within the vehicle, e.g. 'bravo'")
    joint_names: tuple[str, ...] = Field(description="revolute joints base to tip")
    joints: tuple[float, ...] = Field(description="joint angles in the arm's reported convention [rad]")
    T_vehicle_armbase: Pose = Field(description="arm mount: pose of the arm base in the vehicle body frame (FRD)")
    links: tuple[Capsule, ...] = Field(default=(), description="link collision capsules at these joints, world [m]")


class AgentState(Message):
    """A vehicle's state, published at 10 Hz."""

    vehicle: str = Field(description="vehicle name")
    frame_id: Literal["world"] = Field(default="world", description="frame of T_world_vehicle")
    T_world_vehicle: Pose = Field(description="pose of the vehicle body frame (FRD) in 'world' (NED) [m]")
    arms: tuple[ArmState, ...] = Field(description="the vehicle's arms")
    hull: tuple[Capsule, ...] = Field(default=(), description="hull collision capsules at T_world_vehicle, world [m]")
    health: Health = Field(default=Health.OK, description="overall health")
    phase: TaskPhase = Field(default=TaskPhase.IDLE, description="progress on the current plan")
    plan_seq: I64 | None = Field(default=None, description="seq of the GraspAssignment being carried out")
    detail: str = Field(default="", description="human-readable note on health or phase")


# ----------------------------------------------------------------------------------------------- perception


class StageReport(BaseModel):
    """What one pipeline stage did."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    name: str = Field(description="stage name, e.g. 'voxel', 'colour', 'planes'")
    points_in: U63 = Field(ge=0, description="points entering the stage")
    points_out: U63 = Field(ge=0, description="points leaving the stage")
    seconds: float = Field(ge=0, description="wall time spent in the stage [s]")
    note: str = Field(default="", description="what the stage found, with numbers")


class PipeCloud(Message):
    """The segmented pipe points, fused over the vehicles whose clouds were fresh.

    Travels packed on the bus, like the camera clouds (about 0.57 MB for two 640x480 views of the pipe)."""

    WIRE: ClassVar[WireFormat] = "packed"

    frame_id: str = Field(default="world", description="frame of the points")
    sources: tuple[str, ...] = Field(description="vehicles whose clouds were fused")
    source_stamps: tuple[U63, ...] = Field(description="stamps of the fused camera clouds [ns], same order")
    found: bool = Field(description="whether a pipe-like cluster was found")
    reason: str = Field(default="", description="when not found: why, with numbers")
    points: PackedPoints = Field(
        description="pipe points x,y,z float32 [m, frame_id], colours when known, and 'source' (uint8): the "
        "index in sources of the camera that saw each point, when viewpoints are given"
    )
    viewpoints: tuple[Vector3, ...] = Field(
        default=(), description="camera position of each source [m, frame_id], same order as sources"
    )
    baselines: tuple[Annotated[float, Field(ge=0)], ...] = Field(
        default=(),
        exclude_if=lambda v: not v,  # absent when none is known, as before the field existed
        description="stereo baseline of each source's camera [m] (its CameraCloud's stereo_baseline), same order as "
        "sources, 0 where the depth is not a stereo matcher's or not known; empty: none known",
    )
    stages: tuple[StageReport, ...] = Field(description="per-stage counts and timings")
    warnings: tuple[str, ...] = Field(
        default=(), description="input problems that did not stop the run (subsampled, refused clouds), with numbers"
    )

    def ray_origins(self) -> np.ndarray | None:
        """(N, 3) camera position of each point [m, frame_id] (the start of its ray), or None if unknown."""
        if not self.viewpoints or "source" not in self.points.field_names():
            return None
        source = self.points.column("source", dtype=np.int64).reshape(-1)
        if source.size and (source.min() < 0 or source.max() >= len(self.viewpoints)):
            raise ValueError(f"point sources {int(source.min())}..{int(source.max())} name no viewpoint")
        return np.array([v.to_numpy() for v in self.viewpoints])[source]

    def ray_baselines(self) -> np.ndarray | None:
        """(N,) stereo baseline of the camera that saw each point [m], 0 for a sensor that is not a stereo matcher;
        None when no source is known to be one."""
        if not any(b > 0 for b in self.baselines) or "source" not in self.points.field_names():
            return None
        source = self.points.column("source", dtype=np.int64).reshape(-1)
        return np.asarray(self.baselines, dtype=float)[source]

    @model_validator(mode="after")
    def _a_baseline_per_viewpoint(self) -> PipeCloud:
        if self.baselines and len(self.baselines) != len(self.viewpoints):
            raise ValueError(f"{len(self.baselines)} baselines for {len(self.viewpoints)} viewpoints")
        return self

    @model_validator(mode="after")
    def _found_has_points(self) -> PipeCloud:
        if self.found:
            try:
                finite = self.points.has_finite_xyz()
            except KeyError as exc:
                raise ValueError(f"found=true but the points have no x, y, z: {exc}") from exc
            if not finite:
                raise ValueError(f"found=true but none of its {self.points.count} points is finite")
        return self


# ------------------------------------------------------------------------------------------------- planner


class ShapeKind(StrEnum):
    CYLINDER = "cylinder"
    PLANE = "plane"
    SPHERE = "sphere"
    BOX = "box"
    UNKNOWN = "unknown"


class PipeModel(BaseModel):
    """The fitted pipe: a finite straight cylinder."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    shape: ShapeKind = Field(description="what the points look like; planning only happens on 'cylinder'")
    method: Literal["fit", "pca"] = Field(description="'fit': RANSAC + least squares; 'pca': thesis baseline")
    axis_point: Vector3 = Field(description="a point on the axis, the middle of the visible extent [m, frame]")
    axis_direction: Vector3 = Field(description="unit axis direction, from ends[0] to ends[1]")
    radius: float = Field(ge=0, description="outer radius [m]")
    radius_doubt: float = Field(
        default=0.0,
        ge=0,
        description="how far the true radius may be from radius, from what bounded its measurement [m]: for a "
        "radius read off the outline, the outline's edge error at the pipe's range; for one from the depth "
        "profile along the rays, three standard errors of the fit and at least the silhouette's disagreement "
        "with it; 0: not assessed (no camera positions)",
    )
    length: float = Field(ge=0, description="visible extent along the axis [m]")
    ends: tuple[Vector3, Vector3] = Field(description="the two ends of the extent on the axis [m, frame]")
    center_of_mass: Vector3 = Field(description="centre of mass on the axis [m, frame]")
    visible_arc: float = Field(ge=0, description="angle of the circumference covered by points [rad]")
    residual: float = Field(ge=0, description="RMS distance of inliers to the fitted surface [m]")
    inlier_ratio: float = Field(ge=0, le=1, description="share of points within the inlier threshold")
    point_count: U63 = Field(ge=0, description="points the fit used")
    noise_sigma: float = Field(
        default=0.0, ge=0, description="noise sigma measured in the points, at range noise_range when that is > 0 [m]"
    )
    noise_range: float = Field(
        default=0.0,
        ge=0,
        description="range from the camera at which noise_sigma holds (it grows with range squared); 0: the "
        "noise was taken as the same everywhere (no camera positions known) [m]",
    )
    inlier_band: float = Field(default=0.0, ge=0, description="|distance to surface| of an inlier, at noise_range [m]")
    ray_fit: bool = Field(
        default=False, description="whether the fit was made along the camera rays (range residuals)"
    )
    note: str = Field(
        default="",
        description="why the shape is not a cylinder, with numbers; for a cylinder, how its radius was decided when "
        "the depth fit and the silhouette disagreed",
    )


class GraspCandidates(Message):
    """A fitted pipe and its grasp candidates, packed (one record per candidate, see ``PackedCandidates``)."""

    VERSION: ClassVar[int] = 2  # 1 held the candidates as a list of objects

    schema_version: I64 = Field(default=VERSION, description="version of this message's schema")
    frame_id: str = Field(default="world", description="frame of the pipe model and every pose")
    pipe: PipeModel = Field(description="the fitted pipe")
    candidates: PackedCandidates = Field(
        description="grasp candidates, possibly none: id uint32, grasp and pre-grasp poses (x, y, z [m], "
        "qx, qy, qz, qw, frame_id), axial [m], angle [rad], width [m], scores support, fit, com, normal, "
        "total in [0, 1]; float64"
    )
    pipe_stamp: U63 = Field(default=0, ge=0, description="stamp of the PipeCloud planned on [ns]")
    seconds: float = Field(default=0.0, ge=0, description="planning time [s]")
    note: str = Field(
        default="", description="why there are no candidates, or what to watch on the ones given, with numbers"
    )

    def arrays(self) -> CandidateArrays:
        """The candidates as numpy columns (decoded once)."""
        return self.candidates.arrays()


class PlanRequest(Message):
    """Request for the planner's queryable: plan on these pipe points."""

    frame_id: str = Field(default="world", description="frame of the points")
    points: PackedPoints = Field(description="pipe points x,y,z [m, frame_id]")
    method: Literal["fit", "pca"] = Field(default="fit", description="fitting method")


# ------------------------------------------------------------------------------------------------- reach


REACH_QUERY_DTYPE = np.dtype(
    [("id", "<u4")] + [(f"grasp_{f}", "<f8") for f in POSE_FIELDS] + [(f"pregrasp_{f}", "<f8") for f in POSE_FIELDS]
)


class ReachQuery(Message):
    """The ``<vehicle>/reach`` request: each candidate's id with its grasp and pre-grasp poses, packed.

    It is what a vehicle needs of GraspCandidates: the ids and poses, without the pipe model and the scores.
    """

    frame_id: str = Field(default="world", description="frame of every pose")
    candidates_seq: Seq = Field(description="seq of the GraspCandidates asked about")
    candidates_stamp: Stamp = Field(description="stamp of the GraspCandidates asked about [ns]")
    poses: PackedPoints = Field(
        description="one record per candidate: id (uint32, candidate id (PackedCandidates id)), grasp_x/y/z [m] and "
        "grasp_qx/qy/qz/qw (T_frame_grasp), pregrasp_x/.../qw (T_frame_pregrasp), float64"
    )

    @model_validator(mode="after")
    def _check_poses(self) -> ReachQuery:
        rec = self.poses.to_records()
        missing = [n for n in REACH_QUERY_DTYPE.names or () if n not in (rec.dtype.names or ())]
        if missing:
            raise ValueError(f"poses lack the fields {missing}")
        values = np.column_stack([rec[n].astype(np.float64) for n in REACH_QUERY_DTYPE.names[1:]])  # type: ignore[index]
        bad = ~np.isfinite(values).all(axis=1)
        if bad.any():
            raise ValueError(f"poses of candidates {rec['id'][bad][:5].tolist()} are not finite")
        for part in ("grasp", "pregrasp"):
            q = np.column_stack([rec[f"{part}_{f}"] for f in ("qx", "qy", "qz", "qw")])
            norm = np.linalg.norm(q, axis=1)
            off = np.abs(norm - 1.0) > 1e-3
            if off.any():
                i = int(np.flatnonzero(off)[0])
                raise ValueError(
                    f"{part} quaternion of candidate {int(rec['id'][i])} must have unit norm, got norm {norm[i]:.6f}"
                )
        if np.unique(rec["id"]).size != rec.size:
            raise ValueError("candidate ids repeat")
        return self

    @classmethod
    def of(cls, candidates: GraspCandidates, *, stamp: int = 0) -> ReachQuery:
        """The query for a candidate set."""
        full = candidates.arrays().records()  # the candidates' records hold every field of the query's
        rec = np.zeros(full.shape[0], dtype=REACH_QUERY_DTYPE)
        for name in REACH_QUERY_DTYPE.names or ():
            rec[name] = full[name]
        return cls(
            stamp=stamp,
            seq=candidates.seq,
            frame_id=candidates.frame_id,
            candidates_seq=candidates.seq,
            candidates_stamp=candidates.stamp,
            poses=PackedPoints.of_records(rec),
        )

    @property
    def count(self) -> int:
        return self.poses.count

    def ids(self) -> np.ndarray:
        """(N,) int64 candidate ids."""
        return self.poses.to_records()["id"].astype(np.int64)

    def matrices(self, part: Literal["grasp", "pregrasp"]) -> np.ndarray:
        """(N, 4, 4) T_frame_grasp or T_frame_pregrasp of every candidate."""
        rec = self.poses.to_records()
        return matrices_of(np.column_stack([rec[f"{part}_{f}"] for f in POSE_FIELDS]))


LINK_DTYPE = np.dtype(
    [("candidate_id", "<u4"), ("phase", "u1"), ("link", "u1")]
    + [(f, "<f8") for f in ("ax", "ay", "az", "bx", "by", "bz", "radius")]
)
GRASP, PREGRASP = 0, 1  # LINK_DTYPE phase


def pack_links(candidate_id: np.ndarray, phase: np.ndarray, link: np.ndarray, a: np.ndarray, b: np.ndarray,
               radius: np.ndarray) -> PackedPoints:  # fmt: skip
    """Link capsule records (see ``ArmReach.links``) from columns: ids, phases, link indices (R,), ends (R, 3)."""
    rec = np.zeros(len(candidate_id), dtype=LINK_DTYPE)
    rec["candidate_id"], rec["phase"], rec["link"], rec["radius"] = candidate_id, phase, link, radius
    for k, f in enumerate("xyz"):
        rec[f"a{f}"], rec[f"b{f}"] = a[:, k], b[:, k]
    return PackedPoints.of_records(rec)


class ArmReach(BaseModel):
    """One arm's answers for a candidate set."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    arm: str = Field(description="arm name, unique within the vehicle")
    shoulder: Vector3 = Field(description="shoulder joint centre, world [m]")
    reach: float = Field(ge=0, description="largest shoulder-to-tool-point distance [m]")
    answers: PackedReach = Field(
        description="one record per candidate asked about: candidate_id uint32, reachable uint8 (grasp and "
        "pre-grasp both solved within joint limits), manipulability (Yoshikawa measure at the grasp) and "
        "position_error (IK residual at the grasp [m]) float64, grasp_q0..q{J-1} and pregrasp_q0..q{J-1} "
        "(joint solutions [rad], zero where not reachable) float64"
    )
    reasons: tuple[str, ...] = Field(
        default=(), description="why each answer is not reachable, with numbers, in the answers' order ('' where "
        "reachable); empty when no answer has a reason"
    )
    link_names: tuple[str, ...] = Field(default=(), description="names of the arm's link capsules, by index")
    links: PackedPoints | None = Field(
        default=None,
        description="the arm's link capsules at every reachable answer, world frame, one record per capsule: "
        "candidate_id uint32, phase uint8 (0 at the grasp, 1 at the pre-grasp), link uint8 (index into "
        "link_names), ax/ay/az and bx/by/bz (ends of the core segment) [m] and radius [m] float64",
    )

    @classmethod
    def of(cls, *, results: Sequence[CandidateReach], joints: int | None = None, **fields: Any) -> ArmReach:
        """An arm's answer from one CandidateReach per candidate (packed here; ``joints`` as ``PackedReach.of``)."""
        reasons = tuple(r.reason for r in results)
        return cls(answers=PackedReach.of(results, joints), reasons=reasons if any(reasons) else (), **fields)

    def answer(self, r: int) -> CandidateReach:
        """The answer of row ``r``, with its reason."""
        return self.answers.arrays().at(r, self.reasons[r] if self.reasons else "")

    @property
    def results(self) -> tuple[CandidateReach, ...]:
        """The answers one by one (for tools and checks; the assignment reads ``answers.arrays()``)."""
        return tuple(self.answer(r) for r in range(self.answers.count))

    @model_validator(mode="after")
    def _check_reasons(self) -> ArmReach:
        if self.reasons and len(self.reasons) != self.answers.count:
            raise ValueError(
                f"arm {self.arm!r} gives {len(self.reasons)} reasons for {self.answers.count} answers"
            )
        return self

    @model_validator(mode="after")
    def _check_links(self) -> ArmReach:
        if self.links is None:
            return self
        rec = self.links.to_records()
        missing = [n for n in LINK_DTYPE.names or () if n not in (rec.dtype.names or ())]
        if missing:
            raise ValueError(f"links lack the fields {missing}")
        values = np.column_stack([rec[f].astype(np.float64) for f in ("ax", "ay", "az", "bx", "by", "bz", "radius")])
        if not np.isfinite(values).all():
            raise ValueError(f"link capsules of arm {self.arm!r} are not finite")
        if (rec["radius"] < 0).any():
            raise ValueError(f"a link capsule of arm {self.arm!r} has a negative radius")
        if rec.size and (int(rec["link"].max()) >= len(self.link_names) or int(rec["phase"].max()) > PREGRASP):
            raise ValueError(f"link records of arm {self.arm!r} name a link or phase it does not have")
        return self

    def capsules(self, candidate_id: int) -> tuple[tuple[Capsule, ...], tuple[Capsule, ...]]:
        """The named link capsules of one candidate's answer at the grasp and at the pre-grasp."""
        out: tuple[list[Capsule], list[Capsule]] = ([], [])
        if self.links is not None:
            rec = self.links.to_records()
            for r in rec[rec["candidate_id"] == candidate_id]:
                out[int(r["phase"])].append(
                    Capsule(
                        name=self.link_names[int(r["link"])],
                        a=Vector3(x=float(r["ax"]), y=float(r["ay"]), z=float(r["az"])),
                        b=Vector3(x=float(r["bx"]), y=float(r["by"]), z=float(r["bz"])),
                        radius=float(r["radius"]),
                    )
                )
        return tuple(out[0]), tuple(out[1])


class ReachReport(Message):
    """A vehicle's answer on its reach queryable."""

    VERSION: ClassVar[int] = 2  # 1 held each arm's answers as a list of objects
    UPGRADES: ClassVar[Upgrades] = {1: reach_report_from_v1}

    schema_version: I64 = Field(default=VERSION, description="version of this message's schema")
    vehicle: str = Field(description="vehicle name")
    frame_id: Literal["world"] = Field(default="world", description="frame of every geometric field")
    candidates_seq: U63 = Field(ge=0, description="seq of the GraspCandidates answered")
    T_world_vehicle: Pose = Field(description="vehicle pose the answer assumes [m]")
    hull: tuple[Capsule, ...] = Field(description="hull capsules at that pose, world [m]")
    arms: tuple[ArmReach, ...] = Field(description="per-arm answers")
    seconds: float = Field(default=0.0, ge=0, description="time to compute the answer [s]")


# -------------------------------------------------------------------------------------------- assignment


class AssignmentStatus(StrEnum):
    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    WITHDRAWN = "withdrawn"
    ERROR = "error"


class Margin(BaseModel):
    """Slack of one constraint at the chosen plan: value - limit (>= 0 means satisfied)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    constraint: str = Field(description="e.g. 'separation alpha/bravo-beta/bravo' or 'clearance alpha-beta'")
    value: float = Field(description="measured value [m]")
    limit: float = Field(description="required minimum [m]")

    @property
    def slack(self) -> float:
        return self.value - self.limit


class ArmAssignment(BaseModel):
    """The grasp given to one arm."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    vehicle: str = Field(description="vehicle name")
    arm: str = Field(description="arm name")
    candidate_id: U63 = Field(ge=0, description="candidate id (PackedCandidates id)")
    T_world_grasp: Pose = Field(description="grasp pose, world [m]")
    T_world_pregrasp: Pose = Field(description="pre-grasp pose, world [m]")
    grasp_joints: tuple[float, ...] = Field(description="joint solution at the grasp [rad]")
    pregrasp_joints: tuple[float, ...] = Field(description="joint solution at the pre-grasp [rad]")
    axial: float = Field(description="grasp position along the pipe axis from ends[0] [m]")
    load_share: float = Field(ge=0, le=1, description="share of the pipe's weight this arm carries")
    manipulability: float = Field(ge=0, description="Yoshikawa measure at the grasp")
    score: float = Field(ge=0, le=1, description="candidate quality score")


class ObjectiveTerms(BaseModel):
    """The objective at the chosen plan (to be maximised), term by term, already weighted."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    quality: float = Field(description="weighted sum of candidate scores")
    load_sharing: float = Field(description="-weight * imbalance of load shares")
    bending: float = Field(description="-weight * normalised peak bending moment")
    manipulability: float = Field(description="weighted sum of normalised manipulability")
    total: float = Field(description="sum of the terms")


class GraspAssignment(Message):
    """The cooperative plan: one grasp per arm, or why there is none."""

    frame_id: Literal["world"] = Field(default="world", description="frame of every pose")
    status: AssignmentStatus = Field(description="outcome")
    reasons: tuple[str, ...] = Field(default=(), description="when not optimal: why, per constraint, with numbers")
    arms: tuple[ArmAssignment, ...] = Field(default=(), description="one per arm when optimal")
    margins: tuple[Margin, ...] = Field(default=(), description="slack of every constraint at the plan")
    objective: ObjectiveTerms | None = Field(default=None, description="objective terms when optimal")
    candidates_seq: U63 = Field(default=0, ge=0, description="seq of the GraspCandidates solved")
    candidates_stamp: U63 = Field(default=0, ge=0, description="stamp of the GraspCandidates solved [ns]")
    vehicles: tuple[str, ...] = Field(default=(), description="vehicles taken into account")
    missing: tuple[str, ...] = Field(default=(), description="expected vehicles that are not alive")
    solver: str = Field(default="", description="solver used")
    solve_seconds: float = Field(default=0.0, ge=0, description="solver wall time [s]")
    reach_seconds: float = Field(
        default=0.0, ge=0, description="time spent asking the vehicles for reach (0 when given the reports) [s]"
    )
    total_seconds: float = Field(default=0.0, ge=0, description="time from request to answer [s]")


class SolveRequest(Message):
    """Request for the assignment's queryable: solve for these candidates and reach reports."""

    VERSION: ClassVar[int] = 3  # 1 held GraspCandidates version 1, 2 held ReachReport version 1
    UPGRADES: ClassVar[Upgrades] = {2: solve_request_from_v2}

    schema_version: I64 = Field(default=VERSION, description="version of this message's schema")

    candidates: GraspCandidates = Field(description="candidates to assign")
    reports: tuple[ReachReport, ...] | None = Field(
        default=None, description="reach reports to use; None asks the live vehicles"
    )


# ---------------------------------------------------------------------------------------------- services


class ServiceState(StrEnum):
    UP = "up"
    DEGRADED = "degraded"
    STOPPING = "stopping"


class ServiceStatus(Message):
    """A service's health, published at 1 Hz on ``<service>/status``."""

    service: str = Field(description="service name")
    state: ServiceState = Field(description="up, degraded (recent errors or missing inputs) or stopping")
    uptime: float = Field(ge=0, description="time since start [s]")
    counters: dict[str, I64] = Field(default_factory=dict, description="monotonic counters, e.g. 'received'")
    last_error: str = Field(default="", description="most recent error, human readable")
    detail: str = Field(default="", description="current situation, e.g. 'vehicle beta missing'")


class ErrorReport(Message):
    """A clear error about an input a service could not use, published on ``<service>/error``."""

    service: str = Field(description="service that rejected the input")
    key: str = Field(description="key expression the input arrived on")
    kind: str = Field(description="error class, e.g. 'NotJson', 'ValidationFailed', 'NoPipe'")
    detail: str = Field(description="what was wrong, with numbers")


MESSAGE_TYPES: tuple[type[Message], ...] = (
    CameraCloud,
    AgentState,
    PipeCloud,
    GraspCandidates,
    PlanRequest,
    ReachQuery,
    ReachReport,
    GraspAssignment,
    SolveRequest,
    ServiceStatus,
    ErrorReport,
)
