"""Recordings in MCAP's ``ros2`` profile: ``ros2msg`` schemas, ``cdr`` messages, ``offered_qos_profiles`` on
every channel, so ``ros2 bag play -s mcap`` and Foxglove's ROS views open them.

``export_recording`` turns a twingrasp recording into one; ``LiveRos2Recorder`` writes one while a mission
runs (``twingrasp record --ros2 OUT.mcap``). Both translate with the bridge's own ``convert.Translator``.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import zenoh
from mcap.writer import CompressionType, Writer

from schemas import codec, topics
from schemas.messages import Message
from services import bus
from services.ros2 import rostypes
from services.ros2.convert import RosOut, Translator

log = logging.getLogger(__name__)
PROFILE = "ros2"
# rosbag2 reads the QoS its player offers from here; an empty list makes it use the defaults
OFFERED_QOS = "[]"


def _library() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"twingrasp {version('twingrasp')}"
    except PackageNotFoundError:
        return "twingrasp"


class Ros2McapWriter:
    """An MCAP file of ROS 2 messages: one schema per type, one channel per topic, Statistics in the summary."""

    def __init__(self, path: Path, compression: CompressionType = CompressionType.ZSTD) -> None:
        self.path = path
        self._file: IO[bytes] = open(path, "wb")  # noqa: SIM115 -- closed in finish()
        self._writer = Writer(self._file, compression=compression)
        self._writer.start(profile=PROFILE, library=_library())
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: Counter[str] = Counter()
        self._lock = threading.Lock()
        self.counts: Counter[str] = Counter()
        self._finished = False

    def _channel(self, topic: str, typename: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(typename)
            if sid is None:
                sid = self._writer.register_schema(typename, "ros2msg", rostypes.msgdef(typename).encode())
                self._schemas[typename] = sid
            cid = self._writer.register_channel(
                topic,
                "cdr",
                sid,
                {"offered_qos_profiles": OFFERED_QOS, "topic_type_hash": rostypes.type_hash(typename)},
            )
            self._channels[topic] = cid
        return cid

    def write(self, out: RosOut, log_time: int) -> None:
        self.write_cdr(out.topic, out.typename, rostypes.serialize(out.message, out.typename), log_time, out.stamp_ns)

    def write_cdr(self, topic: str, typename: str, data: bytes | bytearray, log_time: int, publish_time: int) -> None:
        with self._lock:
            cid = self._channel(topic, typename)
            self._seq[topic] += 1
            self._writer.add_message(cid, log_time, bytes(data), publish_time or log_time, self._seq[topic])
            self.counts[topic] += 1

    def finish(self) -> None:
        with self._lock:
            if self._finished:
                return
            self._finished = True
            self._writer.finish()
            self._file.close()


@dataclass
class ExportReport:
    written: Counter[str] = field(default_factory=Counter)  # ROS topic -> messages
    skipped: Counter[str] = field(default_factory=Counter)  # twingrasp key -> messages with no ROS form
    rejected: Counter[str] = field(default_factory=Counter)  # twingrasp key -> messages that did not decode

    def summary(self, out: Path) -> str:
        lines = [f"wrote {sum(self.written.values())} ROS 2 messages on {len(self.written)} topics to {out}"]
        lines += [f"  {t}: {n}" for t, n in sorted(self.written.items())]
        if self.skipped:
            lines.append(f"skipped {sum(self.skipped.values())} messages with no ROS form ({len(self.skipped)} keys)")
        if self.rejected:
            lines.append(f"left out {sum(self.rejected.values())} messages that do not decode: {dict(self.rejected)}")
        return "\n".join(lines)


def export_recording(src: Path, dst: Path, namespace: str = "/twingrasp") -> ExportReport:
    """A twingrasp recording as a ros2-profile MCAP (messages in log-time order, the same log times)."""
    from services import mcapfile

    report = ExportReport()
    translator = Translator(namespace=namespace)
    writer = Ros2McapWriter(dst)
    try:
        for m in mcapfile.read_messages(src):
            if m.rejected or not codec.is_twingrasp(m.zenoh_encoding):
                report.skipped[m.topic] += 1
                continue
            try:
                message: Message = codec.decode(m.data, m.zenoh_encoding)
            except codec.DecodeError:
                report.rejected[m.topic] += 1
                continue
            outs = translator.translate(m.topic, message)
            if not outs:
                report.skipped[m.topic] += 1
            for out in outs:
                writer.write(out, m.log_time)
                report.written[out.topic] += 1
    finally:
        writer.finish()
    return report


class LiveRos2Recorder:
    """Writes every message under the prefix, translated, to a ros2-profile MCAP as it arrives."""

    def __init__(self, session: zenoh.Session, prefix: str, path: Path, namespace: str = "/twingrasp") -> None:
        self.writer = Ros2McapWriter(path)
        self.translator = Translator(prefix, namespace)
        self.rejected = 0
        self._sub = bus.Subscription(session, topics.mission_wildcard(prefix), self._on, raw=True)

    def _on(self, key: str, sample: bus.RawSample) -> None:
        if topics.topic_for_key(key, self.translator.prefix) is None:
            return
        try:
            message: Message = codec.decode(sample.payload, sample.encoding)
        except codec.DecodeError:
            self.rejected += 1
            return
        for out in self.translator.translate(key, message):
            self.writer.write(out, sample.recv_ns)

    def close(self) -> None:
        self._sub.close(drain_timeout=None)
        self.writer.finish()
