"""Reading twingrasp recordings: messages in file order, a checked summary like ``mcap info``, salvage of a broken file.

Every reader here goes through ``services.mcapscan``: records bounded by the file, chunk sizes checked before
decompressing, chunk CRCs compared. A file that is not a finished, intact recording gets a RecordingError with
one line that says what is wrong and where.
"""

from __future__ import annotations

import os
import stat
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mcap.records import Channel, Header, Metadata, Schema, Statistics
from mcap.records import Message as McapMessage
from mcap.writer import CompressionType, Writer

from schemas import codec
from services.mcapscan import RecordingError, Scan, scan_records
from services.recorder import PROFILE, RECORDER_METADATA, REJECTED, SHED

__all__ = ["RecordedMessage", "RecordingError", "info", "read_messages", "recover"]


@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    schema: str  # schema name, '' for rejected / shed / schemaless channels
    zenoh_encoding: str
    rejected: bool
    log_time: int
    publish_time: int
    sequence: int
    data: bytes
    shed: bool = False  # a marker of a camera frame the recorder shed (empty data)


def _open(path: Path) -> tuple[BinaryIO, int]:
    """The file and its size; RecordingError (one line) for a missing, unreadable or non-regular file."""
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed by the caller
    except OSError as exc:
        raise RecordingError(f"cannot read {path}: {exc.strerror or exc}") from None
    st = os.fstat(f.fileno())
    if not stat.S_ISREG(st.st_mode):
        f.close()
        raise RecordingError(f"{path} is not a regular file")
    return f, st.st_size


def _problem(path: Path, scan: Scan) -> str:
    if scan.bad_chunks:
        b = scan.bad_chunks[0]
        more = f" (and {len(scan.bad_chunks) - 1} more)" if len(scan.bad_chunks) > 1 else ""
        return f"{path}: bad chunk ending at byte {b.end_offset}: {b.reason}{more}"
    return f"{path}: {scan.stopped} (try `twingrasp recover`)"


def read_messages(
    path: Path, topics: set[str] | None = None, *, check_crc: bool = True, include_shed: bool = False
) -> Iterator[RecordedMessage]:
    """Every message in file order (the recorder writes in receive order).

    A bad chunk raises RecordingError before any of its messages is yielded; with ``check_crc=False`` chunks
    are not CRC-checked and structurally bad ones are skipped. A file that ends without its footer raises
    RecordingError after its last readable message. Shed-frame markers are left out unless ``include_shed``."""
    f, size = _open(path)
    with f:
        scan = Scan()
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for rec, _end in scan_records(f, size, scan, check_crc=check_crc):
            if check_crc and scan.bad_chunks:
                break
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, McapMessage):
                ch = channels.get(rec.channel_id)
                if ch is None or (topics and ch.topic not in topics):
                    continue
                m = _recorded(schemas.get(ch.schema_id), ch, rec)
                if m.shed and not include_shed:
                    continue
                yield m
    if (check_crc and scan.bad_chunks) or not scan.complete:
        raise RecordingError(_problem(path, scan))


def _recorded(schema: Schema | None, channel: Channel, message: McapMessage) -> RecordedMessage:
    return RecordedMessage(
        topic=channel.topic,
        schema=schema.name if schema is not None else "",
        zenoh_encoding=channel.metadata.get("zenoh_encoding", ""),
        rejected=channel.metadata.get(REJECTED) == "true",
        log_time=message.log_time,
        publish_time=message.publish_time,
        sequence=message.sequence,
        data=message.data,
        shed=channel.metadata.get(SHED) == "true",
    )


