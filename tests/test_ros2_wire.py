"""The rmw_zenoh wire format and the Jazzy types, as pure functions (no bus)."""

from __future__ import annotations

import struct

import pytest
import xxhash

from services.ros2 import rostypes, wire
from services.ros2.errors import BadAttachment, BadRosKey, MissingAttachment, UnknownTypeHash

# RIHS01 hashes of ROS 2 Jazzy as published elsewhere: each one pinned in the sources or tests of several
# public ROS 2 / rmw_zenoh client projects (found with the search tool; the PointCloud2 one is also in
# ../shared/reference/ros2_zenoh.md). rosbags computes them; these are the values it must compute.
PUBLISHED_JAZZY = {
    "sensor_msgs/msg/PointCloud2": "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5",
    "geometry_msgs/msg/PoseStamped": "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "geometry_msgs/msg/PoseArray": "RIHS01_af0cc36d190e104d546d168d6b39df04fa4b4ccecf59cb4c9ed328d3d5004aa0",
    "visualization_msgs/msg/MarkerArray": "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf",
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
}


@pytest.mark.parametrize("typename", sorted(PUBLISHED_JAZZY))
def test_rihs01_hashes_are_the_published_jazzy_ones(typename):
    assert rostypes.type_hash(typename) == PUBLISHED_JAZZY[typename]


def test_every_exported_type_has_a_published_hash_to_check_against():
    assert set(rostypes.EXPORTED_TYPES) <= set(PUBLISHED_JAZZY)


def test_dds_names_round_trip_and_reject_other_text():
    assert rostypes.dds_name("sensor_msgs/msg/PointCloud2") == "sensor_msgs::msg::dds_::PointCloud2_"
    for t in PUBLISHED_JAZZY:
        assert rostypes.type_of_dds(rostypes.dds_name(t)) == t
    for bad in ("sensor_msgs/msg/PointCloud2", "a::b::c::D", "a::msg::dds_::D", "::msg::dds_::D_"):
        with pytest.raises(ValueError):
            rostypes.type_of_dds(bad)


def test_data_key_has_domain_topic_type_and_hash():
    key = wire.data_key(7, "/twingrasp/alpha/camera/points", rostypes.POINTCLOUD2)
    assert key == (
        "7/twingrasp/alpha/camera/points/sensor_msgs::msg::dds_::PointCloud2_/"
        + PUBLISHED_JAZZY["sensor_msgs/msg/PointCloud2"]
    )
    k = wire.parse_data_key(key)
    assert (k.domain, k.topic, k.typename) == (7, "/twingrasp/alpha/camera/points", rostypes.POINTCLOUD2)
    assert wire.check_type(key, rostypes.POINTCLOUD2) == k
    with pytest.raises(BadRosKey):
        wire.parse_data_key("twingrasp/alpha/camera/points")
    for bad in ("", "/", "a//b", "a/*", "a b"):
        with pytest.raises(ValueError):
            wire.topic_chunk(bad)


def test_another_hash_or_type_is_an_unknown_type_hash_naming_both():
    other = wire.data_wildcard(0, "/cam", rostypes.POINTCLOUD2).replace("*", "RIHS01_" + "0" * 64)
    with pytest.raises(UnknownTypeHash, match=r"RIHS01_0000.*is not sensor_msgs/msg/PointCloud2 RIHS01_9198"):
        wire.check_type(other, rostypes.POINTCLOUD2)
    with pytest.raises(UnknownTypeHash, match="std_msgs/msg/String"):
        wire.check_type(wire.data_key(0, "/cam", "std_msgs/msg/String"), rostypes.POINTCLOUD2)


def test_attachment_layout_and_a_published_example():
    gid = bytes(i * 7 for i in range(16))
    a = wire.Attachment(42, 1_793_854_588_123_456_789, gid)
    raw = a.encode()
    assert len(raw) == 33
    assert raw == struct.pack("<q", 42) + struct.pack("<q", 1_793_854_588_123_456_789) + b"\x10" + gid
    # the same example as a public rmw_zenoh client's test (hex of its attachment for these three values)
    assert raw.hex() == "2a0000000000000015a5cd5f3e0de5181000070e151c232a31383f464d545b6269"
    assert wire.Attachment.decode(raw) == a


