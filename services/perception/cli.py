"""``twingrasp perceive CLOUD_FILE``: run the perception pipeline on a point-cloud or mesh file.

Exit codes: 0 pipe found, 1 no pipe (the reason is printed), 2 bad input (unreadable file or config,
malformed cloud).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from services.perception.config import PerceptionConfig
from services.perception.errors import PerceptionConfigError, PerceptionError

if TYPE_CHECKING:
    from services.perception.cloud_io import Scan


def _span(text: str) -> tuple[float, float]:
    lo, sep, hi = text.partition(":")
    try:
        a, b = float(lo), float(hi)
    except ValueError:
        raise argparse.ArgumentTypeError(f"want MIN:MAX in metres, got {text!r}") from None
    if not sep or not 0 < a <= b:
        raise argparse.ArgumentTypeError(f"want MIN:MAX in metres with 0 < MIN <= MAX, got {text!r}")
    return a, b


def add_input_arguments(parser: argparse.ArgumentParser) -> None:
    """File input and object priors, shared by ``perceive`` and ``plan --segment``."""
    g = parser.add_argument_group("input")
    g.add_argument("--intrinsics", metavar="FX,FY,CX,CY", help="pinhole intrinsics of a depth image [px]")
    g.add_argument("--depth-scale", type=float, default=1000.0, help="depth image units per metre [1000: mm]")
    g.add_argument("--rgb", type=Path, metavar="IMAGE", help="colour image beside a depth PNG")
    g.add_argument(
        "--frame", choices=("auto", "sensor", "map"), default="auto",
        help="the sensor at the cloud's origin (sensor) or not (map); auto decides from the ranges",
    )  # fmt: skip
    g.add_argument("--scale", type=float, default=1.0, help="multiply coordinates (0.001 for millimetres)")
    g.add_argument("--max-range", type=float, default=None, help="sensor range limit [m] (config: 8)")
    g.add_argument(
        "--stereo-baseline", type=float, default=None, metavar="B",
        help="a stereo matcher made the depth, with this baseline [m] (a cloud in its left camera's frame)",
    )  # fmt: skip
    g = parser.add_argument_group("what to look for")
    g.add_argument("--no-colour", action="store_true", help="ignore the colours the file has")
    g.add_argument("--expect-radius", type=_span, metavar="MIN:MAX", help="object radius [m] (config: the pipe)")
    g.add_argument("--expect-length", type=_span, metavar="MIN:MAX", help="visible length [m] (config: the pipe)")


def read_input(args: argparse.Namespace, config: PerceptionConfig) -> tuple[Scan, PerceptionConfig]:
    """The scan named by ``args.cloud`` and the config with the command line's priors applied."""
    from services.perception.cloud_io import load_scan
    from services.perception.rgbd import Intrinsics

    max_range = args.max_range if args.max_range is not None else config.range.max_range
    scan = load_scan(
        args.cloud, intrinsics=Intrinsics.parse(args.intrinsics) if args.intrinsics else None,
        depth_scale=args.depth_scale, rgb_path=args.rgb, frame=args.frame, scale=args.scale, max_range=max_range,
        mesh_points=getattr(args, "mesh_points", 10_000),
    )  # fmt: skip
    b = getattr(args, "stereo_baseline", None)
    if b is not None and not b > 0:
        raise PerceptionConfigError(f"--stereo-baseline must be positive [m], got {b}")
    if b is not None and not scan.sensor_frame:
        raise PerceptionConfigError(
            "--stereo-baseline needs the cloud in its left camera's frame, and this one was read as a map frame "
            "(give --frame sensor if the camera is at its origin)"
        )
    try:
        config = config.with_priors(
            radius=args.expect_radius, length=args.expect_length, colour=False if args.no_colour else None,
            max_range=args.max_range, sensor_frame=scan.sensor_frame,
        )  # fmt: skip
    except ValueError as exc:
        raise PerceptionConfigError(f"bad priors: {exc}") from None
    return scan, config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Segment the pipe (or any cylinder of the expected size) from a point cloud (PCD/PLY/XYZ), a depth "
        "image (PNG or .npy with --intrinsics) or a CAD mesh (STL/OBJ/PLY)."
    )
    parser.add_argument("cloud", type=Path, metavar="CLOUD_FILE", help="cloud, depth image or mesh")
    parser.add_argument("--perception-config", type=Path, default=None, help="perception config (.toml or .json)")
    parser.add_argument("--out", type=Path, default=None, metavar="PIPE.pcd", help="write the pipe points here")
    parser.add_argument("--json", action="store_true", help="print the result as JSON instead of a summary")
    parser.add_argument(
        "--mesh-points", type=int, default=10_000, help="points sampled from a mesh (Poisson disk) [10000]"
    )
    add_input_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from services.perception.cloud_io import save_cloud_file
    from services.perception.config import load_config
    from services.perception.pipeline import segment

    try:
        config = load_config(args.perception_config) if args.perception_config else PerceptionConfig()
        scan, config = read_input(args, config)
        result = segment(
            scan.xyz, scan.rgb, config, sensor_frame=scan.sensor_frame, organised=scan.organised,
            stereo_baseline=args.stereo_baseline,
        )
        if args.out is not None and result.found:
            save_cloud_file(args.out, result.points, result.colors)
    except PerceptionError as exc:
        print(f"twingrasp perceive: {exc}", file=sys.stderr)
        return 2
    xyz, rgb = scan.xyz, scan.rgb
    total = sum(s.seconds for s in result.stages)
    if args.json:
        doc = {
            "file": str(args.cloud),
            "points_in": int(xyz.shape[0]),
            "has_colour": rgb is not None,
            "colour_used": rgb is not None and config.colour.mode != "none",
            "sensor_frame": scan.sensor_frame,
            "stereo_baseline": args.stereo_baseline,
            "input_notes": list(scan.notes),
            "found": result.found,
            "reason": result.reason,
            "pipe_points": int(result.points.shape[0]),
            "placed_points": result.placed,
            "seconds": total,
            "stages": [s.model_dump() for s in result.stages],
            "warnings": result.warnings,
            "out": str(args.out) if args.out is not None and result.found else None,
        }
        print(json.dumps(doc, indent=2))
    else:
        colour = "with colours" if rgb is not None else "no colours"
        print(f"{args.cloud}: {xyz.shape[0]} points, {colour}")
        for note in scan.notes:
            print(f"  input: {note}")
        print(f"  {'stage':<10} {'in':>9} {'out':>9} {'ms':>8}  note")
        for s in result.stages:
            print(f"  {s.name:<10} {s.points_in:>9} {s.points_out:>9} {s.seconds * 1e3:>8.2f}  {s.note}")
        print(f"  total {total * 1e3:.1f} ms")
        for w in result.warnings:
            print(f"  warning: {w}")
        if result.found:
            placed = f" ({result.placed} of them placed on the pipe by colour)" if result.placed else ""
            written = f", written to {args.out}" if args.out else ""
            print(f"pipe found: {result.points.shape[0]} points{placed}{written}")
        else:
            print(f"no pipe: {result.reason}")
    return 0 if result.found else 1
