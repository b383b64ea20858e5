"""``twingrasp assignment``: the assignment service's flags and its run (the service is ``service.py``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from services.settings import add_bus_arguments, settings_from_args


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--assignment-config", type=Path, help="assignment config (TOML or JSON)")
    p.add_argument("--vehicles", nargs="+", metavar="NAME", help="vehicles the mission needs (overrides config)")
    p.add_argument("--reach-timeout", type=float, default=15.0, help="deadline for the vehicles' reach answers [s]")
    p.add_argument(
        "--heartbeat", type=float, default=1.0, help="a vehicle whose state is not heard for this long is lost [s]"
    )
    add_bus_arguments(p)


def run(args: argparse.Namespace) -> int:
    from services.assignment.config import AssignmentConfig, load_config
    from services.assignment.service import main

    config = load_config(args.assignment_config) if args.assignment_config else AssignmentConfig()
    if args.vehicles:
        config = config.model_copy(update={"expected_vehicles": tuple(args.vehicles)})
    if args.heartbeat <= 0:
        raise SystemExit(f"error: --heartbeat must be > 0 s, got {args.heartbeat}")
    main(settings_from_args(args), config, args.reach_timeout, args.heartbeat)
    return 0