def info(path: Path) -> dict[str, Any]:
    """Duration, channels, schemas, counts, size, compression and chunk checks of a finished, intact recording.

    Every record is read (so every chunk's CRC is checked); the counts are those of the messages actually in
    the file. RecordingError for a file that is unfinished or has a bad chunk."""
    f, size = _open(path)
    scan = Scan()
    header = ("", "")
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    counts: Counter[int] = Counter()
    metadata: dict[str, dict[str, str]] = {}
    stats: Statistics | None = None
    start: int | None = None
    end: int | None = None
    with f:
        for rec, _end in scan_records(f, size, scan):
            if isinstance(rec, Header):
                header = (rec.profile, rec.library)
            elif isinstance(rec, Schema):
                schemas.setdefault(rec.id, rec)
            elif isinstance(rec, Channel):
                channels.setdefault(rec.id, rec)
            elif isinstance(rec, McapMessage):
                counts[rec.channel_id] += 1
                start = rec.log_time if start is None else min(start, rec.log_time)
                end = rec.log_time if end is None else max(end, rec.log_time)
            elif isinstance(rec, Metadata):
                metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Statistics):
                stats = rec
    if scan.bad_chunks or not scan.complete:
        raise RecordingError(_problem(path, scan))
    n = sum(counts.values())
    if stats is not None and stats.message_count != n:
        raise RecordingError(f"{path}: its statistics count {stats.message_count} messages, the file holds {n}")
    out_channels = []
    for cid, ch in sorted(channels.items()):
        schema = schemas.get(ch.schema_id)
        out_channels.append(
            {
                "id": cid,
                "topic": ch.topic,
                "schema": schema.name if schema else "",
                "message_encoding": ch.message_encoding,
                "messages": counts.get(cid, 0),
                "rejected": ch.metadata.get(REJECTED) == "true",
                "shed": ch.metadata.get(SHED) == "true",
                "unsupported": _unsupported(ch.metadata.get("zenoh_encoding", "")),
            }
        )
    return {
        "path": str(path),
        "size_bytes": size,
        "profile": header[0],
        "library": header[1],
        "start_ns": start or 0,
        "end_ns": end or 0,
        "duration_s": ((end or 0) - (start or 0)) / 1e9,
        "messages": n,
        "chunks": scan.chunks,
        "crc": f"checked {scan.chunks} chunks: ok",
        "compression": dict(scan.compression),
        "compressed_bytes": scan.compressed_bytes,
        "uncompressed_bytes": scan.uncompressed_bytes,
        "schemas": sorted({s.name for s in schemas.values()}),
        "channels": out_channels,
        "metadata": metadata,
    }


def _unsupported(encoding: str) -> str:
    """Why this build cannot decode a channel's messages (a schema version it does not speak), or ''."""
    if not codec.is_twingrasp(encoding):
        return ""
    try:
        codec.model_for(encoding)
    except codec.VersionMismatch as exc:
        return str(exc)
    except codec.DecodeError:  # an unknown schema is listed as it is
        pass
    return ""


def format_info(d: dict[str, Any]) -> str:
    ratio = d["compressed_bytes"] / d["uncompressed_bytes"] if d["uncompressed_bytes"] else 1.0
    lines = [
        f"file:        {d['path']}",
        f"size:        {d['size_bytes'] / 1e6:.2f} MB",
        f"library:     {d['library']} (profile {d['profile'] or '-'})",
        f"duration:    {d['duration_s']:.3f} s",
        f"messages:    {d['messages']}",
        f"chunks:      {d['chunks']}  compression: "
        + ", ".join(f"{k} x{v}" for k, v in d["compression"].items())
        + f"  (ratio {ratio:.2f}); CRCs ok",
        f"schemas:     {', '.join(d['schemas']) or '-'}",
        "channels:",
    ]
    width = max((len(c["topic"]) for c in d["channels"]), default=10)
    for c in d["channels"]:
        flag = "  REJECTED (did not decode)" if c["rejected"] else ""
        flag = "  SHED (frames the recorder could not keep)" if c.get("shed") else flag
        flag = f"  NOT DECODABLE: {c['unsupported']}" if c.get("unsupported") else flag
        lines.append(f"  {c['topic']:<{width}}  {c['messages']:>7} msgs  {c['schema'] or '-'}{flag}")
    mission = d["metadata"].get("twingrasp.mission")
    if mission:
        lines.append(f"mission:     prefix {mission.get('prefix')}, twingrasp {mission.get('twingrasp_version')}")
    rec = d["metadata"].get(RECORDER_METADATA)
    if rec:
        lines.append(f"recorder:    {rec.get('policy', '')}; shed {rec.get('shed_total', '0')} frames")
    return "\n".join(lines)