def test_bad_attachments_say_what_is_wrong():
    with pytest.raises(MissingAttachment):
        wire.Attachment.decode(None)
    with pytest.raises(MissingAttachment):
        wire.Attachment.decode(b"")
    with pytest.raises(BadAttachment, match="attachment of 12 bytes, rmw_zenoh's has 33"):
        wire.Attachment.decode(b"\x00" * 12)
    with pytest.raises(BadAttachment, match="GID has 8 bytes"):
        wire.Attachment.decode(struct.pack("<qqB", 1, 2, 8) + b"\x00" * 16)


def test_gid_is_xxh3_128_low_half_first():
    key = "@ros2_lv/0/abc/0/1/MP/%/%/node/%chatter/std_msgs::msg::dds_::String_/RIHS01_x/::,10:,:,:,,"
    gid = wire.gid_of(key)
    h = xxhash.xxh3_128_intdigest(key.encode())
    assert gid[:8] == (h & (2**64 - 1)).to_bytes(8, "little") and gid[8:] == (h >> 64).to_bytes(8, "little")
    assert gid == xxhash.xxh3_128_digest(key.encode())[::-1]  # the canonical digest is big endian, high half first
    assert wire.gid_of(key + "x") != gid


def test_liveliness_tokens():
    node = wire.Node(0, "a1b2", 0, "/twingrasp", "bridge")
    assert node.token() == "@ros2_lv/0/a1b2/0/0/NN/%/%twingrasp/bridge"
    tok = node.entity_token(3, wire.PUBLISHER, "/twingrasp/scene", rostypes.MARKER_ARRAY, wire.qos())
    assert tok == (
        "@ros2_lv/0/a1b2/0/3/MP/%/%twingrasp/bridge/%twingrasp%scene/visualization_msgs::msg::dds_::MarkerArray_/"
        + PUBLISHED_JAZZY["visualization_msgs/msg/MarkerArray"]
        + "/::,10:,:,:,,"
    )
    parsed = wire.parse_token(tok)
    assert parsed is not None
    assert (parsed.kind, parsed.namespace, parsed.node) == ("MP", "/twingrasp", "bridge")
    assert parsed.topic == "/twingrasp/scene"
    assert parsed.typename == rostypes.MARKER_ARRAY and parsed.hash == rostypes.type_hash(rostypes.MARKER_ARRAY)
    assert wire.parse_token(node.token()) is None
    root = wire.Node(0, "a1b2", 0, "", "bridge")
    assert root.token() == "@ros2_lv/0/a1b2/0/0/NN/%/%/bridge"


def test_qos_fields_are_empty_where_default():
    assert wire.qos() == "::,10:,:,:,,"
    assert wire.qos(depth=42) == "::,:,:,:,,"
    assert wire.qos(reliable=False, transient_local=True, depth=1) == "2:1:,1:,:,:,,"


def test_message_definitions_parse_in_the_independent_decoder():
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    for t in rostypes.EXPORTED_TYPES:
        text = rostypes.msgdef(t)
        assert "MSG: std_msgs/Header" in text or t == rostypes.TF_MESSAGE
        dec = DecoderFactory().decoder_for("cdr", Schema(id=1, data=text.encode(), encoding="ros2msg", name=t))
        assert dec is not None


def test_cdr_errors_name_the_type_and_size():
    from services.ros2.errors import BadCdr

    with pytest.raises(BadCdr, match="PointCloud2: 2 bytes"):
        rostypes.deserialize(b"\x00\x01", rostypes.POINTCLOUD2)
    with pytest.raises(BadCdr, match="PointCloud2: 20 bytes do not deserialise"):
        rostypes.deserialize(b"\x00\x01\x00\x00" + b"\xff" * 16, rostypes.POINTCLOUD2)
