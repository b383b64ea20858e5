"""The mission recorder: every message under the prefix into MCAP, one channel per key expression.

Log time is the receive time, publish time the message's own stamp. A message that does not decode is still
written, on a channel of its key flagged ``twingrasp.rejected=true``: nothing received is lost silently.

Payloads are written as they arrived. JSON ones on ``json`` channels (``jsonschema`` schemas: Foxglove reads
them); packed ones (the camera clouds, schemas.packed) on channels of message encoding ``twingrasp-packed``
with the same model's JSON Schema, which Foxglove lists but cannot parse: it draws the clouds from the views
on ``<prefix>/viz/camera/<vehicle>`` instead. Re-encoding them to JSON would cost the recorder ~4 ms and 1.6 MB
more per 640x480 cloud (benchmarks/RESULTS.md). Each channel's ``zenoh_encoding`` metadata is the encoding of
its samples, so ``replay`` publishes each payload as it was received.

Memory is bounded (``RecordOptions.memory_budget``, default 512 MiB): samples wait in a ``SampleQueue`` whose
policy (services/recordqueue.py) sheds the newest camera frame when the budget is reached or the writer is
``max_lag`` seconds behind, keeps every other message, and records a marker of each shed frame on a channel of
its key flagged ``twingrasp.shed=true``. The counts per key are in the status and, at the end of each file, in
its ``twingrasp.recorder`` metadata record.

Durability: the file's bytes go to the OS from their own thread as soon as they are written
(``WriteBehindFile``), and the open chunk is closed every ``flush_period`` (0.25 s), so a recorder killed with
-9 loses about its last half second (``recover`` salvages the rest). A write error (full disk, EIO) stops the
recorder with the reason (``Recorder.failure``); ``twingrasp record`` then reports it and exits non-zero.
"""

from __future__ import annotations

import json
import logging
import platform
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, cast

import zenoh
from mcap.writer import CompressionType, Writer

from schemas import codec, topics
from schemas.messages import Message
from services import bus, mcapchunk
from services.errors import TwingraspError
from services.recordoptions import COMPRESSION_NAMES, RecordOptions
from services.recordqueue import SampleQueue, ShedMarker
from services.settings import BusSettings
from services.viz import FOXGLOVE_SCHEMAS, to_foxglove
from services.writebehind import WriteBehindFile

__all__ = ["McapSink", "RecordOptions", "Recorder", "RecorderError", "WriteBehindFile"]

log = logging.getLogger(__name__)

COMPRESSIONS = {name: CompressionType[name.upper()] for name in COMPRESSION_NAMES}
PROFILE = "twingrasp"
PACKED_ENCODING = "twingrasp-packed"  # MCAP message encoding of packed payloads (schemas.packed)
REJECTED = "twingrasp.rejected"
SHED = "twingrasp.shed"
RECORDER_METADATA = "twingrasp.recorder"
U64 = 2**64
RX_CHANNEL_CAPACITY = 2  # samples Zenoh may hand over before the receiver threads take them


