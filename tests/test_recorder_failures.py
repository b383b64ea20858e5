"""Service level: a recorder that cannot write says so (degraded, ErrorReport, non-zero exit); --overwrite; a
recorder with a small memory budget sheds camera frames by its policy and keeps everything else."""

from __future__ import annotations

import threading
import time

import pytest
from factories import agent_state, camera_cloud
from procs import start, wait_alive

from schemas import codec, topics
from schemas.messages import CameraCloud, ErrorReport, ServiceStatus
from services import bus, mcapfile
from services.recorder import RECORDER_METADATA, Recorder, RecordOptions
from services.settings import BusSettings

pytestmark = [pytest.mark.service]


def test_a_full_disk_degrades_the_recorder_reports_it_and_exits_non_zero(tmp_path, router, prefix, session, procs):
    statuses: list[ServiceStatus] = []
    reports: list[ErrorReport] = []
    got = threading.Condition()

    def on(bucket: list, m: object) -> None:  # type: ignore[type-arg]
        with got:
            bucket.append(m)
            got.notify_all()

    subs = [
        bus.Subscription(
            session, topics.STATUS.key(prefix, service="recorder"), lambda k, m: on(statuses, m), model=ServiceStatus
        ),
        bus.Subscription(
            session, topics.ERROR.key(prefix, service="recorder"), lambda k, m: on(reports, m), model=ErrorReport
        ),
    ]
    rec = start(
        procs, tmp_path, "recorder", ["record", "/dev/full", "--overwrite", "--connect", router, "--prefix", prefix]
    )
    try:
        # The header alone fails to reach /dev/full: the recorder stops within its flush period, before any input.
        with got:
            assert got.wait_for(lambda: reports and any(s.state.value == "degraded" for s in statuses), 30), rec.stderr
        assert rec.wait(30) == 1
    finally:
        for s in subs:
            s.close()
    degraded = next(s for s in statuses if s.state.value == "degraded")
    assert "No space left on device" in degraded.detail
    assert reports[0].kind == "WriteFailed" and "No space left on device" in reports[0].detail
    assert "Traceback" not in rec.stderr
    assert "error: writing /dev/full failed: No space left on device" in rec.stderr


def test_overwrite_replaces_an_existing_recording(tmp_path, router, prefix, session, procs):
    out = tmp_path / "m.mcap"
    out.write_bytes(b"old")
    rec = start(procs, tmp_path, "r", ["record", str(out), "--overwrite", "--connect", router, "--prefix", prefix])
    wait_alive(session, prefix, "recorder")
    assert rec.stop() == 0, rec.stderr
    assert mcapfile.info(out)["metadata"]["twingrasp.mission"]["prefix"] == prefix


def test_a_small_budget_sheds_camera_frames_keeps_every_state_and_counts_both(tmp_path, router, session):
    """16 MiB budget: room for one 640x480 cloud at a time. Clouds published back to back outrun the writer."""
    settings = BusSettings(connect=(router,), prefix="p")
    pub_session = bus.open_session(settings)
    out = tmp_path / "budget.mcap"
    recorder = Recorder(session, settings, RecordOptions(out=out, viz=False, memory_budget=16 * 2**20))
    n_clouds, n_states = 12, 40
    try:
        cloud = codec.encode_wire(camera_cloud(0))  # packed, as the publisher's encoding says
        cam = bus.Publisher(pub_session, topics.CAMERA.key("p", vehicle="alpha"), CameraCloud)
        state = bus.Publisher(pub_session, topics.STATE.key("p", vehicle="alpha"), type(agent_state(0)))
        deadline = time.monotonic() + 10
        while recorder.received == 0 and time.monotonic() < deadline:  # the route is up once one sample arrives
            state.put(agent_state(0))
            time.sleep(0.05)
        for i in range(n_clouds):
            cam.put_raw(cloud)
            state.put(agent_state(i + 1))
        for i in range(n_states - n_clouds):
            state.put(agent_state(100 + i))
        expected = state.sent + cam.sent
        deadline = time.monotonic() + 30
        while recorder.received < expected and time.monotonic() < deadline:
            time.sleep(0.05)  # polling a counter with a deadline
        assert recorder.received == expected
        cam.close()
        state.close()
    finally:
        recorder.close()
        pub_session.close()
    msgs = list(mcapfile.read_messages(out, include_shed=True))
    cam_key = topics.CAMERA.key("p", vehicle="alpha")
    recorded = sum(1 for m in msgs if m.topic == cam_key and not m.shed)
    shed = sum(1 for m in msgs if m.topic == cam_key and m.shed)
    assert recorded + shed == n_clouds and shed >= 1, (recorded, shed)
    assert recorder.queue.stats.shed == {cam_key: shed}
    assert sum(1 for m in msgs if m.topic.endswith("/state")) == state.sent  # every state kept
    assert recorder.queue.stats.peak_bytes <= recorder.queue.budget
    meta = mcapfile.info(out)["metadata"][RECORDER_METADATA]
    assert meta[cam_key] == f"recorded {recorded}, shed {shed}"
    assert "shed" in meta["policy"] and meta["memory_budget_bytes"] == str(16 * 2**20)
