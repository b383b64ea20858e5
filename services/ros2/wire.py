"""rmw_zenoh's wire format, as pure functions: data keys, the 33-byte attachment, GIDs and liveliness tokens.

    data key   <domain>/<topic without leading slash>/<pkg>::msg::dds_::<Type>_/<RIHS01 hash>
    attachment int64 LE sequence number (from 1), int64 LE source time [ns], uint8 16, 16-byte GID
    GID        XXH3-128 of the entity's liveliness key, low 64 bits then high 64 bits (little endian)
    node token @ros2_lv/<domain>/<zid>/<node id>/<node id>/NN/<enclave>/<namespace>/<node>
    entity     @ros2_lv/<domain>/<zid>/<node id>/<entity id>/<MP|MS>/<enclave>/<namespace>/<node>/<topic>/<dds type>/
               <hash>/<qos>

Inside a token a ``/`` of a name is written ``%`` and an empty name is ``%``. Sources: rmw_zenoh's design.md,
liveliness_utils.cpp and attachment_helpers.cpp (see ../shared/reference/ros2_zenoh.md).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from services.ros2.errors import BadAttachment, BadRosKey, MissingAttachment, UnknownTypeHash
from services.ros2.rostypes import dds_name, type_hash, type_of_dds

LIVELINESS_ROOT = "@ros2_lv"
PUBLISHER, SUBSCRIPTION, NODE = "MP", "MS", "NN"
GID_SIZE = 16
ATTACHMENT_SIZE = 8 + 8 + 1 + GID_SIZE
_ATTACHMENT = struct.Struct("<qqB16s")


def topic_chunk(topic: str) -> str:
    """A ROS topic name as its key part: no leading slash, e.g. ``/twingrasp/plan`` -> ``twingrasp/plan``."""
    t = topic.strip("/")
    if not t or "//" in t or any(c in t for c in "*$?#% "):
        raise ValueError(f"{topic!r} is not a ROS topic name")
    return t


def data_key(domain: int, topic: str, typename: str) -> str:
    return f"{domain}/{topic_chunk(topic)}/{dds_name(typename)}/{type_hash(typename)}"


def data_wildcard(domain: int, topic: str, typename: str) -> str:
    """The topic's key with any hash, so a publisher of another version of the type is seen (and reported)."""
    return f"{domain}/{topic_chunk(topic)}/{dds_name(typename)}/*"


@dataclass(frozen=True)
class DataKey:
    domain: int
    topic: str  # with its leading slash
    typename: str  # e.g. sensor_msgs/msg/PointCloud2
    hash: str  # RIHS01_...


def parse_data_key(key: str) -> DataKey:
    parts = key.split("/")
    if len(parts) < 4 or not parts[0].isdigit():
        raise BadRosKey(f"{key!r} is not '<domain>/<topic>/<dds type>/<hash>'")
    try:
        typename = type_of_dds(parts[-2])
    except ValueError as exc:
        raise BadRosKey(f"{key!r}: {exc}") from None
    return DataKey(int(parts[0]), "/" + "/".join(parts[1:-2]), typename, parts[-1])


def check_type(key: str, typename: str) -> DataKey:
    """The parsed key, when it carries ``typename`` with the hash this build knows; UnknownTypeHash otherwise."""
    k = parse_data_key(key)
    want = type_hash(typename)
    if k.typename != typename or k.hash != want:
        raise UnknownTypeHash(
            f"{k.topic}: type {k.typename} hash {k.hash[:23]}... is not {typename} {want[:23]}... "
            "(ROS 2 Jazzy's definition): the publisher has another version of the type"
        )
    return k


@dataclass(frozen=True)
class Attachment:
    sequence: int  # from 1, per publisher
    source_ns: int  # source timestamp [ns since the Unix epoch]
    gid: bytes  # 16 bytes

    def encode(self) -> bytes:
        if len(self.gid) != GID_SIZE:
            raise ValueError(f"a GID has {GID_SIZE} bytes, got {len(self.gid)}")
        return _ATTACHMENT.pack(self.sequence, self.source_ns, GID_SIZE, self.gid)

    @classmethod
    def decode(cls, data: bytes | None) -> Attachment:
        if data is None or len(data) == 0:
            raise MissingAttachment("no rmw_zenoh attachment (sequence number, source time, GID)")
        if len(data) != ATTACHMENT_SIZE:
            raise BadAttachment(f"attachment of {len(data)} bytes, rmw_zenoh's has {ATTACHMENT_SIZE}")
        seq, ns, n, gid = _ATTACHMENT.unpack(data)
        if n != GID_SIZE:
            raise BadAttachment(f"attachment says its GID has {n} bytes, rmw_zenoh's has {GID_SIZE}")
        return cls(seq, ns, gid)


def gid_of(token_key: str) -> bytes:
    """The 16-byte GID rmw_zenoh derives from an entity's liveliness key (XXH3-128, low half first)."""
    import xxhash

    return int(xxhash.xxh3_128_intdigest(token_key.encode())).to_bytes(16, "little")


def mangle(name: str) -> str:
    """A name inside a token: ``/`` -> ``%``; an empty name is ``%``."""
    return name.replace("/", "%") if name else "%"


def qos(depth: int = 10, reliable: bool = True, transient_local: bool = False) -> str:
    """The token's QoS field; each part empty where it is rmw_zenoh's default (reliable, volatile, keep-last 42)."""
    rel = "" if reliable else "2"
    dur = "1" if transient_local else ""
    hist = f",{depth}" if depth != 42 else ","
    return f"{rel}:{dur}:{hist}:,:,:,,"


@dataclass(frozen=True)
class Node:
    """A ROS node as rmw_zenoh announces it."""

    domain: int
    zid: str  # the Zenoh session id, as Zenoh prints it
    node_id: int
    namespace: str  # e.g. "/twingrasp"; "" or "/" for none
    name: str
    enclave: str = ""

    def _base(self, entity_id: int, kind: str) -> str:
        ns = "" if self.namespace in ("", "/") else self.namespace
        return (
            f"{LIVELINESS_ROOT}/{self.domain}/{self.zid}/{self.node_id}/{entity_id}/{kind}/"
            f"{mangle(self.enclave)}/{mangle(ns)}/{self.name}"
        )

    def token(self) -> str:
        return self._base(self.node_id, NODE)

    def entity_token(self, entity_id: int, kind: str, topic: str, typename: str, qos_text: str) -> str:
        return (
            f"{self._base(entity_id, kind)}/{mangle('/' + topic_chunk(topic))}/{dds_name(typename)}/"
            f"{type_hash(typename)}/{qos_text}"
        )


@dataclass(frozen=True)
class Token:
    """A parsed liveliness token of a publisher or subscription."""

    domain: int
    kind: str
    namespace: str
    node: str
    topic: str
    typename: str
    hash: str
    qos: str


def parse_token(key: str) -> Token | None:
    """A publisher/subscription token's fields, None for node tokens and anything else."""
    parts = key.split("/")
    if len(parts) != 13 or parts[0] != LIVELINESS_ROOT or parts[5] not in (PUBLISHER, SUBSCRIPTION):
        return None

    def unmangle(s: str) -> str:
        return "" if s == "%" else s.replace("%", "/")

    try:
        return Token(
            domain=int(parts[1]),
            kind=parts[5],
            namespace=unmangle(parts[7]),
            node=parts[8],
            topic=unmangle(parts[9]),
            typename=type_of_dds(parts[10]),
            hash=parts[11],
            qos=parts[12],
        )
    except ValueError:
        return None
