"""PointCloud2 in any layout -> arrays, and twingrasp clouds -> PointCloud2 (pure, no bus)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from factories import camera_cloud
from hypothesis import given, settings
from hypothesis import strategies as st
from ros2_peer import decode_independently, pointcloud2

from services.ros2 import convert, fastpath, pointcloud, rostypes
from services.ros2.errors import BadPointCloud


def _cloud(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    xyz = rng.normal(0, 2, (n, 3))
    xyz[rng.random(n) < 0.2] = np.nan
    return xyz, rng.integers(0, 256, (n, 3), dtype=np.uint8)


def _through_cdr(msg: object) -> object:
    return rostypes.deserialize(rostypes.serialize(msg, rostypes.POINTCLOUD2), rostypes.POINTCLOUD2)


@settings(max_examples=60, deadline=None)
@given(
    width=st.integers(1, 40),
    height=st.integers(1, 6),
    xyz_type=st.sampled_from(["f4", "f8"]),
    colour=st.sampled_from(["packed", "packed_u32", "separate", "float", "none"]),
    big_endian=st.booleans(),
    pad=st.sampled_from([0, 4, 9]),
    row_pad=st.sampled_from([0, 3]),
    seed=st.integers(0, 1000),
)
def test_any_layout_decodes_to_the_points_and_colours_it_was_made_of(width, height, xyz_type, colour, big_endian,
                                                                      pad, row_pad, seed):  # fmt: skip
    xyz, rgb = _cloud(width * height, seed)
    msg = pointcloud2(xyz, rgb, width=width, height=height, frame_id="cam", stamp_ns=123_456_789_012,
                      xyz_type=xyz_type, colour=colour, big_endian=big_endian, pad=pad, row_pad=row_pad)  # fmt: skip
    got = pointcloud.decode(_through_cdr(msg))
    assert (got.width, got.height, got.frame_id, got.stamp_ns) == (width, height, "cam", 123_456_789_012)
    ok = np.isfinite(xyz).all(axis=1)
    np.testing.assert_array_equal(np.isnan(got.xyz).all(axis=1), ~ok)
    np.testing.assert_array_equal(got.xyz[ok], xyz[ok].astype(np.float32))
    if colour == "none":
        assert got.rgb is None
    else:
        assert got.rgb is not None
        np.testing.assert_array_equal(got.rgb, rgb)


def test_encode_is_xyz_float32_and_packed_rgb_and_reads_back():
    xyz, rgb = _cloud(12, 1)
    msg = pointcloud.encode(xyz, rgb, width=4, height=3, frame_id="alpha/camera", stamp_ns=5)
    layout = [(f.name, f.offset, f.datatype) for f in msg.fields]
    assert layout == [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("rgb", 12, 7)]
    assert (msg.point_step, msg.row_step, msg.is_bigendian, msg.is_dense) == (16, 64, False, False)
    back = pointcloud.decode(_through_cdr(msg))
    np.testing.assert_array_equal(back.rgb, rgb)
    # the independent decoder reads the same bytes
    dec = decode_independently(rostypes.POINTCLOUD2, rostypes.serialize(msg, rostypes.POINTCLOUD2))
    assert (dec.width, dec.height, dec.point_step, dec.header.frame_id) == (4, 3, 16, "alpha/camera")
    assert bytes(dec.data) == msg.data.tobytes()
    packed = np.frombuffer(bytes(dec.data), dtype="<u4").reshape(12, 4)[:, 3]
    np.testing.assert_array_equal((packed >> 16) & 0xFF, rgb[:, 0])


def test_camera_cloud_fast_path_matches_the_general_columns():
    c = camera_cloud(3, width=32, height=24)
    msg = convert.camera_cloud(c)
    back = pointcloud.decode(_through_cdr(msg))
    xyz = c.points.xyz().astype(np.float32)
    ok = np.isfinite(xyz).all(axis=1)
    np.testing.assert_array_equal(back.xyz[ok], xyz[ok])
    np.testing.assert_array_equal(back.rgb, c.points.rgb())
    assert (back.width, back.height, back.frame_id, back.stamp_ns) == (32, 24, "alpha/camera", c.stamp)


def _good(**change: object) -> object:
    xyz, rgb = _cloud(6, 2)
    msg = pointcloud2(xyz, rgb, width=3, height=2, frame_id="cam", stamp_ns=1)
    return dataclasses.replace(msg, **change)  # type: ignore[type-var]


def _field(name: str, offset: int, datatype: int, count: int = 1) -> object:
    return rostypes.msg("sensor_msgs/msg/PointField")(name=name, offset=offset, datatype=datatype, count=count)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"data": np.zeros(10, np.uint8)}, "data holds 10 bytes, height 2 x row_step 48 needs 96"),
        ({"row_step": 20}, "row_step 20 is less than width 3 x point_step 16 = 48"),
        ({"point_step": 0}, "point_step is 0"),
        ({"point_step": 10, "row_step": 30}, "field 'z' .* ends at byte 12, past point_step 10"),
        ({"fields": [_field("x", 0, 7), _field("y", 4, 7)]}, r"no field\(s\) \['z'\]"),
        ({"fields": [_field("x", 0, 7), _field("y", 4, 7), _field("z", 8, 9)]}, "datatype 9"),
        ({"fields": [_field("x", 0, 7), _field("y", 4, 7), _field("z", 8, 7, 2)]}, "'z' has count 2"),
        ({"fields": [_field("x", 0, 7), _field("x", 4, 7), _field("z", 8, 7)]}, "'x' appears twice"),
        ({"fields": [_field("x", 0, 7), _field("y", 4, 7), _field("z", 8, 7), _field("rgb", 12, 1)]},
         "packed colour field of 1 bytes"),
        ({"width": 100_000, "height": 100_000}, "more than"),
    ],
)
def test_inconsistent_clouds_are_refused_with_the_numbers(change, message):
    with pytest.raises(BadPointCloud, match=message):
        pointcloud.decode(_good(**change))


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 300), seed=st.integers(0, 1000), with_inf=st.booleans())
def test_the_word_fast_paths_give_what_the_general_paths_give(n, seed, with_inf):
    from schemas.arrays import PackedPoints
    from services.ros2 import fastpath

    xyz, rgb = _cloud(n, seed)
    if with_inf:
        xyz[0] = [np.inf, 0.0, 1.0]
    points = PackedPoints.from_xyz_rgb(xyz, rgb)
    words = fastpath.camera_words(points)
    assert words is not None
    fast = fastpath.pointcloud2_data(words)
    general = pointcloud.encode(xyz, rgb, width=n, height=1, frame_id="f", stamp_ns=0).data
    assert fast.tobytes() == general.tobytes()
    # and back: a standard PointCloud2 -> twingrasp points, equal to the general decode's
    msg = _through_cdr(pointcloud2(xyz, rgb, width=n, height=1, frame_id="f", stamp_ns=0))
    assert fastpath.is_standard(msg)
    back = fastpath.packed_points(msg)
    slow = pointcloud.decode(msg)
    np.testing.assert_array_equal(back.xyz(), slow.xyz.astype(np.float64))
    np.testing.assert_array_equal(back.rgb(), slow.rgb)
    assert back.fields == fastpath.ROS_FIELDS
    # a cloud that came from ROS goes back with the bytes it came with
    cloud = camera_cloud(0, width=n, height=1)
    again = convert.camera_cloud(cloud.model_copy(update={"points": back}))
    assert bytes(again.data) == bytes(msg.data) or with_inf  # an infinite coordinate came back NaN
    assert not fastpath.is_standard(_through_cdr(pointcloud2(xyz, rgb, width=n, height=1, frame_id="f", stamp_ns=0,
                                                             big_endian=True)))  # fmt: skip
    assert fastpath.camera_words(PackedPoints.from_xyz_rgb(xyz)) is None


def test_a_standard_cloud_becomes_twingrasp_points_without_a_copy_of_its_bytes():
    xyz = np.arange(12, dtype=np.float32).reshape(4, 3)
    rgb = np.arange(12, dtype=np.uint8).reshape(4, 3)
    msg = _through_cdr(pointcloud2(xyz, rgb, width=4, height=1, frame_id="f", stamp_ns=0))
    back = fastpath.packed_points(msg)
    assert isinstance(back.data, memoryview)
    assert np.shares_memory(np.frombuffer(back.data, np.uint8), msg.data)
    assert np.array_equal(back.xyz32(), xyz) and np.array_equal(back.rgb(), rgb)


def test_an_infinite_coordinate_from_ros_becomes_a_missing_point_and_the_message_is_left_alone():
    xyz = np.arange(12, dtype=np.float32).reshape(4, 3)
    xyz[2, 1] = -np.inf
    rgb = np.full((4, 3), 200, np.uint8)
    msg = _through_cdr(pointcloud2(xyz, rgb, width=4, height=1, frame_id="f", stamp_ns=0))
    before = bytes(msg.data)
    back = fastpath.packed_points(msg)
    got = back.xyz32()
    assert np.isnan(got[2]).all() and np.isfinite(np.delete(got, 2, axis=0)).all()
    assert np.array_equal(back.rgb(), rgb) and bytes(msg.data) == before
