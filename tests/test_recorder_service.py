"""Service level: the recorder CLI process, a publisher process, SIGINT, kill -9 + recover, record-replay-record."""

from __future__ import annotations

import signal
import sys
from pathlib import Path

import pytest
from factories import message_mix
from procs import Process, start, wait_alive

from schemas import codec
from schemas.messages import CameraCloud
from services import bus, mcapfile

pytestmark = [pytest.mark.service]


def _publisher(procs: list[Process], tmp: Path, router: str, prefix: str, *extra: str) -> Process:
    script = str(Path(__file__).with_name("busproc.py"))
    return start(
        procs,
        tmp,
        f"pub{len(procs)}",
        [script, "--connect", router, "--prefix", prefix, "--wait-for", "recorder", *extra],
        module=False,
    )


def test_recorder_keeps_every_message_byte_for_byte(tmp_path, router, prefix, session, procs):
    out = tmp_path / "mission.mcap"
    rec = start(procs, tmp_path, "recorder", ["record", str(out), "--connect", router, "--prefix", prefix])
    wait_alive(session, prefix, "recorder")
    pub = _publisher(procs, tmp_path, router, prefix, "--clouds", "3", "--small", "12")
    assert pub.wait(120) == 0, pub.stderr
    expected = [(k, codec.encode(m)) for k, m in message_mix(prefix, 3, 12)]
    assert sum(len(p) for _, p in expected if "camera" in _) > 15e6  # three ~5 MB clouds went through
    # The publisher has returned, but its last messages may still be in flight: stop the recorder only once it
    # counts them all (its status carries the count), with a deadline.
    _wait_recorded(session, prefix, len(expected))
    assert rec.stop() == 0, rec.stderr
    data_keys = {k for k, _ in expected}
    got = [(m.topic, m.data) for m in mcapfile.read_messages(out) if m.topic in data_keys]
    # Byte for byte, nothing missing or extra, and in order on every key. Zenoh orders each publisher's
    # stream; across keys a 5 MB cloud and a small status may arrive either way round.
    assert _per_key(got) == _per_key(expected)
    assert len(got) == len(expected)
    d = mcapfile.info(out)
    assert d["metadata"]["twingrasp.mission"]["prefix"] == prefix
    assert {c["schema"] for c in d["channels"] if c["topic"] in data_keys} == {
        "AgentState",
        "ServiceStatus",
        "CameraCloud",
    }


def _per_key(messages: list[tuple[str, bytes]]) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    for key, data in messages:
        out.setdefault(key, []).append(data)
    return out


def _wait_recorded(session: object, prefix: str, n: int, timeout: float = 60.0) -> None:
    """Wait until the recorder's status reports at least n recorded messages of the publisher's keys."""
    import threading

    from schemas.messages import ServiceStatus
    from schemas.topics import STATUS

    done = threading.Event()
    seen = {"n": 0}

    def on_status(_key: str, st: ServiceStatus) -> None:
        seen["n"] = st.counters.get("recorded", 0)
        if seen["n"] >= n:
            done.set()

    sub = bus.Subscription(session, STATUS.key(prefix, service="recorder"), on_status, model=ServiceStatus)  # type: ignore[arg-type]
    try:
        assert done.wait(timeout), f"recorder recorded {seen['n']} < {n} after {timeout} s"
    finally:
        sub.close()


