"""The packed wire format (schemas/packed.py): bit-exact round trips, zero-copy views, and a typed error for every
way a packed payload can be malformed."""

from __future__ import annotations

import json
import re
import struct

import numpy as np
import pytest
from factories import camera_cloud
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas import codec, packed
from schemas.arrays import PackedPoints
from schemas.geometry import Pose
from schemas.messages import AgentState, CameraCloud, PipeCloud, PlanRequest, ReachReport
from schemas.topics import CAMERA

PACKED = codec.packed_encoding_of(CameraCloud)
JSON = codec.encoding_of(CameraCloud)


def _raw(cloud: CameraCloud) -> bytes:
    return bytes(cloud.points.to_records().view(np.uint8))


def _parts(payload: bytes) -> tuple[bytes, bytes]:
    _, h, _ = packed.PREFIX.unpack_from(payload)
    return payload[16 : 16 + h], payload[16 + h :]


def _with_header(header: bytes, array: bytes) -> bytes:
    return packed.PREFIX.pack(packed.MAGIC, len(header), len(array)) + header + array


def test_the_clouds_travel_packed_and_everything_else_as_json():
    assert codec.wire_encoding_of(CameraCloud) == PACKED == "application/x-twingrasp-packed;CameraCloud/1"
    assert codec.wire_encoding_of(PipeCloud) == "application/x-twingrasp-packed;PipeCloud/1"
    assert codec.wire_encoding_of(ReachReport) == codec.encoding_of(ReachReport)
    assert codec.encode_wire(camera_cloud(0, 4, 3))[:4] == packed.MAGIC
    assert CAMERA.model is CameraCloud
    assert packed.bulk_field(CameraCloud) == "points" and packed.bulk_field(ReachReport) is None


@pytest.mark.parametrize("shape", [(640, 480), (7, 5), (1, 1)])
def test_round_trip_is_bit_exact_and_equals_the_json_one(shape):
    cloud = camera_cloud(1, *shape, seq=3)
    payload = codec.pack(cloud)
    assert len(payload) % 8 == 0
    if cloud.points.count > 100:  # the base64 grows the records by a third; the prefix is 16 bytes and padding
        assert len(payload) < 0.76 * len(codec.encode(cloud))
    header, array = _parts(payload)
    assert array == _raw(cloud)  # the records as they are, NaN bit patterns included
    assert (16 + len(header)) % 8 == 0  # the records start aligned
    back = codec.decode(payload, CameraCloud)
    assert back == cloud == codec.decode(codec.encode(cloud), CameraCloud)
    assert _raw(back) == _raw(cloud)
    assert codec.pack(back) == payload and codec.encode(back) == codec.encode(cloud)
    assert json.loads(header)["points"]["data"] == ""


def test_the_decoded_points_are_read_only_views_of_the_payload():
    cloud = camera_cloud(2, 64, 48)
    payload = codec.pack(cloud)
    back = codec.decode(payload, CameraCloud)
    rec = back.points.to_records()
    assert not rec.flags.writeable and np.shares_memory(rec, np.frombuffer(payload, np.uint8))
    xyz = back.points.xyz32()
    assert np.shares_memory(xyz, rec) and np.array_equal(xyz, cloud.points.xyz32(), equal_nan=True)
    assert np.array_equal(back.points.rgb(), cloud.points.rgb())
    assert back.points.count == 64 * 48 and back.points.column("z").shape == (64 * 48, 1)


def test_every_reader_takes_both_formats_by_encoding_or_by_the_first_byte():
    cloud = camera_cloud(4, 6, 4)
    for payload, encoding in ((codec.pack(cloud), PACKED), (codec.encode(cloud), JSON)):
        assert codec.decode(payload, CameraCloud) == cloud  # by the payload's first byte
        assert codec.decode(payload, encoding) == cloud  # the encoding names the model and the format
        assert codec.decode(payload, CameraCloud, encoding="zenoh/bytes") == cloud  # a foreign encoding: sniffed
        assert codec.decode(memoryview(bytearray(payload)), CameraCloud) == cloud  # a mutable buffer is copied
        assert codec.screen(payload, encoding, CameraCloud) is None
        assert codec.screen(payload, encoding, None) is None


def _pipe(n: int = 4) -> PipeCloud:
    xyz = np.random.default_rng(n).normal(size=(n, 3))
    return PipeCloud(sources=("alpha",), source_stamps=(1,), found=True, points=PackedPoints.from_xyz_rgb(xyz),
                     stages=())  # fmt: skip


