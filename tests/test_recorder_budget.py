"""The recorder's memory budget and its stated policy, as pure logic and through the sink into a real file."""

from __future__ import annotations

import json

from factories import agent_state

from schemas import codec, topics
from services import bus, mcapfile
from services.recorder import RECORDER_METADATA, SHED, McapSink, RecordOptions
from services.recordqueue import MARKER_BYTES, SampleQueue, ShedMarker, sniff_head

CAM = topics.CAMERA.key("p", vehicle="alpha")
STATE = topics.STATE.key("p", vehicle="alpha")


def _frame(seq: int, t: int, size: int = 1000) -> bus.RawSample:
    head = f'{{"schema_version":1,"stamp":{t + 7},"seq":{seq},"vehicle":"alpha","pad":"'.encode()
    return bus.RawSample(CAM, head + b"x" * (size - len(head) - 2) + b'"}', "application/json", t, None)


def _small(i: int, t: int) -> bus.RawSample:
    msg = agent_state(i)
    return bus.RawSample(STATE, codec.encode(msg), codec.encoding_of(msg), t, None)


def test_camera_frames_beyond_their_share_are_shed_newest_first_and_everything_else_kept():
    q = SampleQueue(budget=20_000, max_lag=60.0, reserve=12_000)  # cameras may use 8000 bytes
    t = 10**18
    kept = [q.put(_frame(i, t + i)) for i in range(12)]
    assert kept == [True] * 8 + [False] * 4  # the newest four are shed, the queued ones stay
    small = [q.put(_small(i, t + 20 + i)) for i in range(3)]
    assert all(small)
    assert q.stats.queued_bytes <= q.budget and q.stats.peak_bytes <= q.budget
    assert q.stats.shed == {CAM: 4} and q.stats.shed_by_reason == {"budget": 4}
    items = []
    while (item := q.get(timeout=0)) is not None:
        items.append(item)
    markers = [i for i in items if isinstance(i, ShedMarker)]
    assert [(m.seq, m.stamp, m.reason, m.size) for m in markers] == [
        (i, t + i + 7, "budget", 1000) for i in range(8, 12)
    ]
    assert q.stats.queued_bytes == 0


def test_a_writer_behind_by_more_than_max_lag_sheds_camera_frames_but_not_states():
    q = SampleQueue(budget=10**9, max_lag=0.5)
    t0 = 10**18
    assert q.put(_frame(0, t0))
    assert q.put(_frame(1, t0 + 400_000_000))  # the oldest has waited 0.4 s
    assert not q.put(_frame(2, t0 + 600_000_000))  # 0.6 s: shed
    assert q.put(_small(0, t0 + 700_000_000))  # a state is always kept
    assert q.stats.shed_by_reason == {"lag": 1}
    q.get(timeout=0)
    q.get(timeout=0)  # the writer caught up with the frames
    assert q.put(_frame(3, t0 + 800_000_000))  # oldest queued (the state) waited 0.1 s


def test_a_camera_key_message_smaller_than_its_marker_is_kept_though_the_writer_is_behind():
    # Shedding a payload no bigger than the marker that would stand for it saves nothing, and loses what the
    # message was (a malformed one on a camera key is the evidence of a fault). It is kept like a state.
    q = SampleQueue(budget=10**9, max_lag=0.5, reserve=0)
    t0 = 10**18
    assert q.put(_frame(0, t0))
    assert not q.put(_frame(1, t0 + 600_000_000))  # behind by 0.6 s: a frame is shed
    tiny = bus.RawSample(CAM, b"\x00not json{", "application/json", t0 + 700_000_000, None)
    assert q.put(tiny)
    assert q.stats.shed == {CAM: 1}
    full = SampleQueue(budget=2 * MARKER_BYTES, max_lag=60.0, reserve=2 * MARKER_BYTES)  # no camera share
    assert full.put(bus.RawSample(CAM, b"x" * MARKER_BYTES, "application/json", t0, None))
    assert not full.put(_frame(2, t0 + 1))


