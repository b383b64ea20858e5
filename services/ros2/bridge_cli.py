"""``twingrasp ros2-bridge``: the bridge's arguments and its run."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import TYPE_CHECKING

from services.settings import BusSettings, add_bus_arguments, settings_from_args

if TYPE_CHECKING:
    from schemas.geometry import Pose
    from services.ros2.bridge import BridgeOptions


def _assignment(text: str) -> tuple[str, str]:
    name, sep, value = text.partition("=")
    if not sep or not name or not value:
        raise argparse.ArgumentTypeError(f"want VEHICLE=VALUE, got {text!r}")
    return name, value


def _camera(text: str) -> tuple[str, str]:
    vehicle, topic = _assignment(text)
    if not topic.startswith("/"):
        topic = "/" + topic
    return vehicle, topic


def _pose(text: str) -> tuple[str, Pose]:
    from schemas.geometry import Pose, Quaternion, Vector3  # only when the flag is given: --help stays light

    vehicle, value = _assignment(text)
    try:
        v = [float(x) for x in value.split(",")]
        if len(v) != 7:
            raise ValueError(f"{len(v)} numbers")
        return vehicle, Pose(position=Vector3(x=v[0], y=v[1], z=v[2]), orientation=Quaternion.of_xyzw(v[3:]))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--camera-pose wants VEHICLE=x,y,z,qx,qy,qz,qw: {text!r}: {exc}") from None


def _baseline(text: str) -> tuple[str, float]:
    vehicle, value = _assignment(text)
    try:
        b = float(value)
    except ValueError:
        b = float("nan")
    if not b > 0:
        raise argparse.ArgumentTypeError(f"--stereo-baseline wants VEHICLE=METRES with a positive baseline: {text!r}")
    return vehicle, b


def add_ros_arguments(p: argparse.ArgumentParser, *, node: str, camera_flag: str = "--camera",
                      export: bool = True) -> None:  # fmt: skip
    """The ROS side's flags: the bridge's, and perception's when it takes ROS clouds itself."""
    g = p.add_argument_group("ROS 2 side (rmw_zenoh)")
    g.add_argument("--ros-connect", action="append", default=[], metavar="ENDPOINT",
                   help="the ROS side's Zenoh router, rmw_zenohd (default tcp/127.0.0.1:7447; repeatable)")  # fmt: skip
    g.add_argument("--ros-config", type=Path, help="a Zenoh JSON5 config for the ROS session (TLS, ACL user...)")
    g.add_argument("--ros-domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0")),
                   help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID or 0)")  # fmt: skip
    g.add_argument("--ros-namespace", default="/twingrasp", help="namespace of the exported topics and the node")
    g.add_argument("--ros-node", default=node, help="the ROS node's name (default %(default)s)")
    g.add_argument(camera_flag, dest="ros_cameras", action="append", type=_camera, default=[],
                   metavar="VEHICLE=TOPIC",
                   help="import a sensor_msgs/PointCloud2 topic as VEHICLE's camera cloud (repeatable)")  # fmt: skip
    g.add_argument("--camera-pose", action="append", type=_pose, default=[], metavar="VEHICLE=x,y,z,qx,qy,qz,qw",
                   help="fixed T_world_camera (world NED) of VEHICLE's imported cloud; default: from TF")  # fmt: skip
    g.add_argument("--tf-topic", default="/tf", help="TF topic for camera poses (default %(default)s)")
    g.add_argument("--hfov", type=float, default=60.0, help="nominal horizontal FOV of imported clouds [deg]")
    g.add_argument("--stereo-baseline", dest="stereo_baselines", action="append", type=_baseline, default=[],
                   metavar="VEHICLE=B",
                   help="that vehicle's imported clouds come from a stereo matcher with this baseline [m]")  # fmt: skip
    if export:
        g.add_argument("--no-export", action="store_true", help="only import; export nothing to ROS")


def ros_options(args: argparse.Namespace) -> BridgeOptions:
    """The bridge options of the flags ``add_ros_arguments`` added."""
    from services.ros2.bridge import DEFAULT_ROUTER, BridgeOptions

    ros = BusSettings(mode="client", connect=tuple(args.ros_connect) or (DEFAULT_ROUTER,), config_file=args.ros_config)
    return BridgeOptions(
        ros=ros,
        domain=args.ros_domain,
        namespace=args.ros_namespace,
        node=args.ros_node,
        cameras=tuple(args.ros_cameras),
        camera_poses=tuple(args.camera_pose),
        tf_topic=args.tf_topic,
        hfov_deg=args.hfov,
        stereo_baselines=tuple(args.stereo_baselines),
        export=not getattr(args, "no_export", True),
    )


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_ros_arguments(p, node="twingrasp_bridge")
    add_bus_arguments(p)


def run(args: argparse.Namespace) -> int:
    from services.ros2.bridge import main

    main(settings_from_args(args), ros_options(args))
    return 0
