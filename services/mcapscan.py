"""A defensive, linear read of an MCAP file: no record may claim more than the file holds, every chunk is checked.

The ``mcap`` package's ``StreamReader`` does the record parsing (with its CRC validation of the data section
on); what it trusts, this module checks first:

- every read is bounded by the bytes left in the file and by ``MAX_RECORD_BYTES``, so a corrupt length field
  ends the scan with one line instead of a MemoryError;
- a chunk's ``uncompressed_size`` is checked against ``MAX_CHUNK_BYTES`` and the compressed size *before* any
  buffer is allocated, and decompression never produces more than the header announced;
- the chunk's CRC (when the writer stored one) is compared with the decompressed bytes.

A bad chunk is reported (``Scan.bad_chunks``) and its records are not passed on; the scan goes on with the next
record, which the chunk's own length locates. Anything else that cannot be parsed ends the scan, and
``Scan.stopped`` says where and why.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import BinaryIO

import lz4.frame
import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Chunk, Footer, McapRecord
from mcap.stream_reader import StreamReader, breakup_chunk

from services.errors import TwingraspError

MAX_CHUNK_BYTES = 256 * 2**20  # largest decompressed chunk we accept (a 1280x720 cloud is ~20 MB)
MAX_RATIO = 1024  # largest uncompressed/compressed ratio a chunk may claim (recordings reach ~1.6)
MAX_RECORD_BYTES = MAX_CHUNK_BYTES + 2**20  # largest single record (a chunk with its header)

# What the mcap parser raises on malformed bytes (struct errors and bad UTF-8 included).
PARSE_ERRORS = (McapError, struct.error, ValueError, EOFError, OverflowError, KeyError, IndexError)


class RecordingError(TwingraspError):
    """A file that is not a readable MCAP recording."""


class Truncated(RecordingError):
    """A record claims more bytes than are left in the file (or than any record may have)."""


class ChunkError(RecordingError):
    """A chunk whose header, compression or CRC does not hold."""


class _Bounded:
    """A read-only file view that refuses any read longer than what is left, or than ``MAX_RECORD_BYTES``."""

    def __init__(self, f: BinaryIO, size: int) -> None:
        self._f = f
        self.size = size
        self.pos = f.tell()

    def read(self, n: int = -1) -> bytes:
        left = self.size - self.pos
        if n is None or n < 0:
            n = left
        if n > left:
            raise Truncated(f"a record at byte {self.pos} claims {n} bytes, only {left} are left in the file")
        if n > MAX_RECORD_BYTES:
            raise Truncated(f"a record at byte {self.pos} claims {n} bytes, more than any record may hold")
        data = self._f.read(n)
        self.pos += len(data)
        return data


@dataclass
class BadChunk:
    end_offset: int  # byte just after the chunk record
    reason: str


@dataclass
class Scan:
    """What one pass over a file found, filled in as it goes."""

    size: int = 0
    bytes_read: int = 0  # up to the end of the last record read completely
    chunks: int = 0  # good chunks
    compression: dict[str, int] = field(default_factory=dict)  # good chunks per compression ('none' for none)
    compressed_bytes: int = 0  # data bytes of the good chunks as stored
    uncompressed_bytes: int = 0
    bad_chunks: list[BadChunk] = field(default_factory=list)
    footer: bool = False
    stopped: str = ""  # why the scan ended before the footer ('' when it reached it)

    @property
    def complete(self) -> bool:
        return self.footer and not self.stopped


def open_chunk(chunk: Chunk, *, check_crc: bool = True) -> list[McapRecord]:
    """The records inside ``chunk``; ChunkError when its size, compression, CRC or contents do not hold."""
    n = chunk.uncompressed_size
    if n > MAX_CHUNK_BYTES:
        raise ChunkError(f"claims {n} bytes uncompressed, more than the {MAX_CHUNK_BYTES} a chunk may hold")
    packed = len(chunk.data)
    if chunk.compression and n > MAX_RATIO * packed + 4096:
        raise ChunkError(f"claims {n} bytes uncompressed from {packed} compressed (ratio above {MAX_RATIO})")
    try:
        if chunk.compression == "":
            data = chunk.data
        elif chunk.compression == "zstd":
            data = _read_at_most(zstandard.ZstdDecompressor().stream_reader(chunk.data), n + 1)
        elif chunk.compression == "lz4":
            data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=n + 1)
        else:
            raise ChunkError(f"unknown compression {chunk.compression[:40]!r}")
    except (zstandard.ZstdError, RuntimeError, *PARSE_ERRORS) as exc:
        if isinstance(exc, ChunkError):
            raise
        raise ChunkError(f"{chunk.compression} data does not decompress: {type(exc).__name__}: {exc}") from None
    if len(data) != n:
        raise ChunkError(f"holds {len(data)} bytes uncompressed, its header says {n}")
    if check_crc and chunk.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise ChunkError(f"CRC mismatch (stored {chunk.uncompressed_crc:#010x}, computed {crc:#010x})")
    plain = Chunk(
        message_start_time=chunk.message_start_time,
        message_end_time=chunk.message_end_time,
        uncompressed_size=n,
        uncompressed_crc=0,
        compression="",
        data=data,
    )
    try:
        return breakup_chunk(plain, validate_crc=False)
    except PARSE_ERRORS as exc:
        raise ChunkError(f"malformed record inside: {type(exc).__name__}: {exc}") from None


def _read_at_most(reader: zstandard.ZstdDecompressionReader, limit: int) -> bytes:
    parts, got = [], 0
    while got < limit:
        part = reader.read(limit - got)
        if not part:
            break
        parts.append(part)
        got += len(part)
    return b"".join(parts)


def scan_records(f: BinaryIO, size: int, scan: Scan, *, check_crc: bool = True) -> Iterator[tuple[McapRecord, int]]:
    """Every record of the file, chunks opened, with the byte offset where its container ends.

    Bad chunks are added to ``scan.bad_chunks`` and skipped (with ``check_crc=False`` their CRC is not
    compared, but size and structure still are); the first unreadable record ends the iteration, with
    ``scan.stopped`` saying why."""
    scan.size = size
    bounded = _Bounded(f, size)
    reader = StreamReader(bounded, emit_chunks=True, validate_crcs=True, record_size_limit=MAX_RECORD_BYTES)  # type: ignore[arg-type]
    try:
        for record in reader.records:
            end = bounded.pos
            if isinstance(record, Chunk):
                try:
                    inner = open_chunk(record, check_crc=check_crc)
                except ChunkError as exc:
                    scan.bad_chunks.append(BadChunk(end, str(exc)))
                    scan.bytes_read = end
                    continue
                scan.chunks += 1
                name = record.compression or "none"
                scan.compression[name] = scan.compression.get(name, 0) + 1
                scan.compressed_bytes += len(record.data)
                scan.uncompressed_bytes += record.uncompressed_size
                for rec in inner:
                    yield rec, end
            else:
                yield record, end
            scan.bytes_read = end
            if isinstance(record, Footer):
                scan.footer = True
    except Truncated as exc:
        scan.stopped = str(exc)
    except EndOfFile:
        scan.stopped = f"the file ends inside a record (after byte {scan.bytes_read})"
    except PARSE_ERRORS as exc:
        scan.stopped = f"{type(exc).__name__}: {exc} (after byte {scan.bytes_read})"[:300]
    if not scan.footer and not scan.stopped:
        scan.stopped = f"no footer: the file ends after byte {scan.bytes_read}"
