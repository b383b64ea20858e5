"""The service config flags of the harnesses that start the services (demo, replay --through-services).

``--config`` is the Zenoh config file on every command; a service's settings are ``--perception-config``,
``--planner-config`` and ``--assignment-config``, on the services themselves and on every harness of them.
Declaring them imports nothing heavy (``twingrasp demo --help``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

SERVICE_CONFIGS = ("perception", "planner", "assignment")


def add_service_config_arguments(p: argparse.ArgumentParser) -> None:
    """``--<service>-config FILE`` for each service: the settings it is started with."""
    group = p.add_argument_group("service settings (on top of the mission's tables, key by key)")
    for name in SERVICE_CONFIGS:
        group.add_argument(f"--{name}-config", type=Path, metavar="FILE", help=f"{name} config (TOML or JSON)")


def config_files_given(args: argparse.Namespace) -> dict[str, Path]:
    """Service -> the config file named on the command line, for the flags add_service_config_arguments declared."""
    given = {
        "perception": args.perception_config,
        "planner": args.planner_config,
        "assignment": args.assignment_config,
    }
    return {name: Path(path) for name, path in given.items() if path is not None}
