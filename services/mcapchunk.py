"""A large message written as a chunk of its own, its payload handed to the stream as it is.

``mcap.Writer.add_message`` copies a payload into its chunk builder, copies the finished chunk into its record
builder, and computes the chunk's CRC, before the stream gets it: for a 4.9 MB camera cloud that is 3.8-4.4 ms
of the recorder's thread (benchmarks/RESULTS.md), where one CRC pass and no copy take 1.6 ms.

:func:`add_large` closes the writer's open chunk when it holds messages, then writes one chunk holding this
message, after the schemas and channels registered since the last chunk (where ``add_message`` would have put
them). The record headers are packed here and the payload is passed to the stream unchanged; the chunk's message
index and its summary entries are kept by the writer as its own chunks' are. The bytes are those of the chunk of
one message that ``add_message`` writes.

It uses the writer's private state (``Writer.__finalize_chunk`` and the lists its summary is written from), so
:func:`supports` checks that this mcap has them and that the writer makes uncompressed chunks without a data
section CRC; where it does not, the recorder calls ``add_message`` as before.
"""

from __future__ import annotations

import struct
import zlib
from typing import Any

from mcap.opcode import Opcode
from mcap.records import ChunkIndex, MessageIndex
from mcap.writer import CompressionType, IndexType, Writer

_PRIVATE = (
    "_Writer__finalize_chunk", "_Writer__flush", "_Writer__stream", "_Writer__record_builder", "_Writer__statistics",
    "_Writer__chunk_indices", "_Writer__chunk_builder", "_Writer__compression", "_Writer__index_types",
    "_Writer__enable_crcs", "_Writer__enable_data_crcs",
)  # fmt: skip
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<BQQQQIIQ")  # opcode, length, start, end, uncompressed size, CRC, 0 (no compression), size
_CHUNK_FIELDS = _CHUNK_HEAD.size - 9  # a chunk record's fields before its records (the compression name empty)


def supports(writer: Writer) -> bool:
    """Whether :func:`add_large` can write to ``writer``: this mcap's writer keeps the state it uses, and the
    writer's chunks are uncompressed and its data section has no CRC to keep."""
    if not all(hasattr(writer, name) for name in _PRIVATE):
        return False
    w: Any = writer
    return (
        w._Writer__chunk_builder is not None
        and w._Writer__compression == CompressionType.NONE
        and not w._Writer__enable_data_crcs
    )


def add_large(writer: Writer, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
    """``writer.add_message`` for a payload large enough to fill a chunk: the same records, with no copy of the
    payload on the way (the stream takes ``data`` itself). Only where :func:`supports` holds."""
    w: Any = writer
    # packed first: a field the record cannot hold raises here, before anything is written or counted
    message = _MESSAGE_HEAD.pack(Opcode.MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time)
    builder = w._Writer__chunk_builder
    if builder.num_messages:
        w._Writer__finalize_chunk()
    # schemas and channels registered since the last chunk lead this one, as add_message would have put them
    lead = builder.end() if builder.count else b""
    w._Writer__flush()
    stats = w._Writer__statistics
    stats.message_start_time = log_time if stats.message_count == 0 else min(log_time, stats.message_start_time)
    stats.message_end_time = max(log_time, stats.message_end_time)
    stats.channel_message_counts[channel_id] += 1
    stats.message_count += 1
    stats.chunk_count += 1
    head = lead + message
    size = len(head) + len(data)
    crc = zlib.crc32(data, zlib.crc32(head)) if w._Writer__enable_crcs else 0
    stream = w._Writer__stream
    start = stream.tell()
    stream.write(_CHUNK_HEAD.pack(Opcode.CHUNK, _CHUNK_FIELDS + size, log_time, log_time, size, crc, 0, size) + head)
    stream.write(data)
    index = ChunkIndex(
        message_start_time=log_time,
        message_end_time=log_time,
        chunk_start_offset=start,
        chunk_length=_CHUNK_HEAD.size + size,
        message_index_offsets={},
        message_index_length=0,
        compression="",
        compressed_size=size,
        uncompressed_size=size,
    )
    records = w._Writer__record_builder
    if w._Writer__index_types & IndexType.MESSAGE:
        index.message_index_offsets[channel_id] = stream.tell() + records.count
        MessageIndex(channel_id=channel_id, records=[(log_time, len(lead))]).write(records)
    index.message_index_length = records.count
    w._Writer__flush()
    w._Writer__chunk_indices.append(index)
