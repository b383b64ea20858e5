"""Vehicle configuration: where each vehicle hovers, where its arms are mounted, joint offsets and limits.

A TOML file holds one or more ``[[vehicle]]`` tables, each with one or more ``[[vehicle.arm]]`` tables::

    [[vehicle]]
    name = "alpha"
    station = { xyz = [0.95, -0.85, 1.85], rpy = [0.0, 0.0, 0.0] }   # T_world_vehicle, NED world, FRD body
    [[vehicle.arm]]
    name = "bravo"
    mount = { xyz = [0.74, 0.0, 0.52], rpy = [0.0, 0.0, 0.0] }       # T_vehicle_armbase, FRD body

Poses are xyz [m] and URDF-style rpy [rad] (R = Rz(yaw)·Ry(pitch)·Rx(roll)). Joint limits are in the URDF
convention; ``zero_offsets`` turn URDF joints into the arm's reported ones (see kinematics.py). A limit of
``inf`` (TOML ``inf``) marks a continuous joint.

Default mount (documented choice): the Stonefish Girona 500 model bolts its arm at x = +0.74 m, y = 0 (bow);
we put the Bravo base there, 6 mm below the bottom hull's lowest line (z = 0.361 + 0.153 = 0.514 m), with the
arm base z along body +z (down), so the arm works below and ahead of the vehicle.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from agents.kinematics import JOINT_NAMES, Bravo7Kinematics, bravo7_chain, rpy_matrix, rpy_of_matrix, to_reported
from schemas.geometry import Pose
from schemas.messages import ArmState
from services.configfile import describe_validation, read_text_bounded
from services.errors import TwingraspError


class VehicleModelError(TwingraspError):
    """Root of the vehicle-model errors (configuration, kinematics requests, reach queries)."""


class VehicleConfigError(VehicleModelError):
    """A vehicle configuration file or table is missing, unreadable or invalid."""


_FROZEN = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
Vec3 = Annotated[tuple[float, float, float], Field(description="x, y, z")]
Joints6 = tuple[float, float, float, float, float, float]


class PoseRPY(BaseModel):
    """A pose as xyz [m] and URDF rpy [rad]."""

    model_config = _FROZEN

    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)

    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous transform."""
        T = np.eye(4)
        T[:3, :3] = rpy_matrix(*self.rpy)
        T[:3, 3] = self.xyz
        return T

    def pose(self) -> Pose:
        return Pose.of_matrix(self.matrix())

    @classmethod
    def of_matrix(cls, T: np.ndarray) -> PoseRPY:
        """The pose of a (4, 4) homogeneous transform (rpy: the ZYX Euler angles of its rotation)."""
        T = np.asarray(T, dtype=float)
        return cls(xyz=tuple(float(x) for x in T[:3, 3]), rpy=rpy_of_matrix(T[:3, :3]))  # type: ignore[arg-type]


def _urdf_limits() -> tuple[Joints6, Joints6]:
    chain = bravo7_chain()
    lo = tuple(j.lower for j in chain)
    hi = tuple(j.upper for j in chain)
    return lo, hi  # type: ignore[return-value]


class ArmConfig(BaseModel):
    """One Bravo 7 on a vehicle."""

    model_config = ConfigDict(frozen=True, extra="forbid")  # inf allowed: continuous joints

    name: str = Field(default="bravo", min_length=1, description="arm name, unique within the vehicle")
    mount: PoseRPY = Field(
        default=PoseRPY(xyz=(0.74, 0.0, 0.52)), description="T_vehicle_armbase, body frame (FRD) [m, rad]"
    )
    zero_offsets: Joints6 = Field(default=(0.0,) * 6, description="reported = wrap(urdf + offset) [rad]")
    lower: Joints6 = Field(default_factory=lambda: _urdf_limits()[0], description="URDF lower limits [rad]")
    upper: Joints6 = Field(default_factory=lambda: _urdf_limits()[1], description="URDF upper limits [rad]")
    home: Joints6 = Field(
        default=(np.pi, 0.4, 0.2, np.pi, 2.8, np.pi),
        description="stowed configuration, URDF convention [rad]; default: folded below the mount, 5 cm off the hull",
    )
    link_radius: float = Field(default=0.05, gt=0, description="collision capsule radius of the links [m]")

    @model_validator(mode="after")
    def _limits(self) -> ArmConfig:
        lo, hi = np.array(self.lower), np.array(self.upper)
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
            raise ValueError(f"arm {self.name!r}: need lower <= upper per joint, got {self.lower} / {self.upper}")
        if np.any(np.isinf(self.zero_offsets)) or np.any(np.isnan(self.zero_offsets)):
            raise ValueError(f"arm {self.name!r}: zero offsets must be finite, got {self.zero_offsets}")
        return self

    def kinematics(self) -> Bravo7Kinematics:
        return Bravo7Kinematics(np.array(self.lower), np.array(self.upper))

    @property
    def joint_names(self) -> tuple[str, ...]:
        return JOINT_NAMES

    def state(self, q_urdf: np.ndarray | None = None) -> ArmState:
        """The ArmState message part for joints (6,) in the URDF convention (default: home), reported joints."""
        q = np.array(self.home if q_urdf is None else q_urdf, dtype=float)
        return ArmState(
            arm=self.name,
            joint_names=JOINT_NAMES,
            joints=tuple(to_reported(q, self.zero_offsets).tolist()),
            T_vehicle_armbase=self.mount.pose(),
        )


