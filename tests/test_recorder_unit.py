"""The recorder's file side without a bus: splitting, rejected messages, info, replay options."""

from __future__ import annotations

import itertools
import os
import random
import threading
import time

import pytest
from factories import agent_state, service_status

from schemas import codec, topics
from services import bus, mcapfile
from services.recorder import REJECTED, McapSink, RecordOptions
from services.replay import ReplayOptions, remap_topic, replay
from services.settings import BusSettings
from services.writebehind import ALIGN, STAGE, WriteBehindFile


def _raw(key: str, payload: bytes, encoding: str, t: int) -> bus.RawSample:
    return bus.RawSample(key, payload, encoding, t, None)


def _write(sink: McapSink, n: int, prefix: str = "p", start: int = 1_000_000_000, step: int = 100_000_000) -> None:
    for i in range(n):
        msg = agent_state(i)
        sink.write(
            _raw(topics.STATE.key(prefix, vehicle="alpha"), codec.encode(msg), codec.encoding_of(msg), start + i * step)
        )


def test_split_by_size_keeps_every_message_across_files(tmp_path):
    sink = McapSink(RecordOptions(out=tmp_path / "m.mcap", split_size=8_000, viz=False), "p")
    _write(sink, 60)
    sink.close()
    assert len(sink.files) > 2
    assert [f.name for f in sink.files][:2] == ["m_0000.mcap", "m_0001.mcap"]
    seqs = [codec.decode(m.data, type(agent_state(0))).seq for f in sink.files for m in mcapfile.read_messages(f)]
    assert seqs == list(range(60))
    for f in sink.files:
        assert mcapfile.info(f)["metadata"]["twingrasp.mission"]["prefix"] == "p"


def test_split_by_duration(tmp_path):
    sink = McapSink(RecordOptions(out=tmp_path / "d.mcap", split_duration=0.2, viz=False), "p")
    _write(sink, 3)
    deadline = time.monotonic() + 0.3
    while time.monotonic() < deadline:  # the duration of a file is wall time: let it pass
        time.sleep(0.05)
    _write(sink, 3, start=2_000_000_000)
    sink.close()
    assert len(sink.files) == 2
    assert [mcapfile.info(f)["messages"] for f in sink.files] == [3, 3]


def test_rejected_messages_are_kept_flagged_and_listed(tmp_path):
    out = tmp_path / "r.mcap"
    sink = McapSink(RecordOptions(out=out, viz=False), "p")
    key = topics.STATE.key("p", vehicle="alpha")
    sink.write(_raw(key, b"{broken", "application/json;AgentState/1", 5))
    good = agent_state(1)
    sink.write(_raw(key, codec.encode(good), codec.encoding_of(good), 6))
    sink.write(_raw("p/somewhere/else", b"\x01\x02", "application/octet-stream", 7))
    sink.close()
    msgs = list(mcapfile.read_messages(out))
    assert [(m.topic, m.rejected) for m in msgs] == [(key, True), (key, False), ("p/somewhere/else", True)]
    assert msgs[0].data == b"{broken"
    d = mcapfile.info(out)
    assert "NotJson" in d["metadata"][REJECTED][key]
    assert "REJECTED" in mcapfile.format_info(d)


