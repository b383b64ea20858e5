"""Every file a command reads (service configs, missions, vehicle files) has a size limit, a one-line error, and
never echoes its contents (a config can carry a secret)."""

from __future__ import annotations

import tracemalloc

import pytest

from agents.missions import MissionError
from services.app.missions import load_mission
from services.assignment.config import load_config as load_assignment
from services.configfile import MAX_CONFIG_BYTES
from services.perception.config import load_config as load_perception
from services.planner.config import load_config as load_planner

SECRET = "hunter2-do-not-print"
LOADERS = [load_planner, load_perception, load_assignment]


def _raises_quietly(call, path) -> str:  # type: ignore[no-untyped-def]
    tracemalloc.start()
    try:
        with pytest.raises(Exception) as info:
            call(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 4 * MAX_CONFIG_BYTES, f"{call.__module__} read {peak / 1e6:.0f} MB"
    message = str(info.value)
    assert "\n" not in message and SECRET not in message, message
    return message


@pytest.mark.parametrize("load", LOADERS, ids=lambda f: f.__module__.split(".")[1])
def test_service_configs_refuse_an_endless_file_after_the_limit(load):
    assert "larger than 1048576 bytes" in _raises_quietly(load, "/dev/zero")


@pytest.mark.parametrize("load", LOADERS, ids=lambda f: f.__module__.split(".")[1])
def test_service_config_errors_name_the_key_and_line_never_the_value(tmp_path, load):
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text(f'token = = "{SECRET}"\n')
    assert "line 1" in _raises_quietly(load, bad_toml)
    unknown = tmp_path / "unknown.toml"
    unknown.write_text(f'password = "{SECRET}"\n')
    assert "password" in _raises_quietly(load, unknown)
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe" + SECRET.encode())
    assert "not UTF-8" in _raises_quietly(load, binary)


def test_mission_files_are_bounded_and_quiet(tmp_path):
    big = tmp_path / "big.toml"
    big.write_text("# " + "x" * (MAX_CONFIG_BYTES + 10) + "\n")
    assert "larger than" in _raises_quietly(load_mission, big)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text(f'name = "m"\nsecret_key = "{SECRET}"\n')
    message = _raises_quietly(load_mission, wrong)
    assert "secret_key" in message
    with pytest.raises(MissionError):
        load_mission(tmp_path)  # a directory: one line, no traceback


def test_vehicle_files_are_bounded_and_quiet(tmp_path):
    from agents.vehicle import load_vehicles

    big = tmp_path / "big.toml"  # not /dev/zero: today's reader would read it until memory runs out
    big.write_text("# " + "x" * (MAX_CONFIG_BYTES + 10) + "\n")
    assert "larger than" in _raises_quietly(load_vehicles, big)
    wrong = tmp_path / "v.toml"
    wrong.write_text(f'[[vehicle]]\nname = "a"\nhull_length = "{SECRET}"\n')
    _raises_quietly(load_vehicles, wrong)
