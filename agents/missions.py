"""Mission files: a simulated tank (one of agents.scene.SCENARIOS, with overrides) and what should happen.

Shipped missions live in ``agents/missions/*.toml``; a mission is named by its file's stem or given as a path.
A mission file also holds one table per service (``[perception]``, ``[planner]``, ``[assignment]``): those are
the services' settings, typed and validated by the composition layer (``services.app.missions``), which
reads the whole file. The agents read the rest (:class:`MissionBase`): the tank their cameras see.

Besides a named tank preset a mission can describe its whole tank (``scene``: pipe, bars, clutter, water), where
each vehicle hovers (``stations``, absolute, in place of the vehicle file's), which camera model the vehicles
carry (``camera``) and how far each arm's real mount is off its configured one (``mount_errors``: the
simulator's ground truth, unknown to the vehicles). A mission file is TOML, or JSON (``.json``) when a program
writes it.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from services.configfile import describe_validation, read_text_bounded
from services.errors import TwingraspError

_TABLE = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
Vec3 = tuple[float, float, float]
RGB = tuple[int, int, int]

MISSIONS_DIR = Path(__file__).with_name("missions")
SERVICE_SECTIONS = ("perception", "planner", "assignment")  # tables of a mission file read by the services


class MissionError(TwingraspError, ValueError):
    """A mission file that cannot be used."""


class PoseTable(BaseModel):
    """A pose as xyz [m] and URDF rpy [rad] (as agents.vehicle.PoseRPY, which this module cannot import
    without numpy: ``twingrasp demo --help`` lists the missions)."""

    model_config = _TABLE

    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)

    def pose_rpy(self):  # -> agents.vehicle.PoseRPY
        from agents.vehicle import PoseRPY

        return PoseRPY(xyz=self.xyz, rpy=self.rpy)


class PipeTable(BaseModel):
    """The pipe of a described tank (agents.scene.PipeSpec)."""

    model_config = _TABLE

    length: float = Field(default=2.5, gt=0, description="pipe length [m]")
    outer_diameter: float = Field(default=0.075, gt=0, description="outer diameter [m]")
    center: Vec3 = Field(default=(2.0, 0.0, 2.0), description="centre, world NED [m]")
    axis: Vec3 = Field(default=(0.0, 1.0, 0.0), description="axis direction, world NED (need not be unit)")


class BarTable(BaseModel):
    """A bar (or a post) of a described tank (agents.scene.BarSpec)."""

    model_config = _TABLE

    a: Vec3 = Field(description="one end, world NED [m]")
    b: Vec3 = Field(description="the other end, world NED [m]")
    radius: float = Field(default=0.02, gt=0, description="radius [m]")
    ropes: bool = Field(default=True, description="hung from the surface on two ropes")


class WaterTable(BaseModel):
    """Water optics of a described tank (agents.scene.Water; unset fields keep its defaults)."""

    model_config = _TABLE

    attenuation: Vec3 | None = Field(default=None, description="per channel r, g, b [1/m]")
    backscatter_rgb: RGB | None = Field(default=None, description="colour of the water at infinite range")
    backscatter_coeff: float | None = Field(default=None, ge=0, description="haze build-up [1/m]")
    depth_noise_k: float | None = Field(default=None, ge=0, description="depth sigma = k z^2 [1/m]")
    colour_noise: float | None = Field(default=None, ge=0, description="colour noise sigma [levels]")
    min_contrast: float | None = Field(default=None, ge=0, le=1, description="contrast below which points drop")
    snow_density: float | None = Field(default=None, ge=0, description="marine-snow particles per m^3")


class TankTable(BaseModel):
    """A whole simulated tank: what a named preset holds, given explicitly."""

    model_config = _TABLE

    pipe: PipeTable | None = Field(default_factory=PipeTable, description="the pipe (none: an empty tank)")
    bars: tuple[BarTable, ...] = Field(default=(), description="bars and posts")
    clutter: bool = Field(default=False, description="the clutter objects (second pipe, box, float)")
    clutter_offset: Vec3 = Field(default=(0.0, 0.0, 0.0), description="the clutter moved by this [m]")
    water: WaterTable = Field(default_factory=WaterTable, description="water optics")

    def scenario(self, name: str):  # -> agents.scene.Scenario
        from agents.scene import BarSpec, PipeSpec, Scenario, Water

        water = Water(**{k: v for k, v in self.water.model_dump().items() if v is not None})
        pipe = None if self.pipe is None else PipeSpec(**self.pipe.model_dump())
        bars = tuple(BarSpec(**b.model_dump()) for b in self.bars)
        return Scenario(
            name, "a described tank", pipe=pipe, bars=bars, clutter=self.clutter,
            clutter_offset=self.clutter_offset, water=water,
        )  # fmt: skip


class MissionBase(BaseModel):
    """A TWINBOT-style mission in the simulated tank, without the services' settings."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field(description="mission name")
    description: str = Field(default="", description="one line for people")
    tank: str = Field(default="clean", description="simulated tank preset (agents.scene.SCENARIOS)")
    pipe_length: float | None = Field(default=None, gt=0, description="override of the pipe's length [m]")
    vehicles: tuple[str, ...] = Field(default=("alpha", "beta"), description="vehicles of the vehicle file")
    camera_rate: float = Field(default=2.0, gt=0, description="camera frames per second per vehicle")
    resolution: Literal["640x480", "1280x720"] = Field(default="640x480", description="camera preset")
    expect: Literal["grasped", "infeasible"] = Field(default="grasped", description="how the mission should end")
    lose_vehicle: str | None = Field(default=None, description="vehicle stopped after the first plan")
    lost_for: float = Field(default=5.0, ge=0, description="seconds before the lost vehicle is restarted [s]")
    seed: int = Field(default=0, description="simulation seed")

    scene: TankTable | None = Field(default=None, description="the whole tank, in place of the preset `tank`")
    camera: Literal["fast", "stereo"] = Field(default="fast", description="the vehicles' camera model")
    stations: dict[str, PoseTable] = Field(
        default_factory=dict, description="T_world_vehicle per vehicle, in place of the vehicle file's [m, rad]"
    )
    mount_errors: dict[str, PoseTable] = Field(
        default_factory=dict,
        description="per 'vehicle/arm': true mount = configured mount @ this [m, rad]; ground truth only",
    )

    def tank_scenario(self):  # -> agents.scene.Scenario
        from agents.scene import SCENARIOS

        if self.scene is not None:
            return self.scene.scenario(self.name)

        if self.tank not in SCENARIOS:
            raise MissionError(f"mission {self.name}: unknown tank {self.tank!r}; known: {sorted(SCENARIOS)}")
        sc = SCENARIOS[self.tank]
        if self.pipe_length is not None and sc.pipe is not None:
            sc = replace(sc, pipe=replace(sc.pipe, length=self.pipe_length))
        return sc


