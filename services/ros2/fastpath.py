"""Whole-word copies for the one layout both sides use most: 16-byte points, x, y, z float32 at 0, 4, 8, little
endian, and the colour in the last 4 bytes. twingrasp's CameraCloud keeps red, green, blue, alpha there (bytes
12..15), a PointCloud2 ``rgb`` field 0x00RRGGBB (blue first). Moving whole 32-bit words is about ten times
faster than numpy's strided byte copies of the general path (benchmarks/RESULTS.md, issue 11); the tests check
that both paths give the same clouds.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from schemas.arrays import PackedPoints
from services.ros2.errors import BadPointCloud

_XYZ = (("x", 0), ("y", 4), ("z", 8))
_TWINGRASP_COLOURS = (("red", 12), ("green", 13), ("blue", 14), ("alpha", 15))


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


def twingrasp_of_pcl_rgb(word: np.ndarray) -> np.ndarray:
    """0x??RRGGBB -> bytes r, g, b, 255 (alpha opaque)."""
    return ((word >> 16) & 0xFF) | (word & 0xFF00) | ((word & 0xFF) << 16) | np.uint32(0xFF000000)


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
    """twingrasp's packed points of a standard PointCloud2 (see ``is_standard``); non-finite points become NaN."""
    data = np.asarray(cloud.data, dtype=np.uint8).reshape(-1)
    n = int(cloud.width) * int(cloud.height)
    if data.size != 16 * n:
        raise BadPointCloud(
            f"data holds {data.size} bytes, height {cloud.height} x row_step {cloud.row_step} needs {16 * n}"
        )
    words = data.view("<u4").reshape(n, 4).copy()
    inf = np.isinf(words.view("<f4"))  # on the whole contiguous array: a strided (N, 3) reduction is 30x slower
    rows = inf[:, 0] | inf[:, 1] | inf[:, 2]
    if rows.any():  # NaN stays NaN; an infinite coordinate makes its point missing
        words[rows, :3] = np.array([np.nan] * 3, dtype="<f4").view("<u4")
    words[:, 3] = twingrasp_of_pcl_rgb(np.ascontiguousarray(words[:, 3]))
    template = PackedPoints.from_xyz_rgb(np.zeros((0, 3)), np.zeros((0, 3), np.uint8))
    return PackedPoints(point_stride=16, fields=template.fields, data=words.data)  # words is ours: no copy