def test_other_messages_with_one_array_pack_too():
    pipe = _pipe(500)
    assert codec.decode(codec.pack(pipe), PipeCloud) == pipe
    with pytest.raises(TypeError, match="no single packed array"):
        codec.pack(ReachReport(vehicle="a", candidates_seq=0, T_world_vehicle=Pose.identity(), hull=(), arms=()))
    with pytest.raises(codec.UnknownSchema, match="travels as JSON only"):
        codec.decode(codec.pack(pipe), AgentState)


@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 9),
    st.integers(1, 9),
    st.binary(min_size=0, max_size=9 * 9 * 12),
    st.text(max_size=12),
)
def test_any_cloud_round_trips_bit_exact(w, h, noise, frame):
    n = w * h
    raw = (noise * (n * 12 // max(len(noise), 1) + 1))[: n * 12] if noise else bytes(n * 12)
    xyz = np.frombuffer(raw, "<f4").reshape(n, 3)  # any bit pattern, NaN and inf included
    base = camera_cloud(0, w, h)
    cloud = base.model_copy(update={"frame_id": frame or "f", "points": PackedPoints.from_xyz_rgb(xyz)})
    cloud = CameraCloud.model_validate(cloud.model_dump())
    back = codec.decode(codec.pack(cloud), CameraCloud)
    assert _raw(back) == _raw(cloud) and back.frame_id == cloud.frame_id


# ------------------------------------------------------------------------------------------- malformed


def _good() -> tuple[CameraCloud, bytes]:
    cloud = camera_cloud(5, 4, 3)
    return cloud, codec.pack(cloud)


def _both(payload: bytes, error: type[codec.DecodeError], match: str) -> None:
    """The cheap screen on arrival and the decode say the same, with the same type."""
    problem = codec.screen(payload, PACKED, CameraCloud)
    if error in (codec.BadMagic, codec.TruncatedPayload) or (error is codec.BadHeader and "length" in match):
        assert isinstance(problem, error), problem
        assert re.search(match, str(problem)), problem
    with pytest.raises(error, match=match):
        codec.decode(payload, PACKED)
    with pytest.raises(error, match=match):
        codec.decode(payload, CameraCloud, encoding=PACKED)


@pytest.mark.parametrize("cut", [1, 15, 16, 100, -1, -16])
def test_a_truncated_payload_is_named(cut):
    _, payload = _good()
    short = payload[:cut]
    if len(short) < 16:
        _both(short, codec.TruncatedPayload, "shorter than its 16-byte prefix")
    else:
        _both(short, codec.TruncatedPayload, rf"holds {len(short)} bytes, its prefix says 16 \+ \d+ \(header\)")


def test_a_payload_longer_than_its_lengths_is_named():
    _, payload = _good()
    _both(payload + b"\0" * 16, codec.TruncatedPayload, r"its prefix says")


def test_header_and_array_lengths_that_do_not_match_the_payload_are_named():
    _, payload = _good()
    magic, h, a = packed.PREFIX.unpack_from(payload)
    _both(packed.PREFIX.pack(magic, h, a + 16) + payload[16:], codec.TruncatedPayload, rf"\+ {a + 16} \(array\)")
    _both(packed.PREFIX.pack(magic, h + 8, a - 8) + payload[16:], codec.BadHeader, "not UTF-8 JSON|not a")
    _both(packed.PREFIX.pack(magic, 0, a + h) + payload[16:], codec.BadHeader, "header length 0")


def test_wrong_magic_is_named():
    _, payload = _good()
    _both(b"\x89TGX" + payload[4:], codec.BadMagic, "packed magic")
    _both(codec.encode(camera_cloud(5, 4, 3)), codec.BadMagic, "packed magic")  # JSON sent as packed


def test_packed_bytes_sent_as_json_are_not_json():
    _, payload = _good()
    assert isinstance(codec.screen(payload, JSON, CameraCloud), codec.NotJson)
    with pytest.raises(codec.NotJson):
        codec.decode(payload, JSON)


def test_an_array_that_does_not_fit_the_header_is_named():
    _, payload = _good()
    header, array = _parts(payload)
    _both(_with_header(header, array[:-16]), codec.ValidationFailed, "organised cloud of 4x3 needs 12 points, got 11")
    _both(_with_header(header, array[:-3]), codec.BadArray, "not a multiple of point_stride 16")


def test_a_header_that_is_not_the_named_schema_is_named():
    _, payload = _good()
    header, array = _parts(payload)
    obj = json.loads(header)
    _both(_with_header(b"{not json", array), codec.BadHeader, "not UTF-8 JSON")
    _both(_with_header(b"[1, 2]" + b" " * 2, array), codec.BadHeader, "does not start with a JSON object")
    other = json.dumps({k: v for k, v in obj.items() if k != "points"}).encode()
    _both(_with_header(other, array), codec.BadHeader, "'points' is not an array header with empty data")
    inline = dict(obj, points={**obj["points"], "data": "AAAA"})
    _both(_with_header(json.dumps(inline).encode(), array), codec.BadHeader, "not an array header with empty data")
    extra = json.dumps(dict(obj, colour="yellow")).encode()
    _both(_with_header(extra, array), codec.ValidationFailed, "colour: extra field")
    wrong = json.dumps(dict(obj, schema_version=9)).encode()
    _both(_with_header(wrong, array), codec.VersionMismatch, "schema_version 9")
    pipe_header = json.loads(_parts(codec.pack(_pipe()))[0])
    _both(_with_header(json.dumps(pipe_header).encode(), array), codec.ValidationFailed, "missing field")


def test_nan_where_forbidden_is_named():
    _, payload = _good()
    header, array = _parts(payload)
    for literal in (b"NaN", b"Infinity", b"-Infinity"):
        bad = re.sub(rb'"fx":[0-9.e+-]+', b'"fx":' + literal, header)
        assert bad != header
        _both(_with_header(bad, array), codec.NonFinite, "non-finite literal")
    # NaN inside the records is a missing point of an organised cloud: allowed there
    xyz = np.full((12, 3), np.nan, np.float32)
    cloud = camera_cloud(5, 4, 3).model_copy(update={"points": PackedPoints.from_xyz_rgb(xyz)})
    assert np.isnan(codec.decode(codec.pack(cloud), CameraCloud).points.xyz32()).all()
    # ... and not where a found pipe needs finite points
    pipe = _pipe().model_copy(update={"points": PackedPoints.from_xyz_rgb(np.full((4, 3), np.nan))})
    with pytest.raises(codec.ValidationFailed, match="none of its 4 points is finite"):
        codec.decode(codec.pack(pipe), PipeCloud)


def test_an_unknown_schema_or_version_in_a_packed_encoding_is_named():
    _, payload = _good()
    assert isinstance(codec.screen(payload, "application/x-twingrasp-packed;Nope/1", None), codec.UnknownSchema)
    bad = codec.screen(payload, "application/x-twingrasp-packed;CameraCloud/7", None)
    assert isinstance(bad, codec.VersionMismatch)
    wrong_key = codec.screen(payload, codec.packed_encoding_of(PipeCloud), CameraCloud)
    assert isinstance(wrong_key, codec.UnknownSchema) and "this key carries CameraCloud" in str(wrong_key)


def test_the_prefix_layout_is_what_the_module_says():
    _, payload = _good()
    magic, h, a = struct.unpack_from("<4sIQ", payload)
    assert magic == b"\x89TGP" and a == 12 * 16 and len(payload) == 16 + h + a
    assert PlanRequest.WIRE == "json"  # only the camera clouds are sent packed today


def test_an_old_json_recording_still_decodes():
    """recordings/short_pipe.mcap was written when the clouds travelled as JSON (clean.mcap was made again since,
    with packed clouds): its clouds decode by their encoding."""
    from pathlib import Path

    from services import mcapfile

    path = Path(__file__).resolve().parents[1] / "recordings" / "short_pipe.mcap"
    clouds = [m for m in mcapfile.read_messages(path) if m.schema == "CameraCloud" and not m.rejected]
    assert clouds and all(m.zenoh_encoding == JSON for m in clouds)
    first = codec.decode(clouds[0].data, CameraCloud, encoding=clouds[0].zenoh_encoding)
    assert first.points.count == first.intrinsics.width * first.intrinsics.height
    assert codec.encode(first) == clouds[0].data  # the JSON this build writes is the JSON it read
    assert codec.decode(codec.pack(first), CameraCloud) == first
    (cam,) = {c["message_encoding"] for c in mcapfile.info(path)["channels"] if c["schema"] == "CameraCloud"}
    assert cam == "json"


def test_a_found_pipe_needs_one_finite_point_wherever_it_is():
    xyz = np.full((5, 3), np.nan)
    assert not PackedPoints.from_xyz_rgb(xyz).has_finite_xyz()
    xyz[3] = (1.0, 2.0, 3.0)  # the first point is a hole; a later one is not
    assert PackedPoints.from_xyz_rgb(xyz).has_finite_xyz()
    xyz[3, 2] = np.inf  # a point is finite only in all three coordinates
    assert not PackedPoints.from_xyz_rgb(xyz).has_finite_xyz()
    assert not PackedPoints.from_xyz_rgb(np.zeros((0, 3))).has_finite_xyz()
    pipe = _pipe().model_copy(update={"points": PackedPoints.from_xyz_rgb(np.array([[np.nan, 0, 0], [0, 0, 1.0]]))})
    assert codec.decode(codec.pack(pipe), PipeCloud).found