def test_info_refuses_a_file_that_is_not_mcap(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(mcapfile.RecordingError):
        mcapfile.info(bad)


def test_remap():
    assert remap_topic("a/alpha/state", [("a", "b")]) == "b/alpha/state"
    assert remap_topic("ab/alpha/state", [("a", "b")]) == "ab/alpha/state"
    assert remap_topic("a/alpha/state", [("a/alpha", "a/gamma")]) == "a/gamma/state"


@pytest.mark.service
def test_replay_rate_offset_topics_and_remap(tmp_path):
    out = tmp_path / "src.mcap"
    sink = McapSink(RecordOptions(out=out, viz=False), "p")
    for i in range(10):  # 10 messages over 0.9 s of recorded time, two keys
        msg = agent_state(i) if i % 2 == 0 else service_status(i)
        key = topics.STATE.key("p", vehicle="alpha") if i % 2 == 0 else topics.STATUS.key("p", service="x")
        sink.write(_raw(key, codec.encode(msg), codec.encoding_of(msg), 1_000_000_000 + i * 100_000_000))
    sink.close()
    a = bus.open_session(BusSettings(prefix="q"))
    got: list[tuple[str, float]] = []
    done = threading.Event()
    sub = bus.Subscription(a, "q/**", lambda k, s: (got.append((k, time.monotonic())), done.set()), raw=True)
    try:
        t0 = time.monotonic()
        sent = replay(
            a, ReplayOptions(path=out, rate=3.0, start_offset=0.3, key_exprs=("p/alpha/**",), remap=(("p", "q"),))
        )
        elapsed = time.monotonic() - t0
        assert done.wait(5)
        deadline = time.monotonic() + 5
        while len(got) < sent and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        sub.close()
        a.close()
    assert sent == 3  # states at 0.4, 0.6, 0.8 s (0.0 and 0.2 are before the offset)
    assert [k for k, _ in got] == ["q/alpha/state"] * 3
    assert 0.4 / 3 * 0.8 <= elapsed <= 0.5 / 3 * 1.5 + 0.5  # (0.8 - 0.4) s of recording at rate 3


def test_write_behind_file_keeps_order_and_offsets_and_drains(tmp_path):
    path = tmp_path / "f.bin"
    f = WriteBehindFile(path, max_pending=1000)  # small: writers block and wait for the disk thread
    parts = [bytes([i]) * (300 + i) for i in range(50)]
    offsets = []
    for p in parts[:25]:
        f.write(p)
        offsets.append(f.tell())
    assert f.drain(timeout=10)
    assert path.read_bytes() == b"".join(parts[:25])  # drained: everything accepted is in the file
    for p in parts[25:]:
        f.write(memoryview(p))
        offsets.append(f.tell())
    f.close()
    assert path.read_bytes() == b"".join(parts)
    assert offsets == list(itertools.accumulate(len(p) for p in parts))


@pytest.mark.parametrize("direct", [True, False])
def test_write_behind_file_writes_every_byte_in_place_direct_or_buffered(tmp_path, monkeypatch, direct):
    if not direct:
        monkeypatch.delattr(os, "O_DIRECT", raising=False)  # as on a system without it: page cache only
    path = tmp_path / "f.bin"
    f = WriteBehindFile(path, max_pending=3 * STAGE)
    if direct and f._disk.direct_fd is None:
        pytest.skip(f"{tmp_path} refuses O_DIRECT: only the buffered path can be tested here")
    rng = random.Random(7)
    sizes = [1, ALIGN - 1, 1, ALIGN, ALIGN + 1, 3 * ALIGN + 17, STAGE - 5, 11, STAGE + ALIGN + 3, 2 * STAGE, 100]
    parts = [rng.randbytes(n) for n in sizes]
    accepted = b""
    for k, part in enumerate(parts):
        f.write(part)
        accepted += part
        if k % 3 == 2:  # between batches, a reader sees exactly the bytes accepted
            assert f.drain(timeout=30)
            assert os.path.getsize(path) == len(accepted) and path.read_bytes() == accepted
    f.close()
    assert path.read_bytes() == accepted


def test_write_behind_file_raises_a_disk_error_on_the_next_call(tmp_path):
    class Full:
        def write(self, _batch: list[bytes]) -> None:
            raise OSError(28, "No space left on device")

        def close(self) -> None: ...

    f = WriteBehindFile(tmp_path / "f.bin")
    f._disk.close()
    f._disk = Full()  # type: ignore[assignment]
    f.write(b"x" * 10)
    with pytest.raises(OSError, match="No space left"):
        f.drain(timeout=10)
    with pytest.raises(OSError, match="No space left"):
        f.flush()
    with pytest.raises(OSError, match="No space left"):
        f.write(b"y")
    with pytest.raises(OSError):
        f.close()