@dataclass
class RecoverReport:
    messages: int = 0
    chunks: int = 0
    bad_chunks: list[str] = field(default_factory=list)
    bytes_read: int = 0
    bytes_total: int = 0
    stopped_at: str = ""
    per_topic: dict[str, int] = field(default_factory=dict)

    @property
    def bytes_lost(self) -> int:
        return self.bytes_total - self.bytes_read

    def summary(self) -> str:
        bad = f"; skipped {len(self.bad_chunks)} bad chunks ({self.bad_chunks[0]})" if self.bad_chunks else ""
        return (
            f"recovered {self.messages} messages in {self.chunks} chunks{bad}; "
            f"{self.bytes_lost} of {self.bytes_total} bytes at the end were unreadable"
            + (f" ({self.stopped_at})" if self.stopped_at else "")
        )


def recover(broken: Path, fixed: Path) -> RecoverReport:
    """Copy every readable record of ``broken`` (e.g. a recorder killed with -9) into a finished ``fixed``.

    A chunk that fails its checks is reported and skipped; the scan stops at the first unreadable record (the
    truncated tail). RecordingError when ``broken`` cannot be opened or ``fixed`` is the same file."""
    src, size = _open(broken)
    with src:
        if fixed.exists() and os.path.samefile(broken, fixed):
            raise RecordingError(f"{fixed} is the file being recovered; write the result elsewhere")
        report = RecoverReport(bytes_total=size)
        scan = Scan()
        try:
            dst = open(fixed, "wb")  # noqa: SIM115 - closed below
        except OSError as exc:
            raise RecordingError(f"cannot write {fixed}: {exc.strerror or exc}") from None
        with dst:
            writer = Writer(dst, compression=CompressionType.NONE)
            writer.start(profile=PROFILE, library="twingrasp recover")
            ids = _Ids()
            for rec, _end in scan_records(src, size, scan):
                _copy(rec, writer, ids, report)
            report.chunks = scan.chunks
            report.bad_chunks = [f"chunk ending at byte {b.end_offset}: {b.reason}" for b in scan.bad_chunks]
            report.bytes_read = scan.bytes_read
            report.stopped_at = "" if scan.complete else scan.stopped
            writer.add_metadata("twingrasp.recovered", {"from": str(broken), "summary": report.summary()})
            writer.finish()
    return report


@dataclass
class _Ids:
    schemas: dict[int, int] = field(default_factory=dict)  # id in the broken file -> id in the fixed one
    channels: dict[int, int] = field(default_factory=dict)
    topics: dict[int, str] = field(default_factory=dict)


def _copy(rec: object, writer: Writer, ids: _Ids, report: RecoverReport) -> None:
    if isinstance(rec, Schema) and rec.id not in ids.schemas:
        ids.schemas[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
    elif isinstance(rec, Channel) and rec.id not in ids.channels:
        ids.channels[rec.id] = writer.register_channel(
            rec.topic, rec.message_encoding, ids.schemas.get(rec.schema_id, 0), dict(rec.metadata)
        )
        ids.topics[rec.id] = rec.topic
    elif isinstance(rec, McapMessage) and rec.channel_id in ids.channels:
        writer.add_message(ids.channels[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
        report.messages += 1
        topic = ids.topics[rec.channel_id]
        report.per_topic[topic] = report.per_topic.get(topic, 0) + 1
    elif isinstance(rec, Metadata) and rec.name != REJECTED:
        writer.add_metadata(rec.name, dict(rec.metadata))

