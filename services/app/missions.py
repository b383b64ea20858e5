"""A whole mission file: the tank and what should happen (``agents.missions``) and each service's settings.

A mission file may hold a table per service, ``[perception]``, ``[planner]`` and ``[assignment]``, in the
format of that service's config file. :class:`Mission` types them with the services' own config models, so
loading a mission validates them: an unknown or ill-typed key fails the mission before any process starts,
naming the key and the file.

The harnesses hand each service its settings as a config file (``--perception-config``, ``--planner-config``,
``--assignment-config``): the mission's table, overridden key by key by the file given on the harness's own
command line under the same flag, written out whole by the model (:func:`service_config_files`). A service
whose settings are neither in the mission nor on the command line gets no flag and runs on its defaults.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field, ValidationError

from agents.missions import (
    MissionBase,
    MissionError,
    mission_names,
    read_mission_file,
    validate_mission,
)
from services.assignment.config import AssignmentConfig
from services.assignment.config import load_config as load_assignment_config
from services.configfile import describe_validation
from services.perception.config import PerceptionConfig
from services.perception.config import load_config as load_perception_config
from services.planner.config import PlannerConfig
from services.planner.config import load_config as load_planner_config

__all__ = ["Mission", "MissionError", "load_mission", "mission_names", "service_config_files"]

LOADERS: dict[str, tuple[type[BaseModel], Callable[[Path], BaseModel]]] = {  # service -> (model, file reader)
    "perception": (PerceptionConfig, load_perception_config),
    "planner": (PlannerConfig, load_planner_config),
    "assignment": (AssignmentConfig, load_assignment_config),
}


class Mission(MissionBase):
    """A mission with its services' settings (each table of the file, or the service's defaults)."""

    perception: PerceptionConfig = Field(default_factory=PerceptionConfig, description="[perception] table")
    planner: PlannerConfig = Field(default_factory=PlannerConfig, description="[planner] table")
    assignment: AssignmentConfig = Field(default_factory=AssignmentConfig, description="[assignment] table")


def load_mission(name_or_path: str | Path) -> Mission:
    """A shipped mission by name, or a mission file; MissionError naming the file and each bad key."""
    path, data = read_mission_file(name_or_path)
    mission: Mission = validate_mission(path, data, Mission)
    return mission


def _merged(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in top.items():
        out[key] = _merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def service_configs(mission: Mission, files: Mapping[str, Path]) -> dict[str, BaseModel]:
    """Each service's settings that differ from its defaults by the mission or a file: the mission's table, with
    the keys the file sets on top. Errors (MissionError, or the service's own config error) name the file."""
    out: dict[str, BaseModel] = {}
    for name, (model, load) in LOADERS.items():
        if name not in mission.model_fields_set and name not in files:
            continue
        section: BaseModel = getattr(mission, name)
        data = section.model_dump(mode="json", exclude_unset=True)
        if name in files:
            data = _merged(data, load(files[name]).model_dump(mode="json", exclude_unset=True))
        try:
            out[name] = model.model_validate(data)
        except ValidationError as exc:  # each part was valid alone; together they break a cross-field rule
            where = f"mission {mission.name} with {files[name]}" if name in files else f"mission {mission.name}"
            raise MissionError(f"{name} settings of {where} are invalid: {describe_validation(exc)}") from None
    return out


def service_config_files(mission: Mission, files: Mapping[str, Path], outdir: Path) -> dict[str, Path]:
    """:func:`service_configs` written to ``outdir/<service>.json`` (every key, as validated): the files to hand
    each service with ``--<service>-config``."""
    paths = {}
    for name, config in service_configs(mission, files).items():
        path = outdir / f"{name}.json"
        path.write_text(config.model_dump_json(indent=2) + "\n")
        paths[name] = path
    return paths
