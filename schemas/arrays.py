"""Packed point arrays in Foxglove's PointCloud layout: the records' bytes, standard-alphabet base64 in JSON.

A record of ``point_stride`` bytes per point; each field names its byte offset and numeric type
(the numbering of ``foxglove.NumericType``). All values are little-endian. In Python ``data`` holds the raw
record bytes (``bytes``, or a read-only ``memoryview`` of a received payload: the packed wire format hands the
array over without a copy, see :mod:`schemas.codec`). In JSON it is a string of standard base64: pydantic's own
base64 type uses the URL-safe alphabet, so the data is encoded and decoded here with pybase64 (the same alphabet
and strictness as :mod:`base64`, about 7x faster on a 6.6 MB camera cloud; see benchmarks/RESULTS.md). A model
views its bytes as numpy records once and keeps the read-only view.
"""

from __future__ import annotations

import binascii
from collections.abc import Callable, Mapping
from enum import IntEnum
from functools import lru_cache
from typing import Annotated, Generic, TypeVar

import numpy as np
import pybase64
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainSerializer,
    PlainValidator,
    PrivateAttr,
    WithJsonSchema,
    model_validator,
)

from schemas.ints import U63

C = TypeVar("C")


class NumericType(IntEnum):
    """foxglove.NumericType."""

    UINT8 = 1
    INT8 = 2
    UINT16 = 3
    INT16 = 4
    UINT32 = 5
    INT32 = 6
    FLOAT32 = 7
    FLOAT64 = 8


_DTYPES: dict[NumericType, str] = {
    NumericType.UINT8: "<u1",
    NumericType.INT8: "<i1",
    NumericType.UINT16: "<u2",
    NumericType.INT16: "<i2",
    NumericType.UINT32: "<u4",
    NumericType.INT32: "<i4",
    NumericType.FLOAT32: "<f4",
    NumericType.FLOAT64: "<f8",
}


class PackedField(BaseModel):
    """One field of a packed point record (foxglove.PackedElementField)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field(description="field name, e.g. 'x', 'red'")
    offset: U63 = Field(ge=0, description="byte offset of the field inside a record [bytes]")
    type: NumericType = Field(description="numeric type (foxglove.NumericType numbering)")


class _DecodeCache:
    """The decoded records of one model's data; not part of the model's value (any two compare equal)."""

    __slots__ = ("records", "source")

    def __init__(self) -> None:
        self.records: np.ndarray | None = None
        self.source: tuple[object, ...] = ()  # (data, fields, stride) decoded; a copy may change them

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _DecodeCache)

    __hash__ = None  # type: ignore[assignment]


def _record_dtype(fields: tuple[PackedField, ...], stride: int) -> np.dtype:
    """The numpy dtype of a record layout (a message stream repeats its layout: built once per layout)."""
    return _layout_dtype(tuple((f.name, f.offset, int(f.type)) for f in fields), stride)


@lru_cache(maxsize=64)
def _layout_dtype(layout: tuple[tuple[str, int, int], ...], stride: int) -> np.dtype:
    # Keyed on plain tuples: hashing and comparing the field models themselves costs more than the dtype.
    return np.dtype(
        {
            "names": [name for name, _, _ in layout],
            "formats": [_DTYPES[NumericType(kind)] for _, _, kind in layout],
            "offsets": [offset for _, offset, _ in layout],
            "itemsize": stride,
        }
    )


def _record_bytes(value: object) -> bytes | memoryview:
    """Raw record bytes from base64 text (JSON, or a caller holding text) or from a bytes-like object."""
    if isinstance(value, str):
        if len(value) % 4:
            raise ValueError(f"array data is not base64: length {len(value)} is not a multiple of 4")
        try:
            return pybase64.b64decode(value, validate=True)
        except (binascii.Error, ValueError) as exc:
            raise ValueError(f"array data is not standard base64: {exc}") from None
    if isinstance(value, bytes):
        return value
    if isinstance(value, memoryview) and value.c_contiguous:  # kept, not copied: its owner must not change it
        view = value.cast("B") if value.format != "B" or value.ndim != 1 else value
        return view.toreadonly()
    if isinstance(value, (bytearray, memoryview)):
        return bytes(value)
    raise ValueError(f"array data must be bytes or standard base64 text, not {type(value).__name__}")


def _base64_text(data: bytes | memoryview) -> str:
    return pybase64.b64encode_as_string(data)


RecordBytes = Annotated[
    bytes | memoryview,
    PlainValidator(_record_bytes),
    PlainSerializer(_base64_text, return_type=str),
    WithJsonSchema({"type": "string", "contentEncoding": "base64"}),
]
"""Raw little-endian records in Python; standard base64 text in JSON (and in ``model_dump``)."""


class ColumnsCache(Generic[C]):
    """The decoded columns of a packed array, kept beside its model; not part of the model's value (any two
    compare equal). ``get`` decodes again only when the model's ``data`` is another object."""

    __slots__ = ("arrays", "source")

    def __init__(self) -> None:
        self.arrays: C | None = None
        self.source: object = None  # the data decoded

    def get(self, data: object, decode: Callable[[], C]) -> C:
        if self.arrays is None or self.source is not data:
            self.arrays, self.source = decode(), data
        return self.arrays

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ColumnsCache)

    __hash__ = None  # type: ignore[assignment]


