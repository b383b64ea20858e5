"""Mission files: the services' tables are typed by the services' config models, and the config flags are
spelled one way on every command (``--config`` the Zenoh file, ``--<service>-config`` a service's settings)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from agents.missions import SERVICE_SECTIONS, MissionError, load_mission_base, mission_names
from services.app import config_flags, missions
from services.app.cli import COMMANDS, build_parser
from services.app.missions import load_mission, service_config_files, service_configs
from services.assignment.config import load_config as load_assignment_config
from services.perception.config import load_config as load_perception_config
from services.planner.config import PlannerConfig
from services.planner.config import load_config as load_planner_config


def _mission(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "m.toml"
    path.write_text('name = "m"\n' + text)
    return path


@pytest.mark.parametrize("name", mission_names())
def test_every_shipped_mission_loads_whole_and_for_the_agents(name: str):
    whole = load_mission(name)
    assert whole.name == name
    assert load_mission_base(name).model_dump() == whole.model_dump(exclude=set(SERVICE_SECTIONS))


def test_the_service_tables_are_the_services_own_models(tmp_path: Path):
    m = load_mission(
        _mission(tmp_path, "[planner]\nmin_points = 80\n[perception.prior]\nradius = [0.02, 0.03]\n[assignment]\n")
    )
    assert isinstance(m.planner, PlannerConfig) and m.planner.min_points == 80
    assert m.perception.prior.radius == (0.02, 0.03)
    assert m.assignment == missions.AssignmentConfig()
    assert set(missions.LOADERS) == set(SERVICE_SECTIONS) == set(config_flags.SERVICE_CONFIGS)


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ("[planner]\nmin_pionts = 80\n", "planner.min_pionts"),
        ("[perception.prior]\nradiuss = [0.02, 0.03]\n", "perception.prior.radiuss"),
        ("[assignment]\nmin_grasp_separation = -1\n", "assignment.min_grasp_separation"),
        ("pipe_lenght = 2.0\n", "pipe_lenght"),
    ],
)
def test_a_bad_key_is_an_error_naming_the_key_and_the_file(tmp_path: Path, table: str, key: str):
    path = _mission(tmp_path, table)
    with pytest.raises(MissionError) as info:
        load_mission(path)
    assert key in str(info.value) and str(path) in str(info.value)


def test_the_agents_leave_the_service_tables_to_the_services_but_check_the_rest(tmp_path: Path):
    assert load_mission_base(_mission(tmp_path, "[planner]\nmin_pionts = 80\n")).name == "m"
    with pytest.raises(MissionError, match="pipe_lenght"):
        load_mission_base(_mission(tmp_path, "pipe_lenght = 2.0\n"))


def test_a_mission_without_tables_hands_the_services_no_config(tmp_path: Path):
    assert service_configs(load_mission("clean"), {}) == {}
    assert service_config_files(load_mission("clean"), {}, tmp_path) == {}


def test_a_file_on_the_command_line_overrides_the_mission_table_key_by_key(tmp_path: Path):
    m = load_mission(_mission(tmp_path, "[planner]\nmin_points = 80\nstandoff = 0.2\n"))
    given = tmp_path / "planner.toml"
    given.write_text("[planner]\nstandoff = 0.3\n")
    configs = service_configs(m, {"planner": given})
    assert configs["planner"] == PlannerConfig(min_points=80, standoff=0.3)
    perception = tmp_path / "perception.toml"
    perception.write_text("[prior]\nlength = [0.5, 4.0]\n")
    assert set(service_configs(m, {"perception": perception})) == {"planner", "perception"}


def test_the_files_handed_to_the_services_read_back_as_the_same_settings(tmp_path: Path):
    m = load_mission(
        _mission(
            tmp_path,
            "[planner]\nmin_points = 80\n[perception.prior]\nradius = [0.02, 0.03]\n"
            "[assignment]\nmin_grasp_separation = 0.8\n",
        )
    )
    files = service_config_files(m, {}, tmp_path)
    assert load_planner_config(files["planner"]) == m.planner
    assert load_perception_config(files["perception"]) == m.perception
    assert load_assignment_config(files["assignment"]) == m.assignment
    assert json.loads(files["planner"].read_text())["min_points"] == 80


def test_a_mission_table_and_a_file_that_clash_together_are_refused_naming_both(tmp_path: Path):
    m = load_mission(_mission(tmp_path, "[perception.range]\nmin_range = 0.5\n"))
    given = tmp_path / "p.toml"
    given.write_text("[range]\nmax_range = 0.4\n")  # each valid alone; min_range >= max_range together
    with pytest.raises(MissionError) as info:
        service_configs(m, {"perception": given})
    assert "mission m" in str(info.value) and str(given) in str(info.value)


# ------------------------------------------------------------------------------------------- flags


def _options(command: str) -> dict[str, argparse.Action]:
    parser = build_parser(command)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {s: a for a in sub.choices[command]._actions for s in a.option_strings}


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_config_flags_mean_one_thing_on_every_command(command: str):
    options = _options(command)
    if "--config" in options:
        assert options["--config"].dest == "zenoh_config", f"{command} --config is not the Zenoh file"
    allowed = {"--config", "--ros-config", *(f"--{s}-config" for s in SERVICE_SECTIONS)}
    assert {o for o in options if o.endswith("-config")} <= allowed


@pytest.mark.parametrize(
    ("command", "flags"),
    [
        ("perception", {"perception"}),
        ("planner", {"planner"}),
        ("assignment", {"assignment"}),
        ("perceive", {"perception"}),
        ("plan", {"planner", "perception"}),
        ("assign", {"assignment"}),
        ("demo", set(SERVICE_SECTIONS)),
        ("replay", set(SERVICE_SECTIONS)),
    ],
)
def test_commands_that_take_service_settings_spell_them_by_service(command: str, flags: set[str]):
    options = _options(command)
    assert {s for s in SERVICE_SECTIONS if f"--{s}-config" in options} == flags


@pytest.mark.parametrize(("command", "files"), [("perceive", ["x"]), ("plan", ["x"]), ("assign", ["x", "y"])])
def test_the_old_spelling_of_a_file_tools_settings_is_refused(
    command: str, files: list[str], capsys: pytest.CaptureFixture[str]
):
    build_parser(command).parse_args([command, *files])  # the files alone parse
    with pytest.raises(SystemExit) as info:
        build_parser(command).parse_args([command, *files, "--config", "c.toml"])
    assert info.value.code == 2
    assert "--config" in capsys.readouterr().err
