"""A large message written as its own chunk (services.mcapchunk): the same MCAP as mcap's own writer makes,
readable by every reader, kept by ``recover``."""

from __future__ import annotations

import io
import os
import random
import struct
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from schemas import topics
from services import bus, mcapchunk, mcapfile
from services.recorder import McapSink, RecordOptions

CHUNK = 4096


def _writer(out: io.BytesIO, compression: CompressionType = CompressionType.NONE) -> tuple[Writer, int, int]:
    w = Writer(out, chunk_size=CHUNK, compression=compression)
    w.start(profile="test", library="test")
    schema = w.register_schema(name="blob", encoding="jsonschema", data=b"{}")
    return w, schema, w.register_channel(topic="a", message_encoding="json", schema_id=schema)


def _large_only(direct: bool) -> bytes:
    """Large messages on two channels, the second registered between them."""
    out = io.BytesIO()
    w, schema, a = _writer(out)
    add = mcapchunk.add_large if direct else None
    payloads = [random.Random(i).randbytes(CHUNK + 17 * i) for i in range(4)]
    b = None
    for i, data in enumerate(payloads):
        if i == 2:
            b = w.register_channel(topic="b", message_encoding="json", schema_id=schema)
        channel = a if b is None or i % 2 else b
        if add is not None:
            add(w, channel, 10 + i, data, 100 + i, i)
        else:
            w.add_message(channel_id=channel, log_time=10 + i, data=data, publish_time=100 + i, sequence=i)
    w.finish()
    return out.getvalue()


def test_large_messages_make_the_same_file_as_mcap_s_own_writer():
    assert mcapchunk.supports(_writer(io.BytesIO())[0])
    ours, theirs = _large_only(True), _large_only(False)
    assert ours == theirs  # byte for byte: records, CRCs, message indexes and the summary
    assert [c.topic for _, c, _ in _messages(ours)] == ["a", "a", "b", "a"]


def _messages(data: bytes) -> list:
    return list(make_reader(io.BytesIO(data), validate_crcs=True).iter_messages(log_time_order=False))


def test_small_and_large_interleaved_read_back_in_order_by_every_reader(tmp_path: Path):
    out = io.BytesIO()
    w, schema, a = _writer(out)
    sent = []
    for i in range(12):
        large = i % 3 == 1
        data = os.urandom(CHUNK * 2 if large else 100 + i)
        if i == 7:
            a = w.register_channel(topic=f"late{i}", message_encoding="json", schema_id=schema)
        if large:
            mcapchunk.add_large(w, a, i, data, i, i)
        else:
            w.add_message(channel_id=a, log_time=i, data=data, publish_time=i, sequence=i)
        sent.append(data)
    w.finish()
    raw = out.getvalue()
    assert [m.data for _, _, m in _messages(raw)] == sent
    records = StreamReader(io.BytesIO(raw), skip_magic=False).records
    streamed = [r.data for r in records if type(r).__name__ == "Message"]
    assert streamed == sent  # a streaming reader meets every channel before its messages
    path = tmp_path / "x.mcap"
    path.write_bytes(raw)
    assert [r.data for r in mcapfile.read_messages(path)] == sent
    assert mcapfile.info(path)["messages"] == 12
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[: len(raw) * 2 // 3])  # a recorder killed mid-file
    report = mcapfile.recover(cut, tmp_path / "fixed.mcap")
    kept = [r.data for r in mcapfile.read_messages(tmp_path / "fixed.mcap")]
    assert kept and kept == sent[: len(kept)], report.summary()


@pytest.mark.parametrize("compression", [CompressionType.LZ4, CompressionType.ZSTD])
def test_compressed_chunks_are_left_to_mcap_s_writer(compression):
    assert not mcapchunk.supports(_writer(io.BytesIO(), compression)[0])


def test_a_writer_with_a_data_section_crc_is_left_to_mcap_s_writer():
    w = Writer(io.BytesIO(), chunk_size=CHUNK, compression=CompressionType.NONE, enable_data_crcs=True)
    assert not mcapchunk.supports(w)


def test_the_recorder_writes_camera_sized_samples_as_their_own_chunks(tmp_path: Path):
    out = tmp_path / "r.mcap"
    sink = McapSink(RecordOptions(out=out, viz=False, chunk_size=CHUNK), "p")
    assert sink._large_direct
    key = topics.CAMERA.key("p", vehicle="alpha")
    sent = [os.urandom(CHUNK * 3), os.urandom(50), os.urandom(CHUNK)]
    for i, data in enumerate(sent):  # not a CameraCloud: kept on the key's rejected channel, as received
        sink.write(bus.RawSample(key, data, "application/octet-stream", 1000 + i, None))
    sink.close()
    got = list(mcapfile.read_messages(out))
    assert [r.data for r in got] == sent
    s = make_reader(out.open("rb")).get_summary()
    assert s is not None and len(s.chunk_indexes) == 3


def test_a_field_the_record_cannot_hold_raises_before_anything_is_written():
    out = io.BytesIO()
    w, _, a = _writer(out)
    before = out.tell()
    with pytest.raises(struct.error):
        mcapchunk.add_large(w, 2**16, 1, bytes(CHUNK), 1, 0)  # a channel id beyond its 16 bits
    assert out.tell() == before
    mcapchunk.add_large(w, a, 1, bytes(CHUNK), 1, 0)
    w.finish()
    got = _messages(out.getvalue())
    assert len(got) == 1 and make_reader(io.BytesIO(out.getvalue())).get_summary().statistics.message_count == 1
