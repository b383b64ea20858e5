"""The ``twingrasp`` command: one subcommand per tool or service.

Subcommands live in their own modules and are imported only when run, so ``twingrasp info`` does not pay for
open3d or cvxpy. Each module exposes ``add_arguments(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import sys

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("services.app.demo", "run a whole simulated TWINBOT mission and summarise it"),
    "router": ("services.app.commands", "run an embedded Zenoh router"),
    "record": ("services.app.commands", "record every message under the prefix to MCAP"),
    "info": ("services.app.commands", "summarise an MCAP recording"),
    "replay": ("services.app.commands", "republish a recording with its timing"),
    "recover": ("services.app.commands", "salvage the complete records of a truncated recording"),
    "schemas": ("services.app.commands", "write the JSON Schema of every message"),
    "perception": ("services.perception.service", "run the perception service"),
    "planner": ("services.planner.service", "run the planner service"),
    "assignment": ("services.assignment.service", "run the assignment service"),
    "agent": ("agents.process", "run a simulated vehicle agent"),
    "viz": ("services.viz_live", "live Foxglove WebSocket view of a mission (127.0.0.1)"),
    "reach": ("agents.reach_cli", "which candidates each vehicle of a vehicle file reaches"),
    "simulate": ("agents.simulate_cli", "render one simulated camera frame to a file"),
    "perceive": ("services.perception.cli", "segment the pipe out of a point-cloud file"),
    "plan": ("services.planner.cli", "fit the pipe and plan grasp candidates on a file"),
    "assign": ("services.app.assign", "assign grasps from candidate and vehicle files"),
    "ros2-bridge": ("services.ros2.bridge_cli", "bridge the mission to ROS 2 over rmw_zenoh, both ways"),
    "export-ros2": ("services.ros2.export_cli", "write a recording as a ROS 2 (ros2-profile) MCAP"),
    "secure": ("services.secure", "make a mission CA, identities and mutual-TLS Zenoh configs with access control"),
}


def available_commands() -> dict[str, tuple[str, str]]:
    """The commands whose module is installed."""
    return {name: entry for name, entry in COMMANDS.items() if importlib.util.find_spec(entry[0]) is not None}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="twingrasp", description="Cooperative grasp planning for two AUVs.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in available_commands().items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if only is None or name == only:
            mod = importlib.import_module(module)
            adder = getattr(mod, f"add_{name}_arguments", None) or mod.add_arguments
            adder(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if a in available_commands()), None)
    parser = build_parser(only=command or "")
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    logging.basicConfig(
        level=[logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)],
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    mod = importlib.import_module(COMMANDS[args.command][0])
    runner = getattr(mod, f"run_{args.command}", None) or mod.run
    try:
        return int(runner(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