def test_kill_9_then_recover_keeps_everything_up_to_the_last_flush(tmp_path, router, prefix, session, procs):
    out = tmp_path / "broken.mcap"
    rec = start(procs, tmp_path, "recorder", ["record", str(out), "--connect", router, "--prefix", prefix])
    wait_alive(session, prefix, "recorder")
    pub = _publisher(procs, tmp_path, router, prefix, "--clouds", "2", "--small", "10")
    assert pub.wait(120) == 0, pub.stderr
    expected = [(k, codec.encode(m)) for k, m in message_mix(prefix, 2, 10)]
    _wait_recorded(session, prefix, len(expected))
    # The recorder counts a message when it has written it; the flusher runs at least once a second. Wait for
    # the file to hold all of them (the writer's buffered chunk lands on disk within flush_period).
    _wait_file_has(out, prefix, len(expected))
    rec.signal(signal.SIGKILL)
    rec.wait(10)
    with pytest.raises(mcapfile.RecordingError):
        mcapfile.info(out)  # no summary: the file was never finished
    fixed = tmp_path / "fixed.mcap"
    report = mcapfile.recover(out, fixed)
    data_keys = {k for k, _ in expected}
    got = [(m.topic, m.data) for m in mcapfile.read_messages(fixed) if m.topic in data_keys]
    assert _per_key(got) == _per_key(expected)
    assert report.messages >= len(expected)
    assert mcapfile.info(fixed)["messages"] == report.messages


def _wait_file_has(path: Path, prefix: str, n: int, timeout: float = 10.0) -> None:
    import time

    deadline = time.monotonic() + timeout
    count = -1
    while time.monotonic() < deadline:
        scratch = path.with_suffix(".probe.mcap")
        rep = mcapfile.recover(path, scratch)
        count = sum(v for k, v in rep.per_topic.items() if not k.endswith("recorder/status"))
        if count >= n:
            return
        time.sleep(0.2)
    raise AssertionError(f"{path} holds {count} < {n} messages after {timeout} s")


def test_record_replay_record_keeps_order_and_timing(tmp_path, router, prefix, session, procs):
    first = tmp_path / "first.mcap"
    rec = start(procs, tmp_path, "rec1", ["record", str(first), "--connect", router, "--prefix", prefix])
    wait_alive(session, prefix, "recorder")
    pub = _publisher(procs, tmp_path, router, prefix, "--clouds", "2", "--small", "15", "--period", "0.04")
    assert pub.wait(120) == 0, pub.stderr
    expected = message_mix(prefix, 2, 15)
    _wait_recorded(session, prefix, len(expected))
    assert rec.stop() == 0
    data_keys = {k for k, _ in expected}

    second = tmp_path / "second.mcap"
    rec2 = start(
        procs,
        tmp_path,
        "rec2",
        [
            "record",
            str(second),
            "--connect",
            router,
            "--prefix",
            prefix,
            "--topics",
            f"{prefix}/alpha/**",
            f"{prefix}/beta/**",
            f"{prefix}/planner/**",
        ],
    )
    wait_alive(session, prefix, "recorder")
    rp = start(
        procs,
        tmp_path,
        "replay",
        [
            "replay",
            str(first),
            "--connect",
            router,
            "--prefix",
            prefix,
            "--wait-for",
            "recorder",
            "--topics",
            f"{prefix}/alpha/**",
            f"{prefix}/beta/**",
            f"{prefix}/planner/**",
        ],
    )
    assert rp.wait(120) == 0, rp.stderr
    _wait_recorded(session, prefix, len(expected))
    assert rec2.stop() == 0
    a = [m for m in mcapfile.read_messages(first) if m.topic in data_keys]
    b = [m for m in mcapfile.read_messages(second) if m.topic in data_keys]
    assert _per_key([(m.topic, m.data) for m in a]) == _per_key([(m.topic, m.data) for m in b])
    assert len(a) == len(b)
    span_a = (a[-1].log_time - a[0].log_time) / 1e9
    span_b = (b[-1].log_time - b[0].log_time) / 1e9
    assert span_a > 1.0
    assert abs(span_b - span_a) <= 0.1 * span_a, (span_a, span_b)
    # relative timing of every message (paired on its key, in order) within 10% of the span
    times_a: dict[str, list[int]] = {}
    times_b: dict[str, list[int]] = {}
    for m in a:
        times_a.setdefault(m.topic, []).append(m.log_time - a[0].log_time)
    for m in b:
        times_b.setdefault(m.topic, []).append(m.log_time - b[0].log_time)
    for key, ta in times_a.items():
        for da, db in zip(ta, times_b[key], strict=True):
            assert abs(da - db) / 1e9 <= 0.1 * span_a, (key, da / 1e9, db / 1e9)


