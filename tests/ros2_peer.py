"""A stand-in ROS 2 node for tests and benchmarks, written from the rmw_zenoh facts rather than with the bridge's
own helpers: it decodes with rosbags and, independently, with mcap-ros2-support, and publishes the rmw_zenoh
way (CDR on the data key, the 33-byte attachment) without any liveliness helper of ours."""

from __future__ import annotations

import struct
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from services.app.process import Process, free_port, wait_port
from services.ros2 import rostypes
from services.settings import BusSettings

_DECODERS: dict[str, Any] = {}


def two_routers(logdir: Path, tag: str = "") -> tuple[list[Process], str, str]:
    """The mission's router and the ROS side's (standing in for rmw_zenohd) on free loopback ports, both
    listening: (their processes, the bus endpoint, the ROS endpoint)."""
    bus_port, ros_port = free_port(), free_port()
    endpoint, ros_endpoint = f"tcp/127.0.0.1:{bus_port}", f"tcp/127.0.0.1:{ros_port}"
    ros_router = ["router", "--listen", ros_endpoint, "--prefix", "rmw_zenohd"]
    procs = [Process(["router", "--listen", endpoint], logdir, f"{tag}router"),
             Process(ros_router, logdir, f"{tag}rmw_zenohd")]  # fmt: skip
    wait_port(bus_port)
    wait_port(ros_port)
    return procs, endpoint, ros_endpoint


def close_all(subs: list[Any], ros: RosPeer, session: zenoh.Session, procs: list[Process]) -> None:
    """Subscriptions, the ROS peer and the bus session closed, then the processes stopped, last started first."""
    for sub in subs:
        sub.close()
    ros.close()
    session.close()
    for p in reversed(procs):
        if p.running:
            p.stop()


def with_stamp(cdr: bytes, stamp_ns: int) -> bytearray:
    """A serialised message whose Header (its first field, right after the 4-byte CDR header) gets another
    stamp; one copy, as a driver serialising its cloud makes one."""
    out = bytearray(cdr)
    struct.pack_into("<iI", out, 4, stamp_ns // 10**9, stamp_ns % 10**9)
    return out


def decode_independently(typename: str, payload: bytes) -> Any:
    """mcap-ros2-support's own CDR decoder, from the ros2msg definition text alone."""
    dec = _DECODERS.get(typename)
    if dec is None:
        schema = Schema(id=1, data=rostypes.msgdef(typename).encode(), encoding="ros2msg", name=typename)
        dec = DecoderFactory().decoder_for("cdr", schema)
        assert dec is not None, typename
        _DECODERS[typename] = dec
    return dec(payload)


def dds_to_type(dds: str) -> str:
    pkg, kind, _, name = dds.split("::")
    return f"{pkg}/{kind}/{name[:-1]}"


@dataclass
class Seen:
    key: str
    payload: bytes
    attachment: bytes | None
    recv_ns: int


@dataclass
class RosPeer:
    """A Zenoh client of the ROS side's router that subscribes to every data key of a domain."""

    endpoint: str
    domain: int = 0
    samples: dict[str, list[Seen]] = field(default_factory=lambda: defaultdict(list))
    listen: bool = True  # False: a camera driver that only publishes (and does not get its own clouds back)

    def __post_init__(self) -> None:
        self.cond = threading.Condition()
        self.session = zenoh.open(BusSettings(mode="client", connect=(self.endpoint,)).zenoh_config())
        self.alive: set[str] = set()
        self._sub = self.session.declare_subscriber(f"{self.domain}/**", self._on) if self.listen else None
        self._lv = self.session.liveliness().declare_subscriber(f"@ros2_lv/{self.domain}/**", self._on_token,
                                                                history=True)  # fmt: skip

    def _on_token(self, s: zenoh.Sample) -> None:
        with self.cond:
            if s.kind == zenoh.SampleKind.PUT:
                self.alive.add(str(s.key_expr))
            else:
                self.alive.discard(str(s.key_expr))
            self.cond.notify_all()

    def wait_token(self, part: str, timeout: float) -> bool:
        """Wait for a liveliness token whose key contains ``part`` (e.g. a mangled topic name)."""
        with self.cond:
            return self.cond.wait_for(lambda: any(part in k for k in self.alive), timeout)

    def _on(self, s: zenoh.Sample) -> None:
        att = s.attachment
        seen = Seen(str(s.key_expr), s.payload.to_bytes(), None if att is None else att.to_bytes(), time.time_ns())
        with self.cond:
            self.samples[seen.key].append(seen)
            self.cond.notify_all()

    def topic_keys(self) -> dict[str, str]:
        """topic (with leading slash) -> data key, of everything received."""
        with self.cond:
            return {"/" + "/".join(k.split("/")[1:-2]): k for k in self.samples}

    def wait_topics(self, wanted: set[str], timeout: float) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: wanted <= set(self.topic_keys()), timeout)

    def tokens(self, timeout: float = 5.0) -> list[str]:
        """Every liveliness token of the domain, as ``ros2 topic list`` finds them."""
        replies = self.session.liveliness().get(f"@ros2_lv/{self.domain}/**", timeout=timeout)
        return [str(r.ok.key_expr) for r in replies if r.ok is not None]

    def put(self, topic: str, typename: str, payload: bytes, *, seq: int, gid: bytes = bytes(range(16)),
            type_hash: str | None = None, attachment: bool | bytes = True) -> None:  # fmt: skip
        """Publish as an rmw_zenoh publisher would (or, for fault tests, with another hash or attachment)."""
        pkg, kind, name = typename.split("/")
        rihs = type_hash or rostypes.type_hash(typename)
        key = f"{self.domain}/{topic.strip('/')}/{pkg}::{kind}::dds_::{name}_/{rihs}"
        if attachment is True:
            att: bytes | None = struct.pack("<qqB", seq, time.time_ns(), 16) + gid
        else:
            att = attachment or None
        self.session.put(key, payload, attachment=att, congestion_control=zenoh.CongestionControl.BLOCK)

    def close(self) -> None:
        self._lv.undeclare()
        if self._sub is not None:
            self._sub.undeclare()
        self.session.close()


