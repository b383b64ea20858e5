"""``twingrasp perceive CLOUD_FILE``: run the perception pipeline on a point-cloud or mesh file.

Exit codes: 0 pipe found, 1 no pipe (the reason is printed), 2 bad input (unreadable file or config,
malformed cloud).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Segment the pipe from a point cloud (PCD/PLY) or CAD mesh (STL/OBJ/PLY) file."
    parser.add_argument("cloud", type=Path, metavar="CLOUD_FILE", help="point cloud or mesh, sensor frame, metres")
    parser.add_argument("--config", type=Path, default=None, help="perception config (.toml or .json)")
    parser.add_argument("--out", type=Path, default=None, metavar="PIPE.pcd", help="write the pipe points here")
    parser.add_argument("--json", action="store_true", help="print the result as JSON instead of a summary")
    parser.add_argument(
        "--mesh-points", type=int, default=10_000, help="points sampled from a mesh (Poisson disk) [10000]"
    )


def run(args: argparse.Namespace) -> int:
    from services.perception.cloud_io import is_mesh_file, load_cloud_file, save_cloud_file
    from services.perception.config import PerceptionConfig, load_config
    from services.perception.errors import PerceptionError
    from services.perception.pipeline import segment

    try:
        config = load_config(args.config) if args.config else PerceptionConfig()
        xyz, rgb = load_cloud_file(args.cloud, mesh_points=args.mesh_points)
        if is_mesh_file(args.cloud):  # a CAD model has no sensor at its origin: no range crop
            config = config.model_copy(update={"range": config.range.model_copy(update={"enabled": False})})
        result = segment(xyz, rgb, config)
        if args.out is not None and result.found:
            save_cloud_file(args.out, result.points, result.colors)
    except PerceptionError as exc:
        print(f"twingrasp perceive: {exc}", file=sys.stderr)
        return 2

    total = sum(s.seconds for s in result.stages)
    if args.json:
        doc = {
            "file": str(args.cloud),
            "points_in": int(xyz.shape[0]),
            "has_colour": rgb is not None,
            "found": result.found,
            "reason": result.reason,
            "pipe_points": int(result.indices.size),
            "seconds": total,
            "stages": [s.model_dump() for s in result.stages],
            "warnings": result.warnings,
            "out": str(args.out) if args.out is not None and result.found else None,
        }
        print(json.dumps(doc, indent=2))
    else:
        colour = "with colours" if rgb is not None else "no colours"
        print(f"{args.cloud}: {xyz.shape[0]} points, {colour}")
        print(f"  {'stage':<10} {'in':>9} {'out':>9} {'ms':>8}  note")
        for s in result.stages:
            print(f"  {s.name:<10} {s.points_in:>9} {s.points_out:>9} {s.seconds * 1e3:>8.2f}  {s.note}")
        print(f"  total {total * 1e3:.1f} ms")
        for w in result.warnings:
            print(f"  warning: {w}")
        if result.found:
            print(f"pipe found: {result.indices.size} points" + (f", written to {args.out}" if args.out else ""))
        else:
            print(f"no pipe: {result.reason}")
    return 0 if result.found else 1
