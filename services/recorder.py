"""The mission recorder: every message under the prefix into MCAP, one channel per key expression.

Log time is the receive time, publish time the message's own stamp. A message that does not decode is still
written, on a channel of its key flagged ``twingrasp.rejected=true``: nothing received is lost. The writer
flushes at least once a second, and a flush waits for the file's own writer thread (``WriteBehindFile``) to
hand everything to the OS, so a recorder killed with -9 loses at most its last second (and ``recover`` salvages
the rest).
"""

from __future__ import annotations

import collections
import json
import logging
import platform
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, cast

from mcap.writer import CompressionType, Writer

from schemas import codec, topics
from schemas.messages import Message
from services import bus
from services.settings import BusSettings
from services.viz import FOXGLOVE_SCHEMAS, to_foxglove

log = logging.getLogger(__name__)

COMPRESSIONS = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}
DEFAULT_COMPRESSION = "none"  # benchmarks/RESULTS.md: lz4 saves ~7% on clouds at half the speed
PROFILE = "twingrasp"
REJECTED = "twingrasp.rejected"


@dataclass(frozen=True)
class RecordOptions:
    out: Path
    key_exprs: tuple[str, ...] = ()  # default: everything under the prefix
    compression: str = DEFAULT_COMPRESSION
    chunk_size: int = 4 * 1024 * 1024
    flush_period: float = 1.0  # seconds between forced flushes
    split_size: int | None = None  # bytes
    split_duration: float | None = None  # seconds
    metadata: tuple[tuple[str, str], ...] = ()  # extra mission metadata, e.g. (("mission", "clean"),)
    viz: bool = True  # also write Foxglove views (services.viz) on <prefix>/viz/... channels
    viz_rate: float = 5.0  # at most this many views a second per source key (plans: every one); 0: all


@dataclass
class _Channels:
    schemas: dict[str, int] = field(default_factory=dict)  # schema name -> id
    channels: dict[tuple[str, bool], int] = field(default_factory=dict)  # (key, rejected) -> id


