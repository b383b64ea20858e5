"""The one layout both sides use most, moved as whole 32-bit words: 16-byte points, x, y, z float32 at 0, 4, 8,
little endian, and the colour in the last 4 bytes. A CameraCloud made by twingrasp keeps red, green, blue,
alpha there (bytes 12..15); a standard PointCloud2 an ``rgb`` word 0x00RRGGBB (bytes blue, green, red). A cloud
from ROS keeps its bytes as they came, its packed fields naming PointCloud2's layout, and goes back to ROS as
it is; twingrasp's own clouds go to ROS with their colour words swapped. Whole words are about ten times faster
than numpy's strided byte copies of the general path (benchmarks/RESULTS.md, issue 11); the tests check that
both paths give the same clouds.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from schemas.arrays import NumericType, PackedField, PackedPoints
from services.ros2.errors import BadPointCloud

_XYZ = (("x", 0), ("y", 4), ("z", 8))
_TWINGRASP_COLOURS = (("red", 12), ("green", 13), ("blue", 14), ("alpha", 15))
# a standard PointCloud2's point as twingrasp's packed fields: the little-endian word 0x00RRGGBB is the bytes
# blue, green, red, (unused)
ROS_FIELDS = (
    *(PackedField(name=n, offset=o, type=NumericType.FLOAT32) for n, o in _XYZ),
    *(PackedField(name=n, offset=o, type=NumericType.UINT8) for n, o in (("blue", 12), ("green", 13), ("red", 14))),
)


def camera_words(points: PackedPoints) -> np.ndarray | None:
    """(N, 4) uint32 view of a cloud packed by ``PackedPoints.from_xyz_rgb`` with colours, else None."""
    if points.point_stride != 16 or len(points.fields) != 7:
        return None
    layout = tuple((f.name, f.offset, f.type.name) for f in points.fields)
    want = tuple((n, o, "FLOAT32") for n, o in _XYZ) + tuple((n, o, "UINT8") for n, o in _TWINGRASP_COLOURS)
    if layout != want:
        return None
    rec = points.to_records()
    return rec.view(np.uint8).reshape(-1).view("<u4").reshape(rec.size, 4)


def pcl_rgb_of_twingrasp(word: np.ndarray) -> np.ndarray:
    """bytes r, g, b, a (little-endian word) -> 0x00RRGGBB."""
    return ((word & 0xFF) << 16) | (word & 0xFF00) | ((word >> 16) & 0xFF)


def pointcloud2_data(words: np.ndarray) -> np.ndarray:
    """PointCloud2 bytes (x, y, z float32, rgb packed) of twingrasp's (N, 4) words."""
    out = words.copy()
    out[:, 3] = pcl_rgb_of_twingrasp(np.ascontiguousarray(words[:, 3]))  # strided word ops are ~6x slower
    return out.reshape(-1).view(np.uint8)


def is_standard(cloud: Any) -> bool:
    """A little-endian PointCloud2 of 16-byte points, x, y, z float32 at 0, 4, 8, ``rgb`` at 12, no row padding."""
    if cloud.is_bigendian or cloud.point_step != 16 or cloud.row_step != 16 * cloud.width:
        return False
    layout = {(f.name, f.offset, f.datatype, max(f.count, 1)) for f in cloud.fields}
    want = {("x", 0, 7, 1), ("y", 4, 7, 1), ("z", 8, 7, 1)}
    return want <= layout and ({("rgb", 12, 7, 1)} <= layout or {("rgb", 12, 6, 1)} <= layout) and len(layout) == 4


def packed_points(cloud: Any) -> PackedPoints:
    """twingrasp's packed points of a standard PointCloud2 (see ``is_standard``), its bytes as they came: the
    fields name PointCloud2's layout (``ROS_FIELDS``); an infinite coordinate makes its point missing (NaN)."""
    data = np.asarray(cloud.data, dtype=np.uint8).reshape(-1)
    n = int(cloud.width) * int(cloud.height)
    if data.size != 16 * n:
        raise BadPointCloud(
            f"data holds {data.size} bytes, height {cloud.height} x row_step {cloud.row_step} needs {16 * n}"
        )
    floats = data.view("<f4").reshape(n, 4)
    if np.isinf(floats).any():  # whole contiguous array first (a strided (N, 3) test is 30x slower); rare
        inf = np.isinf(floats)
        rows = inf[:, 0] | inf[:, 1] | inf[:, 2]
        if rows.any():
            floats = floats.copy()
            floats[rows, :3] = np.nan
            data = floats.reshape(-1).view(np.uint8)
    return PackedPoints(point_stride=16, fields=ROS_FIELDS, data=data.data)


def is_ros_layout(points: PackedPoints) -> bool:
    """Packed points whose records are a standard PointCloud2's (``ROS_FIELDS``, 16 bytes): they go back to ROS
    as they are."""
    return points.point_stride == 16 and points.fields == ROS_FIELDS
