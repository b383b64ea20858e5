"""The ``twingrasp`` command table: every entry resolves, and asking for help loads nothing heavy."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from services.app import cli

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("numpy", "scipy")

# Commands whose flags cannot be declared without numpy today, and why.
LOADS_NUMPY = {
    "perception": "services/perception/service.py (where its flags live) imports the pipeline at load",
    "planner": "services/planner/__init__.py imports the fit and the candidates",
    "plan": "services/planner/__init__.py imports the fit and the candidates (its function plan() shares its "
    "name with the module services.planner.plan, so the package cannot load it lazily)",
    "simulate": "its scenario choices are the simulated scenes, which are built with numpy (agents/scene.py)",
}

_PROBE = """
import json, sys
from services.app.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
print(json.dumps(sorted(m for m in HEAVY if m in sys.modules)))
"""


def test_the_table_names_a_flags_function_and_a_run_function_of_each_module() -> None:
    for name, command in cli.COMMANDS.items():
        assert callable(command.adder()), name
        assert callable(command.runner()), name


def test_only_the_chosen_command_declares_its_flags() -> None:
    parser = cli.build_parser("info")
    args = parser.parse_args(["info", "f.mcap", "--json"])
    assert (args.command, args.json) == ("info", True)
    chosen, rest = cli.build_parser().parse_known_args(["-v", "replay", "demo", "--rate", "2"])
    assert (chosen.command, chosen.verbose, rest) == ("replay", 1, ["demo", "--rate", "2"])  # "demo" is a file here


def _help_case(argv: list[str]) -> object:
    name = argv[0] if len(argv) > 1 else None
    if name in LOADS_NUMPY:
        return pytest.param(argv, id=" ".join(argv), marks=pytest.mark.xfail(strict=True, reason=LOADS_NUMPY[name]))
    return pytest.param(argv, id=" ".join(argv))


@pytest.mark.service
@pytest.mark.parametrize("argv", [_help_case(["--help"]), *(_help_case([c, "--help"]) for c in cli.COMMANDS)])
def test_help_loads_neither_numpy_nor_scipy(argv: list[str]) -> None:
    probe = _PROBE.replace("HEAVY", repr(HEAVY))
    out = subprocess.run(
        [sys.executable, "-c", probe, *argv], cwd=ROOT, capture_output=True, text=True, timeout=60, check=True
    )
    assert "usage: twingrasp" in out.stdout
    assert json.loads(out.stdout.splitlines()[-1]) == []
