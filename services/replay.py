"""Replaying a recording onto the bus with its recorded timing, scaled by a rate."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from services.mcapfile import RecordedMessage, RecordingError, read_messages


@dataclass(frozen=True)
class ReplayOptions:
    path: Path
    rate: float = 1.0
    loop: bool = False
    start_offset: float = 0.0  # seconds skipped from the start of the recording
    key_exprs: tuple[str, ...] = ()  # only topics intersecting these
    remap: tuple[tuple[str, str], ...] = ()  # (from, to) prefixes of topics
    check_crc: bool = True  # refuse a chunk whose CRC does not match (False: publish what parses)


def remap_topic(topic: str, remap: Iterable[tuple[str, str]]) -> str:
    for src, dst in remap:
        if topic == src or topic.startswith(src.rstrip("/") + "/"):
            return dst + topic[len(src) :]
    return topic


def _key_expr(topic: str) -> zenoh.KeyExpr:
    try:
        return zenoh.KeyExpr(topic)
    except zenoh.ZError:
        raise RecordingError(f"the recorded topic {topic[:200]!r} is not a valid Zenoh key expression") from None


def _selected(topic: str, exprs: tuple[zenoh.KeyExpr, ...]) -> bool:
    key = _key_expr(topic)
    return not exprs or any(e.intersects(key) for e in exprs)


def dry_run(options: ReplayOptions) -> dict[str, int]:
    """What ``replay`` would publish, per (remapped) topic, without a session or the recorded timing."""
    exprs = tuple(zenoh.KeyExpr(e) for e in options.key_exprs)
    counts: dict[str, int] = {}
    first: int | None = None
    for msg in read_messages(options.path, check_crc=options.check_crc):
        first = msg.log_time if first is None else first
        if (msg.log_time - first) / 1e9 < options.start_offset or not _selected(msg.topic, exprs):
            continue
        key = str(_key_expr(remap_topic(msg.topic, options.remap)))
        counts[key] = counts.get(key, 0) + 1
    return counts


def replay(
    session: zenoh.Session,
    options: ReplayOptions,
    *,
    stop: threading.Event | None = None,
    on_message: Callable[[RecordedMessage, float], None] | None = None,
) -> int:
    """Publish the recording; returns the number of messages sent. ``stop`` ends it early."""
    if options.rate <= 0:
        raise ValueError(f"rate must be positive, got {options.rate}")
    stop = stop or threading.Event()
    exprs = tuple(zenoh.KeyExpr(e) for e in options.key_exprs)
    publishers: dict[str, zenoh.Publisher] = {}
    sent = 0
    try:
        while not stop.is_set():
            first: int | None = None
            wall0 = time.monotonic()
            for msg in read_messages(options.path, check_crc=options.check_crc):
                if first is None:
                    first = msg.log_time
                offset = (msg.log_time - first) / 1e9
                if offset < options.start_offset or not _selected(msg.topic, exprs):
                    continue
                due = wall0 + (offset - options.start_offset) / options.rate
                delay = due - time.monotonic()
                if delay > 0 and stop.wait(delay):
                    break
                key = str(_key_expr(remap_topic(msg.topic, options.remap)))
                pub = publishers.get(key)
                if pub is None:
                    pub = session.declare_publisher(
                        key,
                        encoding=msg.zenoh_encoding or None,
                        congestion_control=zenoh.CongestionControl.BLOCK,
                    )
                    publishers[key] = pub
                pub.put(msg.data, encoding=msg.zenoh_encoding or None)
                sent += 1
                if on_message is not None:
                    on_message(msg, offset)
            if not options.loop:
                break
    finally:
        for pub in publishers.values():
            pub.undeclare()
    return sent
