"""sensor_msgs/PointCloud2 <-> arrays, for any field layout a camera driver may send.

Reading accepts x, y, z of any numeric type (float32 and float64 in practice), colours packed in one ``rgb`` or
``rgba`` field (float32 or uint32 holding 0x00RRGGBB, PCL's convention) or as separate ``r``, ``g``, ``b`` fields
(uint8, or floats in [0, 1]), big- or little-endian, organised (height > 1) or not, with row padding. A cloud
whose fields or sizes disagree raises BadPointCloud with the numbers. Writing makes the layout RViz and
Foxglove read best: x, y, z float32 and ``rgb`` packed as a float32, 16 bytes a point.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from services.ros2 import rostypes
from services.ros2.errors import BadPointCloud

# sensor_msgs/PointField datatypes
_KINDS = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
FLOAT32 = 7
MAX_POINTS = 50_000_000  # a cloud claiming more is refused before any allocation


@dataclass(frozen=True)
class CloudArrays:
    """A decoded cloud: (N, 3) float32 positions [m, frame_id] (NaN where no point), optional (N, 3) uint8
    colours, and its organisation (N = width * height, row-major)."""

    xyz: np.ndarray
    rgb: np.ndarray | None
    width: int
    height: int
    frame_id: str
    stamp_ns: int


def _field_dtype(cloud: Any) -> np.dtype:
    """A numpy record dtype of one point; checks every field against point_step."""
    step = int(cloud.point_step)
    if step <= 0:
        raise BadPointCloud(f"point_step is {step}")
    order = ">" if cloud.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in cloud.fields:
        if f.datatype not in _KINDS:
            raise BadPointCloud(f"field {f.name!r} has datatype {f.datatype}, not one of PointField's 1..8")
        count = max(int(f.count), 1)
        size = np.dtype(_KINDS[f.datatype]).itemsize * count
        if f.offset + size > step:
            raise BadPointCloud(
                f"field {f.name!r} (offset {f.offset}, {size} bytes) ends at byte {f.offset + size}, "
                f"past point_step {step}"
            )
        if f.name in names:
            raise BadPointCloud(f"field {f.name!r} appears twice")
        names.append(f.name)
        formats.append((order + _KINDS[f.datatype], (count,)) if count > 1 else order + _KINDS[f.datatype])
        offsets.append(int(f.offset))
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step})


def _records(cloud: Any) -> np.ndarray:
    """(height, width) records of the cloud, row padding skipped; every size checked first."""
    width, height = int(cloud.width), int(cloud.height)
    step, row_step = int(cloud.point_step), int(cloud.row_step)
    dtype = _field_dtype(cloud)
    if width * height > MAX_POINTS:
        raise BadPointCloud(f"{width}x{height} points is more than {MAX_POINTS}")
    if row_step < width * step:
        raise BadPointCloud(f"row_step {row_step} is less than width {width} x point_step {step} = {width * step}")
    data = np.asarray(cloud.data, dtype=np.uint8).reshape(-1)
    if data.size != row_step * height:
        raise BadPointCloud(
            f"data holds {data.size} bytes, height {height} x row_step {row_step} needs {row_step * height}"
        )
    if width * height == 0:
        return np.zeros((height, width), dtype=dtype)
    rows = data.reshape(height, row_step)[:, : width * step]
    return np.ascontiguousarray(rows).view(dtype).reshape(height, width)


def _packed_rgb(raw: np.ndarray, offset: int, size: int, big_endian: bool) -> np.ndarray:
    """(N, 3) uint8 of a field packing 0x00RRGGBB in 4 bytes (uint32, or the same bits in a float32), read from
    the (N, point_step) bytes: blue is the lowest byte."""
    if size != 4:
        raise BadPointCloud(f"packed colour field of {size} bytes; PCL's packing has 4")
    order = [offset + 1, offset + 2, offset + 3] if big_endian else [offset + 2, offset + 1, offset]
    return raw[:, order]


def _channel(rec: np.ndarray, name: str) -> np.ndarray:
    c = rec[name]
    if c.dtype.kind == "f":
        return np.clip(np.nan_to_num(c, nan=0.0) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return np.clip(c, 0, 255).astype(np.uint8)


def decode(cloud: Any) -> CloudArrays:
    """The positions and colours of a PointCloud2 (a typestore message); BadPointCloud when inconsistent."""
    rec = _records(cloud).reshape(-1)
    names = set(rec.dtype.names or ())
    missing = [n for n in "xyz" if n not in names]
    if missing:
        raise BadPointCloud(f"no field(s) {missing}; fields are {sorted(names)}")
    for n in "xyz":
        if rec.dtype[n].shape:
            raise BadPointCloud(f"field {n!r} has count {rec.dtype[n].shape[0]}, a coordinate has 1")
    xyz = np.empty((rec.size, 3), dtype=np.float32)
    for k, n in enumerate("xyz"):
        xyz[:, k] = rec[n]
    bad = ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        xyz[bad] = np.nan
    rgb = None
    packed = next((n for n in ("rgb", "rgba") if n in names), None)
    if packed is not None:
        offset, size = rec.dtype.fields[packed][1], rec.dtype[packed].itemsize  # type: ignore[index]
        raw = rec.view(np.uint8).reshape(rec.size, rec.dtype.itemsize)
        rgb = _packed_rgb(raw, offset, size, bool(cloud.is_bigendian))
    elif {"r", "g", "b"} <= names:
        rgb = np.stack([_channel(rec, n) for n in "rgb"], axis=-1)
    return CloudArrays(xyz, rgb, int(cloud.width), int(cloud.height), cloud.header.frame_id,
                       rostypes.ns_of(cloud.header.stamp))  # fmt: skip


def encode(xyz: np.ndarray, rgb: np.ndarray | None, *, width: int, height: int, frame_id: str, stamp_ns: int) -> Any:
    """A PointCloud2 (typestore message) of (N, 3) positions and optional (N, 3) uint8 colours: x, y, z float32
    and, with colours, ``rgb`` packed 0x00RRGGBB in a float32; 16 bytes a point, little endian."""
    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    if xyz.shape[0] != width * height:
        raise ValueError(f"{xyz.shape[0]} points for a {width}x{height} cloud")
    raw = np.zeros((xyz.shape[0], 16), dtype=np.uint8)
    raw[:, :12] = xyz.astype("<f4", copy=False).view(np.uint8).reshape(-1, 12)
    if rgb is not None:
        raw[:, 12:15] = np.asarray(rgb, dtype=np.uint8).reshape(-1, 3)[:, ::-1]  # blue in the lowest byte
    return message(raw.reshape(-1), rgb is not None, width=width, height=height, frame_id=frame_id, stamp_ns=stamp_ns,
                   dense=bool(np.isfinite(xyz).all()))  # fmt: skip


def message(data: np.ndarray, has_rgb: bool, *, width: int, height: int, frame_id: str, stamp_ns: int,
            dense: bool) -> Any:  # fmt: skip
    """The PointCloud2 of 16-byte points already laid out as ``encode`` lays them out."""
    Field = rostypes.msg("sensor_msgs/msg/PointField")
    fields = [Field(name=n, offset=4 * k, datatype=FLOAT32, count=1) for k, n in enumerate("xyz")]
    if has_rgb:
        fields.append(Field(name="rgb", offset=12, datatype=FLOAT32, count=1))
    return rostypes.msg(rostypes.POINTCLOUD2)(
        header=rostypes.header(stamp_ns, frame_id),
        height=height,
        width=width,
        fields=fields,
        is_bigendian=False,
        point_step=16,
        row_step=16 * width,
        data=data,
        is_dense=dense,
    )