class HullConfig(BaseModel):
    """Girona 500 hull geometry (Stonefish ``girona500auv_full.scn``): three parallel hulls along body x."""

    model_config = _FROZEN

    length: float = Field(default=1.507, gt=0, description="overall hull length, caps included [m]")
    diameter: float = Field(default=0.306, gt=0, description="hull diameter [m]")
    centres: tuple[Vec3, ...] = Field(
        default=((-0.049, 0.0, 0.361), (-0.049, -0.35, -0.339), (-0.049, 0.35, -0.339)),
        description="hull centres in the body frame (FRD) [m]: bottom, upper port, upper starboard",
    )
    names: tuple[str, ...] = ("hull_bottom", "hull_port", "hull_starboard")

    @model_validator(mode="after")
    def _names(self) -> HullConfig:
        if len(self.names) != len(self.centres):
            raise ValueError(f"{len(self.centres)} hull centres but {len(self.names)} names")
        if self.length < self.diameter:
            raise ValueError(f"hull length {self.length} m is shorter than its diameter {self.diameter} m")
        return self


class VehicleConfig(BaseModel):
    """One vehicle: name, hover station, hull and arms."""

    model_config = _FROZEN

    name: str = Field(min_length=1, description="vehicle name, a single key chunk")
    station: PoseRPY = Field(description="T_world_vehicle, the hover station: body FRD in world NED [m, rad]")
    hull: HullConfig = Field(default_factory=HullConfig, description="hull collision geometry")
    arms: tuple[ArmConfig, ...] = Field(default=(ArmConfig(),), min_length=1, description="the arms")

    @field_validator("name")
    @classmethod
    def _chunk(cls, v: str) -> str:
        if "/" in v or any(c in v for c in "*$?# "):
            raise ValueError(f"vehicle name {v!r} must be a single key chunk")
        return v

    @model_validator(mode="after")
    def _unique_arms(self) -> VehicleConfig:
        names = [a.name for a in self.arms]
        if len(set(names)) != len(names):
            raise ValueError(f"vehicle {self.name!r}: arm names must be unique, got {names}")
        return self

    @property
    def T_world_vehicle(self) -> np.ndarray:
        """(4, 4) the hover station."""
        return self.station.matrix()

    def with_pose(self, T_world_vehicle: np.ndarray) -> VehicleConfig:
        """A copy hovering at another pose (4, 4), e.g. the measured one."""
        return self.model_copy(update={"station": PoseRPY.of_matrix(T_world_vehicle)})


def load_vehicles(path: str | Path) -> tuple[VehicleConfig, ...]:
    """Every ``[[vehicle]]`` table of a TOML file."""
    path = Path(path)
    try:
        data = tomllib.loads(read_text_bounded(path, "vehicle file", VehicleConfigError))
    except tomllib.TOMLDecodeError as exc:
        raise VehicleConfigError(f"vehicle file {path} is not valid TOML: {exc}") from exc
    tables = data.get("vehicle")
    if not isinstance(tables, list) or not tables:
        raise VehicleConfigError(f"vehicle file {path} has no [[vehicle]] tables")
    out = []
    for i, t in enumerate(tables):
        t = dict(t)
        if "arm" in t:
            t["arms"] = tuple(t.pop("arm"))
        try:
            out.append(VehicleConfig.model_validate(t))
        except ValidationError as exc:
            raise VehicleConfigError(f"{path}: vehicle #{i}: {describe_validation(exc)}") from None
    names = [v.name for v in out]
    if len(set(names)) != len(names):
        raise VehicleConfigError(f"{path}: vehicle names must be unique, got {names}")
    return tuple(out)


DEFAULT_VEHICLES_FILE = Path(__file__).with_name("default_vehicles.toml")


def default_vehicles() -> tuple[VehicleConfig, ...]:
    """The default two-vehicle scene (``agents/default_vehicles.toml``)."""
    return load_vehicles(DEFAULT_VEHICLES_FILE)


def vehicle_by_name(vehicles: tuple[VehicleConfig, ...], name: str) -> VehicleConfig:
    for v in vehicles:
        if v.name == name:
            return v
    raise VehicleConfigError(f"no vehicle {name!r}; configured: {[v.name for v in vehicles]}")
