"""Reading twingrasp recordings: messages in order, a summary like ``mcap info``, and salvage of a broken file."""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from services.errors import TwingraspError
from services.recorder import PROFILE, REJECTED


class RecordingError(TwingraspError):
    """A file that is not a readable MCAP recording."""


@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    schema: str  # schema name, '' for rejected / schemaless channels
    zenoh_encoding: str
    rejected: bool
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


def read_messages(path: Path, topics: set[str] | None = None) -> Iterator[RecordedMessage]:
    """Every message in log-time order (the file's own order for unindexed files)."""
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            for schema, channel, message in reader.iter_messages(topics=sorted(topics) if topics else None):
                yield _recorded(schema, channel, message)
        except McapError as exc:
            raise RecordingError(f"{path}: {exc} (try `twingrasp recover`)") from exc


def _recorded(schema: Schema | None, channel: Channel, message: Message) -> RecordedMessage:
    return RecordedMessage(
        topic=channel.topic,
        schema=schema.name if schema is not None else "",
        zenoh_encoding=channel.metadata.get("zenoh_encoding", ""),
        rejected=channel.metadata.get(REJECTED) == "true",
        log_time=message.log_time,
        publish_time=message.publish_time,
        sequence=message.sequence,
        data=message.data,
    )


def info(path: Path) -> dict[str, Any]:
    """Duration, channels, schemas, counts, size and compression of a recording."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        try:
            reader = make_reader(f)
            header = reader.get_header()
            summary = reader.get_summary()
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except McapError as exc:
            raise RecordingError(f"{path}: {exc} (try `twingrasp recover`)") from exc
    if summary is None or summary.statistics is None:
        raise RecordingError(f"{path}: no summary section: the file was not finished (try `twingrasp recover`)")
    st = summary.statistics
    compression = Counter(ci.compression or "none" for ci in summary.chunk_indexes)
    compressed = sum(ci.compressed_size for ci in summary.chunk_indexes)
    uncompressed = sum(ci.uncompressed_size for ci in summary.chunk_indexes)
    channels = []
    for cid, ch in sorted(summary.channels.items()):
        schema = summary.schemas.get(ch.schema_id)
        channels.append(
            {
                "id": cid,
                "topic": ch.topic,
                "schema": schema.name if schema else "",
                "message_encoding": ch.message_encoding,
                "messages": st.channel_message_counts.get(cid, 0),
                "rejected": ch.metadata.get(REJECTED) == "true",
            }
        )
    return {
        "path": str(path),
        "size_bytes": size,
        "profile": header.profile,
        "library": header.library,
        "start_ns": st.message_start_time,
        "end_ns": st.message_end_time,
        "duration_s": (st.message_end_time - st.message_start_time) / 1e9 if st.message_count else 0.0,
        "messages": st.message_count,
        "chunks": st.chunk_count,
        "compression": dict(compression),
        "compressed_bytes": compressed,
        "uncompressed_bytes": uncompressed,
        "schemas": sorted({s.name for s in summary.schemas.values()}),
        "channels": channels,
        "metadata": metadata,
    }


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
        + f"  (ratio {ratio:.2f})",
        f"schemas:     {', '.join(d['schemas']) or '-'}",
        "channels:",
    ]
    width = max((len(c["topic"]) for c in d["channels"]), default=10)
    for c in d["channels"]:
        flag = "  REJECTED (did not decode)" if c["rejected"] else ""
        lines.append(f"  {c['topic']:<{width}}  {c['messages']:>7} msgs  {c['schema'] or '-'}{flag}")
    mission = d["metadata"].get("twingrasp.mission")
    if mission:
        lines.append(f"mission:     prefix {mission.get('prefix')}, twingrasp {mission.get('twingrasp_version')}")
    return "\n".join(lines)


@dataclass
class RecoverReport:
    messages: int = 0
    chunks: int = 0
    bytes_read: int = 0
    bytes_total: int = 0
    stopped_at: str = ""
    per_topic: dict[str, int] = field(default_factory=dict)

    @property
    def bytes_lost(self) -> int:
        return self.bytes_total - self.bytes_read

    def summary(self) -> str:
        return (
            f"recovered {self.messages} messages in {self.chunks} chunks; "
            f"{self.bytes_lost} of {self.bytes_total} bytes at the end were unreadable"
            + (f" ({self.stopped_at})" if self.stopped_at else "")
        )


def recover(broken: Path, fixed: Path) -> RecoverReport:
    """Copy every complete record of ``broken`` (e.g. a recorder killed with -9) into a finished ``fixed``."""
    report = RecoverReport(bytes_total=broken.stat().st_size)
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    pending: dict[int, Channel] = {}
    with open(broken, "rb") as src, open(fixed, "wb") as dst:
        writer = Writer(dst, compression=CompressionType.NONE)
        writer.start(profile=PROFILE, library="twingrasp recover")
        reader = StreamReader(src, emit_chunks=True, record_size_limit=2**31)
        try:
            for record in reader.records:
                inner = breakup_chunk(record) if isinstance(record, Chunk) else [record]
                for rec in inner:
                    _copy(rec, writer, schemas, channels, pending, report)
                if isinstance(record, Chunk):
                    report.chunks += 1
                report.bytes_read = src.tell()
                if isinstance(record, Footer):
                    break
        except (McapError, EOFError, ValueError, OSError) as exc:  # the truncated tail
            report.stopped_at = f"{type(exc).__name__} after byte {report.bytes_read}"
        except Exception as exc:  # struct errors and the like from a half-written record
            report.stopped_at = f"{type(exc).__name__} after byte {report.bytes_read}"
        writer.add_metadata("twingrasp.recovered", {"from": str(broken), "summary": report.summary()})
        writer.finish()
    return report


def _copy(
    rec: object,
    writer: Writer,
    schemas: dict[int, int],
    channels: dict[int, int],
    pending: dict[int, Channel],
    report: RecoverReport,
) -> None:
    if isinstance(rec, Schema) and rec.id not in schemas:
        schemas[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
    elif isinstance(rec, Channel) and rec.id not in channels:
        channels[rec.id] = writer.register_channel(
            rec.topic, rec.message_encoding, schemas.get(rec.schema_id, 0), dict(rec.metadata)
        )
        pending[rec.id] = rec
    elif isinstance(rec, Message) and rec.channel_id in channels:
        writer.add_message(channels[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
        report.messages += 1
        topic = pending[rec.channel_id].topic
        report.per_topic[topic] = report.per_topic.get(topic, 0) + 1
    elif isinstance(rec, Metadata) and rec.name != REJECTED:
        writer.add_metadata(rec.name, dict(rec.metadata))


def metadata_json(d: dict[str, Any]) -> str:
    return json.dumps(d, indent=2, sort_keys=True)
