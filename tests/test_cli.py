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


@pytest.mark.service
@pytest.mark.parametrize("argv", [["--help"], *([c, "--help"] for c in cli.COMMANDS)], ids=" ".join)
def test_help_loads_neither_numpy_nor_scipy(argv: list[str]) -> None:
    probe = _PROBE.replace("HEAVY", repr(HEAVY))
    out = subprocess.run(
        [sys.executable, "-c", probe, *argv], cwd=ROOT, capture_output=True, text=True, timeout=60, check=True
    )
    assert "usage: twingrasp" in out.stdout
    assert json.loads(out.stdout.splitlines()[-1]) == []