def test_non_camera_messages_are_bounded_too():
    q = SampleQueue(budget=5_000, max_lag=60.0)
    t = 10**18
    results = [q.put(_small(i, t + i)) for i in range(100)]
    assert False in results  # the budget holds whatever arrives
    assert q.stats.queued_bytes <= q.budget
    assert sum(q.stats.shed.values()) == results.count(False)


def test_sniff_head_reads_stamp_and_seq_of_the_top_level_only():
    payload = codec.encode(agent_state(42))
    msg = codec.decode(payload, type(agent_state(0)))
    assert sniff_head(payload) == (msg.stamp, 42)
    assert sniff_head(b"not json") == (0, 0)
    assert sniff_head(b'{"stamp":' + b"9" * 30 + b"}") == (0, 0)


def test_shed_frames_leave_markers_and_counts_in_the_file(tmp_path):
    out = tmp_path / "m.mcap"
    sink = McapSink(RecordOptions(out=out, viz=False), "p")
    sink.policy = "test policy"
    t = 10**18
    for i in range(5):
        sink.write(_small(i, t + i))
    sink.write_shed(ShedMarker(CAM, t + 10, t + 3, 17, 6_600_000, "lag"))
    sink.write_shed(ShedMarker(CAM, t + 11, t + 4, 18, 6_600_000, "budget"))
    sink.close()
    assert len(list(mcapfile.read_messages(out))) == 5  # markers are not messages to replay
    markers = [m for m in mcapfile.read_messages(out, include_shed=True) if m.shed]
    assert [(m.topic, m.sequence, m.publish_time, m.data) for m in markers] == [
        (CAM, 17, t + 3, b""),
        (CAM, 18, t + 4, b""),
    ]
    d = mcapfile.info(out)
    (shed_channel,) = [c for c in d["channels"] if c["shed"]]
    assert shed_channel["topic"] == CAM and shed_channel["messages"] == 2
    meta = d["metadata"][RECORDER_METADATA]
    assert meta["policy"] == "test policy"
    assert meta[CAM] == "recorded 0, shed 2" and meta[STATE] == "recorded 5, shed 0"
    assert meta["shed_total"] == "2" and meta["recorded_total"] == "5"
    assert SHED in json.dumps(mcapfile.info(out)["channels"]) or shed_channel["shed"]
    assert "SHED" in mcapfile.format_info(d)


def test_marker_cost_is_charged_to_the_budget():
    q = SampleQueue(budget=MARKER_BYTES * 2 + 1000, max_lag=60.0, reserve=0)
    t = 10**18
    assert q.put(_frame(0, t, size=1000))
    for i in range(1, 6):
        assert not q.put(_frame(i, t + i, size=1000))
    assert q.stats.queued_bytes <= q.budget
    assert q.stats.shed == {CAM: 5}  # counted even when no room is left for its marker


def test_a_burst_is_shed_by_the_writers_measured_speed_before_it_ages(monkeypatch):
    """Frames that arrive together all look fresh; the time the queue ahead of them needs is what counts."""
    clock = [100.0]
    monkeypatch.setattr("services.recordqueue.time.monotonic", lambda: clock[0])
    q = SampleQueue(budget=10**9, max_lag=0.5)
    t = 10**18
    for i in range(3):  # the writer drains 3 MB, 0.1 s per MB without waiting: 10 MB/s measured
        assert q.put(_frame(i, t, size=1 << 20))
    for _ in range(3):
        assert q.get(timeout=0) is not None
        clock[0] += 0.1
    assert q.get(timeout=0) is None
    expected = 1 / 200e6
    for _ in range(2):  # one sample per MiB drained without a pause: the 2nd and 3rd gets
        expected = 0.7 * expected + 0.3 * (0.1 / 2**20)
    assert abs(q.seconds_per_byte - expected) < 1e-12
    burst = [q.put(_frame(10 + i, t + i, size=1 << 20)) for i in range(12)]  # same instant: no age at all
    kept = burst.count(True)
    assert 0 < kept < 12 and burst == [True] * kept + [False] * (12 - kept)
    assert kept * (1 << 20) * q.seconds_per_byte <= 0.5 + (1 << 20) * q.seconds_per_byte
    assert q.stats.shed_by_reason == {"lag": 12 - kept}