def check_field_types(what: str, have: Mapping[str, NumericType], required: Mapping[str, NumericType]) -> None:
    """ValueError naming the fields of ``required`` that ``have`` lacks, or holds with another type."""
    missing = [n for n in required if n not in have]
    if missing:
        raise ValueError(f"{what} records lack the fields {missing}")
    wrong = [f"{n} is {have[n].name}, not {t.name}" for n, t in required.items() if have[n] != t]
    if wrong:
        raise ValueError(f"{what} record fields of the wrong type: {'; '.join(wrong)}")


def xyz_view(records: np.ndarray) -> np.ndarray | None:
    """(N, 3) float32 read view of a structured array's x, y, z when they are consecutive little-endian float32
    fields (the camera clouds' layout; a subset taken with ``np.take(records, idx)`` keeps it), else None."""
    fields: dict[str, tuple[np.dtype, int]] = dict(records.dtype.fields or {})  # type: ignore[arg-type]
    try:
        (tx, ox), (ty, oy), (tz, oz) = (fields[n][:2] for n in ("x", "y", "z"))
    except KeyError:
        return None
    f4 = np.dtype("<f4")
    if not (tx == ty == tz == f4 and oy == ox + 4 and oz == ox + 8 and records.ndim == 1):
        return None
    return np.ndarray((records.shape[0], 3), f4, records.data, ox, (records.dtype.itemsize, 4))


