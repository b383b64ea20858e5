"""The ``twingrasp`` command: one subcommand per tool or service, dispatched by an explicit table.

Each entry of :data:`COMMANDS` names the module of a subcommand and its two functions: one adds the
subcommand's flags to its parser, the other runs it with the parsed arguments and returns the exit code. A
module is imported only for the subcommand being run, so ``twingrasp --help`` imports none of them and
``twingrasp info`` does not pay for open3d or cvxpy.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Callable
from dataclasses import dataclass

from services.app.process import dump_stacks_on_signal, pass_on_sigint


@dataclass(frozen=True)
class Command:
    """A subcommand: ``module.add_arguments(parser)`` declares its flags, ``module.run(args)`` runs it."""

    module: str
    help: str
    add_arguments: str = "add_arguments"
    run: str = "run"

    def adder(self) -> Callable[[argparse.ArgumentParser], None]:
        return getattr(importlib.import_module(self.module), self.add_arguments)

    def runner(self) -> Callable[[argparse.Namespace], int | None]:
        return getattr(importlib.import_module(self.module), self.run)


_FOUNDATION = "services.app.commands"

COMMANDS: dict[str, Command] = {
    "demo": Command("services.app.demo_cli", "run a whole simulated TWINBOT mission and summarise it"),
    "campaign": Command(
        "services.app.campaign.cli", "grasp success rate over seeded random missions, judged against the truth"
    ),
    "router": Command(_FOUNDATION, "run an embedded Zenoh router", "add_router_arguments", "run_router"),
    "record": Command(
        _FOUNDATION, "record every message under the prefix to MCAP", "add_record_arguments", "run_record"
    ),
    "info": Command(_FOUNDATION, "summarise an MCAP recording", "add_info_arguments", "run_info"),
    "replay": Command(_FOUNDATION, "republish a recording with its timing", "add_replay_arguments", "run_replay"),
    "recover": Command(
        _FOUNDATION, "salvage the complete records of a truncated recording", "add_recover_arguments", "run_recover"
    ),
    "schemas": Command(_FOUNDATION, "write the JSON Schema of every message", "add_schemas_arguments", "run_schemas"),
    "perception": Command("services.perception.service_cli", "run the perception service"),
    "planner": Command("services.planner.service_cli", "run the planner service"),
    "assignment": Command("services.assignment.service_cli", "run the assignment service"),
    "agent": Command("agents.agent_cli", "run a simulated vehicle agent"),
    "viz": Command("services.viz_cli", "live Foxglove WebSocket view of a mission (127.0.0.1)"),
    "reach": Command("agents.reach_cli", "which candidates each vehicle of a vehicle file reaches"),
    "simulate": Command("agents.simulate_cli", "render one simulated camera frame to a file"),
    "perceive": Command("services.perception.cli", "segment the pipe out of a point-cloud file"),
    "plan": Command("services.planner.cli", "fit the pipe and plan grasp candidates on a file"),
    "assign": Command("services.app.assign", "assign grasps from candidate and vehicle files"),
    "ros2-bridge": Command("services.ros2.bridge_cli", "bridge the mission to ROS 2 over rmw_zenoh, both ways"),
    "export-ros2": Command("services.ros2.export_cli", "write a recording as a ROS 2 (ros2-profile) MCAP"),
    "secure": Command(
        "services.secure", "make a mission CA, identities and mutual-TLS Zenoh configs with access control"
    ),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; only ``command``'s flags are declared (None: no subcommand's, a cheap parser).

    Without a command every subparser is made without ``--help`` so that ``twingrasp COMMAND --help`` passes
    through to the second parse, which declares that command's flags.
    """
    parser = argparse.ArgumentParser(prog="twingrasp", description="Cooperative grasp planning for two AUVs.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, command_ in COMMANDS.items():
        p = sub.add_parser(name, help=command_.help, description=command_.help, add_help=command is not None)
        if name == command:
            command_.adder()(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    pass_on_sigint()
    dump_stacks_on_signal()
    top = build_parser()
    chosen, _ = top.parse_known_args(argv)  # which subcommand, as argparse itself reads the line
    if chosen.command is None:
        top.parse_args(argv)  # no subcommand: anything but -v is an error
        top.print_help()
        return 2
    args = build_parser(chosen.command).parse_args(argv)
    logging.basicConfig(
        level=[logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)],
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(COMMANDS[args.command].runner()(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
