"""``twingrasp record OUT.mcap --ros2 ROS.mcap``: the live mission also lands in a ros2-profile MCAP."""

from __future__ import annotations

import threading
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from procs import Process, wait_alive
from test_ros2_bridge import recorded_samples

from schemas import topics
from schemas.messages import ServiceStatus
from services import bus, mcapfile
from services.ros2 import rostypes

pytestmark = [pytest.mark.service]


def test_record_writes_the_ros2_copy_as_it_goes(router: str, session: object, prefix: str, tmp_path: Path,
                                                procs: list[Process]):  # fmt: skip
    out, ros_out = tmp_path / "mission.mcap", tmp_path / "mission_ros2.mcap"
    rec = Process(
        ["record", str(out), "--ros2", str(ros_out), "--connect", router, "--prefix", prefix], tmp_path, "rec"
    )
    procs.append(rec)  # killed at the end if an assert below fails before its stop
    wait_alive(session, prefix, "recorder")
    cond = threading.Condition()
    recorded = [0]

    def on_status(_key: str, m: ServiceStatus) -> None:
        with cond:
            recorded[0] = m.counters.get("recorded", 0)
            cond.notify_all()

    status = bus.Subscription(session, topics.STATUS.key(prefix, service="recorder"), on_status,  # type: ignore[arg-type]
                              model=ServiceStatus)  # fmt: skip
    samples = recorded_samples()
    for key, m in samples.values():
        pub = bus.Publisher(session, f"{prefix}/{key}", type(m))  # type: ignore[arg-type]
        pub.put(m)
        pub.close()
    with cond:  # the main recording has them all (the ros2 copy is written by the same process, as they come)
        assert cond.wait_for(lambda: recorded[0] >= len(samples), 30), recorded
    status.close()
    assert rec.stop() == 0, rec.stderr
    assert len([m for m in mcapfile.read_messages(out) if not m.topic.endswith("/status")]) >= len(samples)
    with open(ros_out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        got = Counter((ch.topic, s.name) for s, ch, _, _ in reader.iter_decoded_messages())
    assert {t for t, _ in got} >= {"/tf", "/twingrasp/scene", "/twingrasp/perception/pipe",
                                   "/twingrasp/planner/candidates", "/twingrasp/alpha/camera/points"}  # fmt: skip
    assert {n for _, n in got} == set(rostypes.EXPORTED_TYPES)