class WriteBehindFile:
    """A binary file whose writes go to the disk from a thread of their own.

    Writing a 6.6 MB camera cloud costs the kernel ~10 ms of CPU on a growing file; done here, outside the
    GIL, it overlaps with decoding the next message. ``tell`` counts the bytes accepted, ``flush`` returns once
    everything accepted is in the file (and the OS), ``close`` writes the rest first. At most ``max_pending``
    bytes wait in memory; a writer beyond that blocks. A write error is raised by the next call.
    """

    def __init__(self, path: Path, max_pending: int = 64 * 1024 * 1024) -> None:
        self._file = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._pending: collections.deque[bytes] = collections.deque()
        self._pending_bytes = 0
        self._max_pending = max_pending
        self._offset = 0
        self._cond = threading.Condition()
        self._closing = False
        self._busy = False  # the disk thread holds a chunk it has not written yet
        self._error: OSError | None = None
        self._thread = threading.Thread(target=self._run, name="recorder:file", daemon=True)
        self._thread.start()

    def write(self, data: bytes | bytearray | memoryview) -> int:
        chunk = data if isinstance(data, bytes) else bytes(data)
        with self._cond:
            self._raise_error()
            while self._pending_bytes > self._max_pending and self._error is None:
                self._cond.wait()
            self._pending.append(chunk)
            self._pending_bytes += len(chunk)
            self._offset += len(chunk)
            self._cond.notify_all()
        return len(chunk)

    def tell(self) -> int:
        return self._offset

    def flush(self) -> None:
        with self._cond:
            while (self._pending or self._busy) and self._error is None:
                self._cond.wait()
            self._raise_error()
        self._file.flush()

    def close(self) -> None:
        try:
            self.flush()
        finally:
            with self._cond:
                self._closing = True
                self._cond.notify_all()
            self._thread.join()
            self._file.close()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._pending and not self._closing:
                    self._cond.wait()
                if not self._pending:
                    return
                chunk = self._pending.popleft()
                self._busy = True
            try:
                self._file.write(chunk)
            except OSError as exc:
                with self._cond:
                    self._error = exc
            with self._cond:
                self._busy = False
                self._pending_bytes -= len(chunk)
                self._cond.notify_all()

    def _raise_error(self) -> None:
        if self._error is not None:
            raise self._error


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
        self.last_rejection: dict[str, str] = {}
        self._viz_last: dict[str, int] = {}  # key -> receive time of its last drawn view [ns]
        self.viz_skipped = 0
        self._lock = threading.Lock()
        self._stream: WriteBehindFile | None = None
        self._writer: Writer | None = None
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
        path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = WriteBehindFile(path)  # closed in _finish_file
        self._writer = Writer(
            cast(IO[bytes], self._stream),  # the file-like subset the writer uses: write, tell, flush, close
            chunk_size=self.options.chunk_size,
            compression=COMPRESSIONS[self.options.compression],
        )
        self._writer.start(profile=PROFILE, library=f"twingrasp {_version('twingrasp')}")
        self._writer.add_metadata("twingrasp.mission", self._metadata(len(self.files)))
        self._ch = _Channels()
        self._file_start = time.monotonic()
        self._bytes = 0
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
        model, message, error = self._classify(sample)
        with self._lock:
            assert self._writer is not None
            self._maybe_split()
            channel_id = self._channel(sample, model, rejected=error is not None)
            publish = message.stamp if message is not None else sample.recv_ns
            seq = message.seq if message is not None else 0
            self._writer.add_message(
                channel_id=channel_id,
                log_time=sample.recv_ns,
                data=sample.payload,
                publish_time=publish,
                sequence=seq % 2**32,
            )
            if message is not None and self.options.viz and self._viz_due(sample):
                self._write_viz(sample, message)
            self._dirty = True
            self._bytes += len(sample.payload)
            self.counts[sample.key] = self.counts.get(sample.key, 0) + 1
            if error is not None:
                self.rejected[sample.key] = self.rejected.get(sample.key, 0) + 1
                self.last_rejection[sample.key] = f"{error.kind}: {error}"[:500]

    def _classify(self, sample: bus.RawSample) -> tuple[type[Message] | None, Message | None, codec.DecodeError | None]:
        topic = topics.topic_for_key(sample.key, self.prefix)
        model: type[Message] | None = topic.model if topic is not None else None
        try:
            if model is None:
                model = codec.model_for(sample.encoding)
            return model, codec.decode(sample.payload, model), None
        except codec.DecodeError as exc:
            return model, None, exc

    def _channel(self, sample: bus.RawSample, model: type[Message] | None, *, rejected: bool) -> int:
        assert self._writer is not None
        ident = (sample.key, rejected)
        if ident in self._ch.channels:
            return self._ch.channels[ident]
        schema_id = 0
        if model is not None and not rejected:
            schema_id = self._ch.schemas.get(model.SCHEMA, 0)
            if not schema_id:
                data = json.dumps(codec.json_schema(model)).encode()
                schema_id = self._writer.register_schema(name=model.SCHEMA, encoding="jsonschema", data=data)
                self._ch.schemas[model.SCHEMA] = schema_id
        metadata = {"zenoh_encoding": sample.encoding}
        if rejected:
            metadata[REJECTED] = "true"
        channel_id = self._writer.register_channel(
            topic=sample.key,
            message_encoding="json" if not rejected else "",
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
            ident = (vm.topic, False)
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
            self._writer.add_message(
                channel_id=channel_id,
                log_time=sample.recv_ns,
                data=vm.encode(),
                publish_time=message.stamp,
                sequence=message.seq % 2**32,
            )

    def _maybe_split(self) -> None:
        o = self.options
        too_big = o.split_size is not None and self._bytes >= o.split_size
        too_long = o.split_duration is not None and time.monotonic() - self._file_start >= o.split_duration
        if too_big or too_long:
            self._finish_file()
            self._open_next()

    def flush_if_due(self) -> None:
        with self._lock:
            if self._dirty and self._writer is not None:
                self._writer.flush()
                assert self._stream is not None
                self._stream.flush()
                self._dirty = False

    def _finish_file(self) -> None:
        assert self._writer is not None and self._stream is not None
        if self.rejected:
            self._writer.add_metadata(
                REJECTED, {key: f"{n} rejected; last: {self.last_rejection[key]}" for key, n in self.rejected.items()}
            )
        self._writer.finish()
        self._stream.close()
        self._writer = None
        self._stream = None

    def close(self) -> None:
        with self._lock:
            if self._writer is not None:
                self._finish_file()


class Recorder:
    """Subscribes to the mission and writes it to MCAP until closed."""

    def __init__(self, session: object, settings: BusSettings, options: RecordOptions) -> None:
        self.sink = McapSink(options, settings.prefix)
        exprs = options.key_exprs or (f"{settings.prefix}/**",)
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name="recorder:flush", daemon=True)
        self._flusher.start()
        self._subs = [bus.Subscription(session, e, self._on_sample, raw=True) for e in exprs]  # type: ignore[arg-type]

    def _on_sample(self, _key: str, sample: bus.RawSample) -> None:
        self.sink.write(sample)

    def _flush_loop(self) -> None:
        period = self.sink.options.flush_period
        while not self._stop.wait(period):
            try:
                self.sink.flush_if_due()
            except OSError:
                log.exception("recorder flush failed")

    @property
    def backlog(self) -> int:
        """Messages received but not yet written."""
        return sum(len(s.inbox) for s in self._subs)

    @property
    def received(self) -> int:
        return sum(s.received for s in self._subs)

    def close(self) -> None:
        """Stop listening, write what is queued, finish the file with its summary and index."""
        for sub in self._subs:
            sub.close(drain_timeout=None)  # every received message is written, however long the backlog
        self._stop.set()
        self._flusher.join(5.0)
        self.sink.close()


def _version(dist: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "unknown"