def pointcloud2(xyz: np.ndarray, rgb: np.ndarray | None, *, width: int, height: int, frame_id: str, stamp_ns: int,
                xyz_type: str = "f4", colour: str = "packed", big_endian: bool = False, pad: int = 0,
                row_pad: int = 0) -> Any:  # fmt: skip
    """A PointCloud2 of any layout, built field by field with numpy (not with the bridge's encoder).

    ``colour``: 'packed' (rgb float32 0x00RRGGBB), 'packed_u32' (rgba uint32), 'separate' (r, g, b uint8),
    'float' (r, g, b float32 in [0, 1]) or 'none'. ``pad``: bytes of an extra 'intensity' + padding per point;
    ``row_pad``: bytes of padding at the end of each row."""
    order = ">" if big_endian else "<"
    ros_type = {"f4": 7, "f8": 8}[xyz_type]
    names: list[str] = ["x", "y", "z"]
    formats: list[str] = [order + xyz_type] * 3
    kinds = [ros_type] * 3
    if colour in ("packed", "packed_u32"):
        names.append("rgb" if colour == "packed" else "rgba")
        formats.append(order + "u4")
        kinds.append(7 if colour == "packed" else 6)
    elif colour in ("separate", "float"):
        names += ["r", "g", "b"]
        formats += ["u1"] * 3 if colour == "separate" else [order + "f4"] * 3
        kinds += [2] * 3 if colour == "separate" else [7] * 3
    if pad:
        names.append("intensity")
        formats.append(order + "f4")
        kinds.append(7)
    dt = np.dtype({"names": names, "formats": formats})
    step = dt.itemsize + (pad - 4 if pad > 4 else 0)
    dt = np.dtype({"names": names, "formats": formats, "offsets": [dt.fields[n][1] for n in names], "itemsize": step})
    n = width * height
    rec = np.zeros(n, dtype=dt)
    for k, c in enumerate("xyz"):
        rec[c] = xyz[:, k]
    if rgb is not None and colour in ("packed", "packed_u32"):
        c = rgb.astype(np.uint32)
        rec[names[3]] = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2] | (0xFF000000 if colour == "packed_u32" else 0)
    elif rgb is not None and colour == "separate":
        for k, c in enumerate("rgb"):
            rec[c] = rgb[:, k]
    elif rgb is not None and colour == "float":
        for k, c in enumerate("rgb"):
            rec[c] = rgb[:, k] / 255.0
    rows = rec.view(np.uint8).reshape(height, width * step)
    data = np.zeros((height, width * step + row_pad), dtype=np.uint8)
    data[:, : width * step] = rows
    Field = rostypes.msg("sensor_msgs/msg/PointField")
    fields = [
        Field(name=nm, offset=int(dt.fields[nm][1]), datatype=kd, count=1) for nm, kd in zip(names, kinds, strict=True)
    ]
    return rostypes.msg(rostypes.POINTCLOUD2)(
        header=rostypes.msg("std_msgs/msg/Header")(
            stamp=rostypes.msg("builtin_interfaces/msg/Time")(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
            frame_id=frame_id,
        ),
        height=height,
        width=width,
        fields=fields,
        is_bigendian=big_endian,
        point_step=step,
        row_step=width * step + row_pad,
        data=data.reshape(-1),
        is_dense=False,
    )
