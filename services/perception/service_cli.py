"""``twingrasp perception``: the perception service's flags and its run (the service is ``service.py``).

Kept apart from the service so that ``twingrasp perception --help`` loads neither numpy nor the pipeline.
With ``--ros-camera VEHICLE=TOPIC`` perception takes that vehicle's clouds from ROS 2 itself (the bridge's import,
run inside it): the cloud reaches the pipeline one process hop sooner and is still put on the bus for the
recorder.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from services.ros2.bridge_cli import add_ros_arguments, ros_options
from services.settings import add_bus_arguments, settings_from_args

DEFAULT_VEHICLES = ("alpha", "beta")  # the default mission's vehicles (agents/default_vehicles.toml)
DEFAULT_MAX_RATE = 15.0  # [Hz] fusions a second at most, start to start: two 15 Hz cameras (benchmarks/RESULTS.md)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--perception-config", type=Path, help="perception config (TOML or JSON)")
    p.add_argument("--fresh", type=float, default=1.0, help="fuse clouds whose stamps are this close [s]")
    p.add_argument(
        "--max-rate",
        type=float,
        default=DEFAULT_MAX_RATE,
        help=f"fuse at most this often [Hz]; 0: every cloud (default {DEFAULT_MAX_RATE:g})",
    )
    p.add_argument(
        "--vehicles",
        nargs="+",
        metavar="NAME",
        default=list(DEFAULT_VEHICLES),
        help="fuse clouds from these vehicles only (default: %(default)s)",
    )
    # a ROS 2 camera straight into perception: the ROS side's flags (see ros2-bridge), importing only
    add_ros_arguments(p, node="twingrasp_perception", camera_flag="--ros-camera", export=False)
    add_bus_arguments(p)


def run(args: argparse.Namespace) -> int:
    from services.perception.config import PerceptionConfig, load_config
    from services.perception.service import main

    config = load_config(args.perception_config) if args.perception_config else PerceptionConfig()
    ros = ros_options(args) if args.ros_cameras else None
    main(settings_from_args(args), config, args.fresh, args.max_rate, tuple(args.vehicles), ros)
    return 0
