"""Mission scenarios: a simulated tank (one of agents.scene.SCENARIOS, with overrides) and what should happen.

Shipped missions live in ``agents/missions/*.toml``; ``load_mission`` takes a name or a path.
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


class MissionError(TwingraspError, ValueError):
    """A mission file that cannot be used."""


class Mission(BaseModel):
    """One TWINBOT-style mission in the simulated tank."""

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
    perception: dict[str, Any] = Field(default_factory=dict, description="perception config overrides")
    planner: dict[str, Any] = Field(default_factory=dict, description="planner config overrides")
    assignment: dict[str, Any] = Field(default_factory=dict, description="assignment config overrides")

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


def load_mission(name_or_path: str | Path) -> Mission:
    path = Path(name_or_path)
    if not path.suffix:
        path = MISSIONS_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise MissionError(f"no mission {name_or_path!r}; shipped: {', '.join(mission_names())}")
    text = read_text_bounded(path, "mission file", MissionError)
    try:
        return Mission.model_validate(tomllib.loads(text))
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(f"mission {path} is not valid TOML: {exc}") from None
    except ValidationError as exc:
        raise MissionError(f"mission {path} is invalid: {describe_validation(exc)}") from None
