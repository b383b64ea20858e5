"""``twingrasp export-ros2 IN.mcap OUT.mcap``: a recording in MCAP's ros2 profile."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", type=Path, help="a twingrasp recording (MCAP)")
    p.add_argument("dst", type=Path, help="the ROS 2 MCAP to write")
    p.add_argument("--ros-namespace", default="/twingrasp", help="namespace of the ROS topics")


def run(args: argparse.Namespace) -> int:
    from services.mcapfile import RecordingError
    from services.ros2.mcap_export import export_recording

    try:
        report = export_recording(args.src, args.dst, args.ros_namespace)
    except (RecordingError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(report.summary(args.dst))
    return 0