def test_packed_clouds_are_recorded_as_received_replayed_as_received_and_reported(tmp_path, router, prefix, session,
                                                                                   procs):  # fmt: skip
    """Camera clouds in their wire format (packed): kept byte for byte on a ``twingrasp-packed`` channel with their
    own Zenoh encoding, listed by ``info``, decoded from the file into the model they were, re-published as they
    were by ``replay``, drawn on ``viz/camera/<vehicle>``, and salvaged by ``recover``."""
    first = tmp_path / "packed.mcap"
    rec = start(procs, tmp_path, "rec1", ["record", str(first), "--connect", router, "--prefix", prefix])
    wait_alive(session, prefix, "recorder")
    pub = _publisher(procs, tmp_path, router, prefix, "--clouds", "2", "--small", "6", "--wire")
    assert pub.wait(120) == 0, pub.stderr
    mix = message_mix(prefix, 2, 6)
    expected = [(k, codec.encode_wire(m)) for k, m in mix]
    _wait_recorded(session, prefix, len(expected))
    assert rec.stop() == 0, rec.stderr
    cam_key = next(k for k, m in mix if isinstance(m, CameraCloud))
    got = [m for m in mcapfile.read_messages(first) if m.topic in {k for k, _ in expected}]
    assert _per_key([(m.topic, m.data) for m in got]) == _per_key(expected)
    clouds = [m for m in got if m.topic == cam_key]
    assert len(clouds) == 2 and all(m.zenoh_encoding == codec.packed_encoding_of(CameraCloud) for m in clouds)
    originals = [m for _, m in mix if isinstance(m, CameraCloud)]
    assert [codec.decode(m.data, CameraCloud, encoding=m.zenoh_encoding) for m in clouds] == originals

    d = mcapfile.info(first)
    (cam,) = [c for c in d["channels"] if c["topic"] == cam_key]
    assert (cam["schema"], cam["message_encoding"], cam["messages"]) == ("CameraCloud", "twingrasp-packed", 2)
    assert not cam["rejected"] and not cam["unsupported"]
    views = [c for c in d["channels"] if c["topic"] == f"{prefix}/viz/camera/beta"]
    assert views and views[0]["schema"] == "foxglove.PointCloud" and views[0]["message_encoding"] == "json"
    assert f"{cam_key}" in mcapfile.format_info(d) and "CameraCloud" in mcapfile.format_info(d)

    second = tmp_path / "again.mcap"
    rec2 = start(procs, tmp_path, "rec2", ["record", str(second), "--connect", router, "--prefix", prefix,
                                            "--topics", cam_key])  # fmt: skip
    wait_alive(session, prefix, "recorder")
    rp = start(procs, tmp_path, "replay", ["replay", str(first), "--connect", router, "--prefix", prefix,
                                           "--wait-for", "recorder", "--topics", cam_key])  # fmt: skip
    assert rp.wait(120) == 0, rp.stderr
    _wait_recorded(session, prefix, 2)
    assert rec2.stop() == 0, rec2.stderr
    again = [m for m in mcapfile.read_messages(second) if m.topic == cam_key]
    assert [(m.data, m.zenoh_encoding) for m in again] == [(m.data, m.zenoh_encoding) for m in clouds]

    cut = tmp_path / "cut.mcap"
    cut.write_bytes(first.read_bytes()[: first.stat().st_size - 100])  # no footer, no summary
    fixed = tmp_path / "fixed.mcap"
    report = mcapfile.recover(cut, fixed)
    assert report.per_topic.get(cam_key) == 2
    kept = [m for m in mcapfile.read_messages(fixed) if m.topic == cam_key]
    assert [codec.decode(m.data, m.zenoh_encoding) for m in kept] == originals


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-v"]))
