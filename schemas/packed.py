"""The packed wire format: a message's JSON with its bulk array left out, then the array's raw bytes.

    offset  size  what
    0       4     magic b"\x89TGP" (the first byte cannot start UTF-8 JSON, so no payload is read as both)
    4       4     H, the header's length [bytes], uint32 little-endian
    8       8     A, the array's length [bytes], uint64 little-endian
    16      H     header: UTF-8 JSON of the message, its bulk array's ``data`` the empty string, padded with
                  spaces so that the array starts at a multiple of 8
    16 + H  A     the array: ``point_stride``-byte little-endian records, as ``PackedPoints.data``

The payload is exactly 16 + H + A bytes. The bulk array is the model's one top-level field of type
``PackedPoints``; a model with none, or more than one, has no packed form. This module knows only the byte
layout; ``schemas.codec`` turns its problems into typed errors and the header into the model.
"""

from __future__ import annotations

import struct

from pydantic import BaseModel

from schemas.arrays import PackedPoints

MAGIC = b"\x89TGP"
PREFIX = struct.Struct("<4sIQ")
ALIGN = 8
MAX_HEADER = 1 << 20  # a header is a few hundred bytes; anything near this is not one


_BULK: dict[type[BaseModel], str | None] = {}


def bulk_field(model: type[BaseModel]) -> str | None:
    """The name of ``model``'s one top-level PackedPoints field, or None (found once per model)."""
    if model not in _BULK:
        names = [
            name
            for name, info in model.model_fields.items()
            if isinstance(info.annotation, type) and issubclass(info.annotation, PackedPoints)
        ]
        _BULK[model] = names[0] if len(names) == 1 else None
    return _BULK[model]


def join(header: bytes, array: bytes | memoryview) -> bytes:
    """The payload of a header (JSON, array data empty) and the array's bytes."""
    return b"".join((lead(header, len(array)), array))


def lead(header: bytes, n_array: int) -> bytes:
    """What comes before an array of ``n_array`` bytes in its payload: the prefix and the padded header (a writer
    that places the array itself, e.g. into shared memory, writes these bytes first)."""
    pad = -(PREFIX.size + len(header)) % ALIGN
    head = header + b" " * pad
    return PREFIX.pack(MAGIC, len(head), n_array) + head


def problem(payload: bytes | bytearray | memoryview) -> tuple[str, str] | None:
    """What is wrong with the payload's layout, as (kind, why) with kind one of "magic", "truncated", "header",
    "array"; None when the lengths add up. Reads the 16-byte prefix and one header byte only."""
    n = len(payload)
    if bytes(payload[:4]) != MAGIC[: min(n, 4)]:
        return "magic", f"payload does not start with the packed magic {MAGIC!r} (starts {bytes(payload[:8])!r})"
    if n < PREFIX.size:
        return "truncated", f"packed payload of {n} bytes is shorter than its {PREFIX.size}-byte prefix"
    _, h, a = PREFIX.unpack_from(payload)
    if h == 0 or h > MAX_HEADER:
        return "header", f"packed header length {h} is not in 1..{MAX_HEADER}"
    if n != PREFIX.size + h + a:
        return "truncated", (f"packed payload holds {n} bytes, its prefix says {PREFIX.size} + {h} (header) + {a} "
                             f"(array) = {PREFIX.size + h + a}")  # fmt: skip
    if bytes(payload[PREFIX.size : PREFIX.size + 1]) != b"{":
        return "header", f"packed header does not start with a JSON object (starts {bytes(payload[16:24])!r})"
    return None


def split(payload: bytes | bytearray | memoryview) -> tuple[memoryview, memoryview]:
    """(header, array) views of a payload whose ``problem`` is None; no bytes are copied."""
    _, h, _ = PREFIX.unpack_from(payload)
    view = memoryview(payload)
    if not view.readonly:
        view = memoryview(bytes(view))  # a mutable buffer is copied once: the records are read-only
    return view[PREFIX.size : PREFIX.size + h], view[PREFIX.size + h :]
