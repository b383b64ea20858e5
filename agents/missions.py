"""Mission files: a simulated tank (one of agents.scene.SCENARIOS, with overrides) and what should happen.

Shipped missions live in ``agents/missions/*.toml``; a mission is named by its file's stem or given as a path.
A mission file also holds one table per service (``[perception]``, ``[planner]``, ``[assignment]``): those are
the services' settings, typed and validated by the composition layer (``services.app.missions``), which
reads the whole file. The agents read the rest (:class:`MissionBase`): the tank their cameras see.
"""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from services.configfile import describe_validation, read_text_bounded
from services.errors import TwingraspError

MISSIONS_DIR = Path(__file__).with_name("missions")
SERVICE_SECTIONS = ("perception", "planner", "assignment")  # tables of a mission file read by the services


class MissionError(TwingraspError, ValueError):
    """A mission file that cannot be used."""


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

    def tank_scenario(self):  # -> agents.scene.Scenario
        from agents.scene import SCENARIOS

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
        return path, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(f"mission {path} is not valid TOML: {exc}") from None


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
