"""``twingrasp reach CANDIDATES.json``: answer a reach query from files, as a vehicle agent would on the bus.

Reads a GraspCandidates message (JSON, as on the wire or in a recording), loads the vehicles of a TOML file
(default ``agents/default_vehicles.toml``), and for each chosen vehicle writes its ReachReport as
``<out-dir>/<vehicle>.reach.json``. Prints one summary line per arm. Reach maps are built on first use and
cached (``--cache-dir``, default ``$TWINGRASP_CACHE`` or ``~/.cache/twingrasp``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Which grasp candidates can each vehicle's arms reach (ReachReport per vehicle)."
    parser.add_argument("candidates", type=Path, metavar="CANDIDATES.json", help="a GraspCandidates message")
    parser.add_argument("--vehicles", type=Path, default=None, metavar="FILE.toml", help="vehicle configuration")
    parser.add_argument("--vehicle", action="append", default=None, help="only this vehicle (repeatable)")
    parser.add_argument("--out-dir", type=Path, default=None, help="write <vehicle>.reach.json files here")
    parser.add_argument("--cache-dir", type=Path, default=None, help="reach map cache directory")


def run(args: argparse.Namespace) -> int:
    from agents.reach import ReachError, reach_maps_for, reach_report
    from agents.vehicle import DEFAULT_VEHICLES_FILE, VehicleModelError, load_vehicles, vehicle_by_name
    from schemas.codec import DecodeError, decode, encode
    from schemas.messages import GraspCandidates

    try:
        vehicles = load_vehicles(args.vehicles or DEFAULT_VEHICLES_FILE)
        if args.vehicle:
            vehicles = tuple(vehicle_by_name(vehicles, n) for n in args.vehicle)
        candidates = decode(args.candidates.read_bytes(), GraspCandidates)
    except (OSError, DecodeError, VehicleModelError) as exc:
        print(f"twingrasp reach: {exc}", file=sys.stderr)
        return 2
    if args.out_dir is not None:
        args.out_dir.mkdir(parents=True, exist_ok=True)
    print(f"{'vehicle':<10} {'arm':<8} {'reachable':>10} {'candidates':>10} {'seconds':>8}")
    for v in vehicles:
        try:
            report = reach_report(v, candidates, reach_maps_for(v, cache_dir=args.cache_dir))
        except ReachError as exc:
            print(f"twingrasp reach: {exc}", file=sys.stderr)
            return 1
        for arm in report.arms:
            n_ok = sum(r.reachable for r in arm.results)
            print(f"{v.name:<10} {arm.arm:<8} {n_ok:>10} {len(arm.results):>10} {report.seconds:>8.3f}")
        if args.out_dir is not None:
            (args.out_dir / f"{v.name}.reach.json").write_bytes(encode(report))
    return 0
