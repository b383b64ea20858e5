"""The ROS 2 types twingrasp speaks, from rosbags' Jazzy typestore: CDR, RIHS01 hashes, message definitions.

Nothing is loaded at import time; the typestore is built on first use (about 0.1 s) and shared.
"""

from __future__ import annotations

from functools import cache, lru_cache
from typing import Any

from services.ros2.errors import BadCdr

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
EXPORTED_TYPES = (POINTCLOUD2, POSE_ARRAY, POSE_STAMPED, MARKER_ARRAY, TF_MESSAGE)


@lru_cache(maxsize=1)
def store() -> Any:
    """rosbags' typestore of ROS 2 Jazzy."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def msg(typename: str) -> Any:
    """The message class of a type, e.g. ``msg(POSE_STAMPED)(header=..., pose=...)``."""
    return store().types[typename]


@cache
def type_hash(typename: str) -> str:
    """RIHS01 hash of a type (REP 2011), e.g. ``RIHS01_9198cabf...`` for PointCloud2 (computed by rosbags)."""
    return str(store().hash_rihs01(typename))


@cache
def msgdef(typename: str) -> str:
    """The concatenated ``.msg`` definition MCAP's ``ros2msg`` schema encoding wants."""
    return str(store().generate_msgdef(typename, ros_version=2)[0])


def dds_name(typename: str) -> str:
    """``sensor_msgs/msg/PointCloud2`` -> ``sensor_msgs::msg::dds_::PointCloud2_`` (rmw_zenoh's key and token form)."""
    pkg, kind, name = typename.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def type_of_dds(dds: str) -> str:
    """The inverse of :func:`dds_name`; ValueError for anything else."""
    parts = dds.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_") or not all(parts):
        raise ValueError(f"{dds!r} is not a DDS type name like 'pkg::msg::dds_::Name_'")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def serialize(message: Any, typename: str) -> bytes | bytearray:
    """CDR (little endian, with its 4-byte encapsulation header) of a typestore message: rosbags' own buffer when
    it is a whole bytearray (Zenoh takes it as it is: no second copy of a 5 MB cloud)."""
    view = store().serialize_cdr(message, typename)
    obj = view.obj
    if isinstance(obj, bytes | bytearray) and len(obj) == view.nbytes:
        return obj
    return bytes(view)


def deserialize(data: bytes | memoryview, typename: str) -> Any:
    """A typestore message from CDR; BadCdr names the type and the size when the bytes do not fit it."""
    if len(data) < 4:
        raise BadCdr(f"{typename}: {len(data)} bytes, not even a CDR encapsulation header")
    try:
        return store().deserialize_cdr(data, typename)
    except Exception as exc:  # rosbags raises struct, index and value errors alike on short or bad data
        raise BadCdr(f"{typename}: {len(data)} bytes do not deserialise: {type(exc).__name__}: {exc}") from None


def stamp_of(ns: int) -> Any:
    """builtin_interfaces/Time of integer nanoseconds."""
    return msg("builtin_interfaces/msg/Time")(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def ns_of(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def header(stamp_ns: int, frame_id: str) -> Any:
    return msg("std_msgs/msg/Header")(stamp=stamp_of(stamp_ns), frame_id=frame_id)