def file_buffer_bytes(budget: int) -> int:
    """The write-behind buffer's share of the memory budget: 16 MiB (two or three clouds, what a kill -9 can
    lose beyond the queue), less for a small budget."""
    return max(1 << 20, min(16 << 20, budget // 8))


class RecorderError(TwingraspError):
    """The recording cannot be written: a bad path, an existing file, a write error."""


@dataclass
class _Channels:
    schemas: dict[str, int] = field(default_factory=dict)  # schema name -> id
    channels: dict[tuple[str, str], int] = field(default_factory=dict)  # (key, kind) -> id; kind below


class McapSink:
    """Writes raw samples into MCAP file(s), splitting by size or duration."""

    def __init__(self, options: RecordOptions, prefix: str) -> None:
        if options.compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {sorted(COMPRESSIONS)}, got {options.compression!r}")
        self.options = options
        self.prefix = prefix
        self.files: list[Path] = []
        self.counts: dict[str, int] = {}
        self.rejected: dict[str, int] = {}
        self.shed: dict[str, int] = {}  # key -> shed frames recorded as markers
        self.policy = "no shedding (the sink alone)"
        self.describe: Callable[[], dict[str, str]] | None = None  # more metadata for the end of each file
        self._encodings: dict[str, str] = {}  # key -> Zenoh encoding of its first sample
        self.write_error: OSError | None = None  # a write error met while opening a file
        self.last_rejection: dict[str, str] = {}
        self._viz_last: dict[str, int] = {}  # key -> receive time of its last drawn view [ns]
        self.viz_skipped = 0
        self._lock = threading.Lock()
        self._stream: WriteBehindFile | None = None
        self._writer: Writer | None = None
        self._large_direct = False  # see _open_next
        self._dirty = False
        self._file_start = 0.0
        self._open_next()

    def _path(self, index: int) -> Path:
        out = self.options.out
        if self.options.split_size is None and self.options.split_duration is None:
            return out
        return out.with_name(f"{out.stem}_{index:04d}{out.suffix or '.mcap'}")

    def _open_next(self) -> None:
        path = self._path(len(self.files))
        mode = "wb" if self.options.overwrite else "xb"
        pending = file_buffer_bytes(self.options.memory_budget)
        if path.is_dir():
            raise RecorderError(f"{path} is a directory; give a file name")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._stream = WriteBehindFile(path, max_pending=pending, mode=mode)  # closed in _finish_file
        except FileExistsError:
            raise RecorderError(f"{path} exists; pass --overwrite to replace it") from None
        except IsADirectoryError:
            raise RecorderError(f"{path} is a directory; give a file name") from None
        except OSError as exc:
            raise RecorderError(f"cannot write {path}: {exc.strerror or exc}") from None
        self._writer = Writer(
            cast(IO[bytes], self._stream),  # the file-like subset the writer uses: write, tell, flush, close
            chunk_size=self.options.chunk_size,
            compression=COMPRESSIONS[self.options.compression],
        )
        self._ch = _Channels()
        self._large_direct = mcapchunk.supports(self._writer)  # a camera cloud as a chunk of its own, uncopied
        try:
            self._writer.start(profile=PROFILE, library=f"twingrasp {_version('twingrasp')}")
            self._writer.add_metadata("twingrasp.mission", self._metadata(len(self.files)))
        except OSError as exc:  # the disk already refuses (e.g. /dev/full): the recorder reports it as it starts
            self.write_error = exc
        self._file_start = time.monotonic()
        self._bytes = 0
        self._file_counts: dict[str, int] = {}
        self._file_shed: dict[str, int] = {}
        self.files.append(path)

    def _metadata(self, index: int) -> dict[str, str]:
        return {
            "prefix": self.prefix,
            "start_time_ns": str(time.time_ns()),
            "split_index": str(index),
            "key_exprs": json.dumps(list(self.options.key_exprs)),
            "twingrasp_version": _version("twingrasp"),
            "zenoh_version": _version("eclipse-zenoh"),
            "mcap_version": _version("mcap"),
            "python_version": platform.python_version(),
            "host": platform.node(),
            **dict(self.options.metadata),
        }

    def write(self, sample: bus.RawSample) -> None:
        """One received sample into the file (decoded to learn its schema, stamp and seq; kept if it does not)."""
        model, message, error = self._classify(sample)
        publish = message.stamp if message is not None else sample.recv_ns
        seq = message.seq if message is not None else 0
        with self._lock:
            assert self._writer is not None
            self._maybe_split()
            self._encodings.setdefault(sample.key, sample.encoding)
            packed = codec.is_packed(sample.payload, sample.encoding)
            kind = "rejected" if error is not None else "packed" if packed else ""
            channel_id = self._channel(sample.key, model, kind, sample.encoding)
            self._add(channel_id, sample.recv_ns, sample.payload, publish, seq)
            if message is not None and self.options.viz and self._viz_due(sample):
                self._write_viz(sample, message)
            self._dirty = True
            self._bytes += len(sample.payload)
            self.counts[sample.key] = self.counts.get(sample.key, 0) + 1
            self._file_counts[sample.key] = self._file_counts.get(sample.key, 0) + 1
            if error is not None:
                self.rejected[sample.key] = self.rejected.get(sample.key, 0) + 1
                self.last_rejection[sample.key] = f"{error.kind}: {error}"[:500]

    def write_shed(self, marker: ShedMarker) -> None:
        """The marker of a shed camera frame: an empty message on the key's ``twingrasp.shed`` channel."""
        with self._lock:
            assert self._writer is not None
            self._maybe_split()
            channel_id = self._channel(marker.key, None, "shed", "")
            self._add(channel_id, marker.recv_ns, b"", marker.stamp, marker.seq)
            self._dirty = True
            self.shed[marker.key] = self.shed.get(marker.key, 0) + 1
            self._file_shed[marker.key] = self._file_shed.get(marker.key, 0) + 1

    def _add(self, channel_id: int, log_time: int, data: bytes, publish_time: int, seq: int) -> None:
        """``Writer.add_message`` with every field checked first: a value the MCAP record cannot hold would
        otherwise fail half-way through the record and corrupt the chunk around it."""
        assert self._writer is not None
        if not (0 <= log_time < U64 and 0 <= channel_id < 2**16):
            raise RecorderError(f"cannot record log time {log_time} on channel {channel_id}")
        publish = publish_time if 0 <= publish_time < U64 else log_time
        if self._large_direct and len(data) >= self.options.chunk_size:
            mcapchunk.add_large(self._writer, channel_id, log_time, data, publish, seq % 2**32)
            return
        self._writer.add_message(
            channel_id=channel_id, log_time=log_time, data=data, publish_time=publish, sequence=seq % 2**32
        )

    def _classify(self, sample: bus.RawSample) -> tuple[type[Message] | None, Message | None, codec.DecodeError | None]:
        topic = topics.topic_for_key(sample.key, self.prefix)
        model: type[Message] | None = topic.model if topic is not None else None
        try:
            if model is None:
                model = codec.model_for(sample.encoding)
            return model, codec.decode(sample.payload, model, encoding=sample.encoding), None
        except codec.DecodeError as exc:
            return model, None, exc

    def _channel(self, key: str, model: type[Message] | None, kind: str, encoding: str) -> int:
        """The channel of ``key`` for ``kind``: '' (JSON), 'packed', 'rejected' or 'shed'; ``encoding`` is the
        Zenoh encoding of the sample that opens it."""
        assert self._writer is not None
        ident = (key, kind)
        if ident in self._ch.channels:
            return self._ch.channels[ident]
        rejected, shed = kind == "rejected", kind == "shed"
        schema_id = 0
        if model is not None and not (rejected or shed):
            schema_id = self._ch.schemas.get(model.SCHEMA, 0)
            if not schema_id:
                data = json.dumps(codec.json_schema(model)).encode()
                schema_id = self._writer.register_schema(name=model.SCHEMA, encoding="jsonschema", data=data)
                self._ch.schemas[model.SCHEMA] = schema_id
        # a shed marker has no payload; a rejected channel names the encoding its key first came with
        zenoh_encoding = {"shed": "", "rejected": self._encodings.get(key, "")}.get(kind, encoding)
        metadata = {"zenoh_encoding": zenoh_encoding}
        if rejected:
            metadata[REJECTED] = "true"
        if shed:
            metadata[SHED] = "true"
        channel_id = self._writer.register_channel(
            topic=key,
            message_encoding={"": "json", "packed": PACKED_ENCODING}.get(kind, ""),
            schema_id=schema_id,
            metadata=metadata,
        )
        self._ch.channels[ident] = channel_id
        return channel_id

    def _viz_due(self, sample: bus.RawSample) -> bool:
        """Views are drawn at most ``viz_rate`` times a second per key, by receive time; every plan is drawn.

        The views only restate recorded messages: a 10 Hz candidate stream drawn 5 times a second looks the
        same in the 3D panel and spares the recorder ~5 ms of work per skipped message."""
        rate = self.options.viz_rate
        if rate <= 0 or sample.key.endswith("/assignment/plan"):
            return True
        last = self._viz_last.get(sample.key)
        if last is not None and sample.recv_ns - last < 1e9 / rate:
            self.viz_skipped += 1
            return False
        self._viz_last[sample.key] = sample.recv_ns
        return True

    def _write_viz(self, sample: bus.RawSample, message: Message) -> None:
        """The Foxglove views of a message, on their own channels (log time: the source's receive time)."""
        assert self._writer is not None
        for vm in to_foxglove(sample.key, message, self.prefix):
            ident = (vm.topic, "")
            channel_id = self._ch.channels.get(ident)
            if channel_id is None:
                schema_id = self._ch.schemas.get(vm.schema_name, 0)
                if not schema_id:
                    data = json.dumps(FOXGLOVE_SCHEMAS[vm.schema_name]).encode()
                    schema_id = self._writer.register_schema(name=vm.schema_name, encoding="jsonschema", data=data)
                    self._ch.schemas[vm.schema_name] = schema_id
                channel_id = self._writer.register_channel(
                    topic=vm.topic, message_encoding="json", schema_id=schema_id, metadata={"twingrasp.viz": "true"}
                )
                self._ch.channels[ident] = channel_id
            self._add(channel_id, sample.recv_ns, vm.encode(), message.stamp, message.seq)

    def _maybe_split(self) -> None:
        o = self.options
        too_big = o.split_size is not None and self._bytes >= o.split_size
        too_long = o.split_duration is not None and time.monotonic() - self._file_start >= o.split_duration
        if too_big or too_long:
            self._finish_file()
            self._open_next()

    def flush_if_due(self) -> None:
        """Close the open chunk and hand it to the disk thread (which writes it to the OS without being waited
        for); raises a write error of the file."""
        with self._lock:
            if self._writer is not None:
                if self._dirty:
                    self._writer.flush()
                    self._dirty = False
                assert self._stream is not None
                self._stream.flush()

    @property
    def pending_bytes(self) -> int:
        """Bytes written and not yet in the OS."""
        stream = self._stream
        return stream.pending_bytes if stream is not None else 0

    def _finish_file(self) -> None:
        assert self._writer is not None and self._stream is not None
        writer, stream = self._writer, self._stream
        self._writer = None
        self._stream = None
        try:
            if self.rejected:
                writer.add_metadata(
                    REJECTED,
                    {key: f"{n} rejected; last: {self.last_rejection[key]}" for key, n in self.rejected.items()},
                )
            writer.add_metadata(RECORDER_METADATA, self._recorder_metadata())
            writer.finish()
        finally:
            stream.close()

    def _recorder_metadata(self) -> dict[str, str]:
        """Per key: messages recorded and camera frames shed in this file, and the recorder's policy."""
        out = {"policy": self.policy}
        keys = sorted(set(self._file_counts) | set(self._file_shed))
        for key in keys:
            out[key] = f"recorded {self._file_counts.get(key, 0)}, shed {self._file_shed.get(key, 0)}"
        out["recorded_total"] = str(sum(self._file_counts.values()))
        out["shed_total"] = str(sum(self._file_shed.values()))
        if self.describe is not None:
            out.update(self.describe())
        return out

    def close(self) -> None:
        """Finish the file (summary, index, metadata); raises the file's write error, if any."""
        with self._lock:
            if self._writer is not None:
                self._finish_file()


class Recorder:
    """Subscribes to the mission and writes it to MCAP until closed (or until a write fails)."""

    def __init__(self, session: zenoh.Session, settings: BusSettings, options: RecordOptions | McapSink) -> None:
        self.sink = options if isinstance(options, McapSink) else McapSink(options, settings.prefix)
        o = self.sink.options
        prefix = settings.prefix
        pending = file_buffer_bytes(o.memory_budget)
        self.queue = SampleQueue(
            max(1 << 20, o.memory_budget - pending),
            o.max_lag,
            is_camera=lambda key: topics.CAMERA.match(key, prefix) is not None,
            downstream_bytes=lambda: self.sink.pending_bytes,
        )
        self.sink.policy = self.queue.policy()
        self.sink.describe = self._describe
        self.failure = ""  # why writing stopped ('' while it works)
        self.failed = threading.Event()
        self.received = 0
        self.unwritten = 0  # samples received after a write failure
        self._stop = threading.Event()
        self._writer = threading.Thread(target=self._write_loop, name="recorder:write", daemon=True)
        self._flusher = threading.Thread(target=self._flush_loop, name="recorder:flush", daemon=True)
        if self.sink.write_error is not None:
            self._fail(self.sink.write_error)
        self._writer.start()
        self._flusher.start()
        exprs = o.key_exprs or (topics.mission_wildcard(prefix),)
        # A bounded channel, not a Python callback: zenoh-python runs callbacks from an unbounded queue of its own
        # (``Callback(indirect=True)``, the default), where samples would pile up unseen by the budget and the
        # lag policy. Full, this channel makes Zenoh wait (TCP then holds the rest); the receiver threads keep
        # it empty, since all they do is copy each sample out and queue it or shed it.
        self._subs = [session.declare_subscriber(e, zenoh.handlers.FifoChannel(RX_CHANNEL_CAPACITY)) for e in exprs]
        self._receivers = [
            threading.Thread(target=self._receive, args=(sub,), name=f"recorder:rx{i}", daemon=True)
            for i, sub in enumerate(self._subs)
        ]
        for t in self._receivers:
            t.start()

    def _receive(self, sub: zenoh.Subscriber[zenoh.handlers.Handler[zenoh.Sample]]) -> None:
        for sample in sub:  # ends when the subscriber is undeclared
            self._on_sample(sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Copy the bytes out and queue them (or shed them); never blocks on the writer."""
        if sample.kind != zenoh.SampleKind.PUT:
            return
        self.received += 1
        if self.failed.is_set():
            self.unwritten += 1
            return
        self.queue.put(bus.raw_sample(sample))

    def _write_loop(self) -> None:
        while True:
            item = self.queue.get()
            if item is None:
                return
            if self.failed.is_set():
                self.unwritten += 1
                continue
            try:
                if isinstance(item, ShedMarker):
                    self.sink.write_shed(item)
                else:
                    self.sink.write(item)
            except (OSError, RecorderError) as exc:
                self._fail(exc)

    def _flush_loop(self) -> None:
        period = self.sink.options.flush_period
        while not self._stop.wait(period):
            if self.failed.is_set():
                continue
            try:
                self.sink.flush_if_due()
            except (OSError, RecorderError) as exc:
                self._fail(exc)

    def _fail(self, exc: Exception) -> None:
        if not self.failed.is_set():
            path = self.sink.files[-1] if self.sink.files else self.sink.options.out
            detail = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            self.failure = f"writing {path} failed: {detail}"
            self.failed.set()

    def _describe(self) -> dict[str, str]:
        st = self.queue.stats
        return {
            "memory_budget_bytes": str(self.sink.options.memory_budget),
            "queue_peak_bytes": str(st.peak_bytes),
            "shed_by_reason": json.dumps(st.shed_by_reason, sort_keys=True),
            "shed_seen_total": str(sum(st.shed.values())),
        }

    @property
    def backlog(self) -> int:
        """Messages received but not yet written (queued)."""
        return len(self.queue)

    def counters(self) -> dict[str, int]:
        """What the status reports: queue bytes against the budget, lag, and shed frames per key."""
        st = self.queue.stats
        out = {
            "backlog": len(self.queue),
            "queued_bytes": st.queued_bytes,
            "queue_peak_bytes": st.peak_bytes,
            "memory_budget": self.sink.options.memory_budget,
            "pending_file_bytes": self.sink.pending_bytes,
            "lag_ms": int(self.queue.lag() * 1000),
            "shed": sum(st.shed.values()),
            "unwritten": self.unwritten,
        }
        for reason, n in st.shed_by_reason.items():
            out[f"shed_{reason}"] = n
        for key, n in st.shed.items():
            out[f"shed:{key}"] = n
        return out

    def close(self) -> None:
        """Stop listening, write what is queued, finish the file with its summary, index and metadata.

        Raises RecorderError when the file could not be written (now or before)."""
        for sub in self._subs:
            sub.undeclare()
        for t in self._receivers:
            t.join(5.0)
        self.queue.close()
        self._writer.join()  # the queue is bounded: what is left is written in bounded time
        self._stop.set()
        self._flusher.join(5.0)
        try:
            self.sink.close()
        except (OSError, RecorderError) as exc:
            self._fail(exc)
        if self.failed.is_set():
            raise RecorderError(self.failure)


def _version(dist: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "unknown"