class PackedPoints(BaseModel):
    """Points as little-endian packed records: raw bytes in ``data``, standard base64 in JSON."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    point_stride: U63 = Field(gt=0, description="bytes per point record [bytes]")
    fields: tuple[PackedField, ...] = Field(description="layout of one record")
    data: RecordBytes = Field(repr=False, description="count * point_stride bytes of records; standard base64 in JSON")
    _decoded: _DecodeCache = PrivateAttr(default_factory=_DecodeCache)

    @model_validator(mode="after")
    def _check_layout(self) -> PackedPoints:
        for f in self.fields:
            end = f.offset + np.dtype(_DTYPES[f.type]).itemsize
            if end > self.point_stride:
                raise ValueError(f"field {f.name!r} ends at byte {end}, past point_stride {self.point_stride}")
        nbytes = len(self.data)
        if nbytes % self.point_stride:
            raise ValueError(f"array data holds {nbytes} bytes, not a multiple of point_stride {self.point_stride}")
        return self

    @property
    def count(self) -> int:
        return len(self.data) // self.point_stride

    @property
    def nbytes(self) -> int:
        return len(self.data)

    def base64(self) -> str:
        """The records as standard base64 text (what JSON carries; Foxglove's PointCloud ``data``)."""
        return _base64_text(self.data)

    def field_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    def to_records(self) -> np.ndarray:
        """A structured numpy array, one record per point (a read-only view of ``data``, made once)."""
        cache = self._decoded
        if (
            cache.records is not None
            and cache.source[0] is self.data
            and cache.source[1:] == (self.fields, self.point_stride)
        ):
            return cache.records
        records = np.frombuffer(self.data, dtype=_record_dtype(self.fields, self.point_stride))
        records.flags.writeable = False
        cache.records, cache.source = records, (self.data, self.fields, self.point_stride)
        return records

    def _records_with(self, names: tuple[str, ...] | str) -> np.ndarray:
        """The records, with a KeyError naming the fields of ``names`` they lack."""
        rec = self.to_records()
        have = rec.dtype.names or ()
        missing = [n for n in names if n not in have]
        if missing:
            raise KeyError(f"packed points have no field(s) {missing}; fields are {list(have)}")
        return rec

    def column(self, *names: str, dtype: type = np.float64) -> np.ndarray:
        """(N, len(names)) array of the named fields, cast to ``dtype``."""
        rec = self._records_with(names)
        # each field cast straight into its column: 0.4 ms for 307k points where a cast per field and a stack
        # took 5.9 ms (benchmarks/RESULTS.md)
        out: np.ndarray = np.empty((rec.shape[0], len(names)), dtype=dtype)
        for k, name in enumerate(names):
            out[:, k] = rec[name]
        return out

    def xyz(self) -> np.ndarray:
        """(N, 3) float64 positions."""
        return self.column("x", "y", "z")

    def has_finite_xyz(self) -> bool:
        """Whether any point has finite x, y and z: the first point decides when it has them (the usual case),
        else every point is looked at. KeyError when a coordinate field is missing."""
        rec = self._records_with("xyz")
        if rec.shape[0] == 0:
            return False
        cols = [rec[n] for n in "xyz"]
        if all(np.isfinite(c[0]) for c in cols):
            return True
        return bool(np.logical_and.reduce([np.isfinite(c) for c in cols]).any())

    def xyz32(self) -> np.ndarray:
        """(N, 3) float32 positions as stored: a read-only strided view of the decoded bytes when x, y, z are
        consecutive float32 fields (the camera clouds' layout), else a float32 copy."""
        view = xyz_view(self.to_records())
        return view if view is not None else self.column("x", "y", "z", dtype=np.float32)

    def rgb(self) -> np.ndarray | None:
        """(N, 3) uint8 colours, or None when the cloud has none."""
        if not {"red", "green", "blue"} <= set(self.field_names()):
            return None
        return self.column("red", "green", "blue", dtype=np.uint8)

    @classmethod
    def of_records(cls, records: np.ndarray) -> PackedPoints:
        """Pack a numpy structured array (fields of the numeric types above, little-endian, any layout)."""
        names = records.dtype.names or ()
        fields = []
        for name in names:
            dt, offset = records.dtype.fields[name][:2]  # type: ignore[index]
            kind = next((t for t, code in _DTYPES.items() if np.dtype(code) == dt.newbyteorder("<")), None)
            if kind is None or dt.shape:
                raise ValueError(f"field {name!r} has dtype {dt}, which packed points cannot carry")
            fields.append(PackedField(name=name, offset=offset, type=kind))
        le = records.astype(records.dtype.newbyteorder("<"), copy=False)
        return cls(point_stride=records.dtype.itemsize, fields=tuple(fields), data=np.ascontiguousarray(le).tobytes())

    @classmethod
    def from_xyz_rgb(cls, xyz: np.ndarray, rgb: np.ndarray | None = None) -> PackedPoints:
        """Pack (N, 3) positions (stored float32) and optional (N, 3) uint8 colours."""
        xyz = np.asarray(xyz, dtype="<f4").reshape(-1, 3)
        fields = [
            PackedField(name="x", offset=0, type=NumericType.FLOAT32),
            PackedField(name="y", offset=4, type=NumericType.FLOAT32),
            PackedField(name="z", offset=8, type=NumericType.FLOAT32),
        ]
        if rgb is None:
            buf = np.ascontiguousarray(xyz).tobytes()
            stride = 12
        else:
            rgb = np.asarray(rgb).reshape(-1, 3)
            if rgb.shape[0] != xyz.shape[0]:
                raise ValueError(f"{xyz.shape[0]} positions but {rgb.shape[0]} colours")
            stride = 16
            rec = np.zeros(xyz.shape[0], dtype=[("xyz", "<f4", 3), ("rgba", "u1", 4)])
            rec["xyz"] = xyz
            rec["rgba"][:, :3] = rgb.astype(np.uint8)
            rec["rgba"][:, 3] = 255
            buf = rec.tobytes()
            fields += [
                PackedField(name="red", offset=12, type=NumericType.UINT8),
                PackedField(name="green", offset=13, type=NumericType.UINT8),
                PackedField(name="blue", offset=14, type=NumericType.UINT8),
                PackedField(name="alpha", offset=15, type=NumericType.UINT8),
            ]
        return cls(point_stride=stride, fields=tuple(fields), data=buf)