def mission_names() -> list[str]:
    return sorted(p.stem for p in MISSIONS_DIR.glob("*.toml"))


def mission_path(name_or_path: str | Path) -> Path:
    """The file of a shipped mission's name, or the path given (a name has no suffix)."""
    path = Path(name_or_path)
    if path.suffix:
        return path
    path = MISSIONS_DIR / f"{name_or_path}.toml"
    if not path.exists():
        raise MissionError(f"no mission {name_or_path!r}; shipped: {', '.join(mission_names())}")
    return path


def read_mission_file(name_or_path: str | Path) -> tuple[Path, dict[str, Any]]:
    """The path of a mission and its TOML document (MissionError with one line when it is not one)."""
    path = mission_path(name_or_path)
    text = read_text_bounded(path, "mission file", MissionError)
    try:
        data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
        if not isinstance(data, dict):
            raise MissionError(f"mission {path} is not a table of keys but a JSON {type(data).__name__}")
        return path, data
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(f"mission {path} is not valid TOML: {exc}") from None
    except json.JSONDecodeError as exc:
        raise MissionError(f"mission {path} is not valid JSON: {exc}") from None


def validate_mission(path: Path, data: dict[str, Any], model: type[MissionBase]) -> Any:
    """``data`` (a mission file's document) as ``model``; MissionError naming the file and each bad key."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise MissionError(f"mission {path} is invalid: {describe_validation(exc)}") from None


def load_mission_base(name_or_path: str | Path) -> MissionBase:
    """The mission without the services' tables (what an agent needs); the rest of the file is checked."""
    path, data = read_mission_file(name_or_path)
    rest = {k: v for k, v in data.items() if k not in SERVICE_SECTIONS}
    result: MissionBase = validate_mission(path, rest, MissionBase)
    return result


def load_tank(name_or_path: str | Path):  # -> agents.scene.Scenario
    """The simulated tank of a mission."""
    return load_mission_base(name_or_path).tank_scenario()
