"""One error root: every exception class defined in schemas, services and agents derives from TwingraspError."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

import agents
import schemas
import services
from schemas.errors import TwingraspError


def _modules() -> list[str]:
    names = []
    for package in (schemas, services, agents):
        names.append(package.__name__)
        for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            if info.name.rsplit(".", 1)[-1] != "__main__":  # running it is what importing it does
                names.append(info.name)
    return names


def _exceptions(module: str) -> list[type[BaseException]]:
    mod = importlib.import_module(module)
    return [
        cls
        for _, cls in inspect.getmembers(mod, inspect.isclass)
        if issubclass(cls, BaseException) and cls.__module__ == module
    ]


def test_the_walk_finds_the_errors_of_every_package() -> None:
    found = {cls.__name__ for m in _modules() for cls in _exceptions(m)}
    assert {"DecodeError", "BusError", "PlannerError", "PerceptionError", "AssignmentError", "Ros2Error"} <= found
    assert {"MissionError", "VehicleModelError", "RecordingError", "RecorderError", "SecureInitError"} <= found


@pytest.mark.parametrize("module", _modules())
def test_every_exception_derives_from_the_root(module: str) -> None:
    strays = [cls.__qualname__ for cls in _exceptions(module) if not issubclass(cls, TwingraspError)]
    assert strays == [], f"{module}: {strays} do not derive from TwingraspError"


def test_the_root_is_one_class_under_both_names() -> None:
    from services import errors

    assert errors.TwingraspError is TwingraspError


def test_each_error_name_is_defined_once() -> None:
    seen: dict[str, str] = {}
    for module in _modules():
        for cls in _exceptions(module):
            assert cls.__name__ not in seen, f"{cls.__name__} in both {seen[cls.__name__]} and {module}"
            seen[cls.__name__] = module


def test_callers_except_clauses_still_match() -> None:
    from agents.missions import MissionError
    from schemas.codec import DecodeError
    from services.perception.errors import MalformedCloudError
    from services.planner.errors import PointArrayError

    for cls in (DecodeError, MissionError, MalformedCloudError, PointArrayError):
        assert issubclass(cls, ValueError) and issubclass(cls, TwingraspError)
