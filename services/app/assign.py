"""``twingrasp assign CANDIDATES.json VEHICLES.toml``: assign grasps from files.

CANDIDATES.json is the JSON of a GraspCandidates message; VEHICLES.toml the vehicles' ``[[vehicle]]`` tables
(as ``agents/default_vehicles.toml``). The reach reports are computed in-process from the vehicle models, which
is why this file-based shell lives in the composition layer; the assignment service asks the live vehicles
instead.

Exit codes: 0 optimal plan, 1 infeasible (the reasons are printed), 2 bad input (unreadable or invalid
files, candidates a vehicle cannot place, solver error).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from schemas.messages import GraspAssignment


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Choose one grasp per arm from candidate and vehicle files (cvxpy MILP with HiGHS)."
    parser.add_argument("candidates", type=Path, metavar="CANDIDATES.json", help="GraspCandidates message JSON")
    parser.add_argument("vehicles", type=Path, metavar="VEHICLES.toml", help="vehicle configuration TOML")
    parser.add_argument("--assignment-config", type=Path, default=None, help="assignment config (.toml or .json)")
    parser.add_argument("--json", action="store_true", help="print the GraspAssignment message as JSON")


def run(args: argparse.Namespace) -> int:
    from agents.reach import reach_report
    from agents.vehicle import VehicleModelError, load_vehicles
    from schemas.codec import DecodeError, decode, encode
    from schemas.messages import AssignmentStatus, GraspCandidates
    from services.assignment import AssignmentError
    from services.assignment.config import AssignmentConfig, load_config
    from services.assignment.solver import solve

    try:
        config = load_config(args.assignment_config) if args.assignment_config else AssignmentConfig()
        candidates = decode(Path(args.candidates).read_bytes(), GraspCandidates)
    except (OSError, DecodeError, AssignmentError) as exc:
        print(f"twingrasp assign: {exc}", file=sys.stderr)
        return 2
    try:
        vehicles = load_vehicles(args.vehicles)
        reports = [reach_report(v, candidates) for v in vehicles]
    except VehicleModelError as exc:
        print(f"twingrasp assign: {exc}", file=sys.stderr)
        return 2
    plan = solve(candidates, reports, config, stamp=candidates.stamp)
    if args.json:
        sys.stdout.write(encode(plan).decode("utf-8") + "\n")
    else:
        print(summary(plan))
    return {AssignmentStatus.OPTIMAL: 0, AssignmentStatus.INFEASIBLE: 1}.get(plan.status, 2)


def summary(plan: GraspAssignment) -> str:
    """A few human-readable lines about a plan."""
    from services.assignment.report import plan_lines

    return "\n".join(plan_lines(plan))
