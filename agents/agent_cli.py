"""``twingrasp agent``: a simulated vehicle agent's flags and its run (the agent is :mod:`agents.process`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from services.settings import add_bus_arguments, settings_from_args


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--name", required=True, help="vehicle name (a [[vehicle]] of the vehicle file)")
    p.add_argument("--vehicles", type=Path, default=None, help="vehicle file (TOML)")
    p.add_argument("--scenario", help="mission (name or TOML) whose tank the camera sees (default: no camera)")
    p.add_argument("--camera-rate", type=float, default=2.0, help="camera frames per second (0: no camera)")
    p.add_argument("--resolution", default="640x480", choices=("640x480", "1280x720"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-plan-age", type=float, default=10.0, help="refuse plans stamped longer ago than this [s]")
    add_bus_arguments(p)


def run(args: argparse.Namespace) -> int:
    from agents.process import AgentOptions, main
    from agents.vehicle import DEFAULT_VEHICLES_FILE

    options = AgentOptions(
        name=args.name,
        vehicles_file=args.vehicles or DEFAULT_VEHICLES_FILE,
        scenario=args.scenario,
        camera_rate=args.camera_rate,
        resolution=args.resolution,
        seed=args.seed,
        max_plan_age=args.max_plan_age,
    )
    main(settings_from_args(args), options)
    return 0
