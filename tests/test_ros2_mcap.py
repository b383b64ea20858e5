"""The ROS 2 MCAP: ``twingrasp export-ros2`` on a sample mission opens with mcap-ros2-support's reader, every
message decodes (there and with rosbags), and the file has what rosbag2's MCAP reader needs."""

from __future__ import annotations

import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from services import mcapfile
from services.ros2 import rostypes
from services.ros2.mcap_export import export_recording

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.service  # the fixture runs twingrasp export-ros2


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("ros2mcap") / "clean_ros2.mcap"
    run = subprocess.run(
        [sys.executable, "-m", "services", "export-ros2", str(ROOT / "recordings" / "clean.mcap"), str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    return out, run.stdout


def test_every_message_decodes_with_mcap_ros2_support_and_with_rosbags(exported: tuple[Path, str]):
    path, stdout = exported
    n_written = int(stdout.split()[1])
    with open(path, "rb") as f:
        raw = [(ch.topic, msg.data) for _, ch, msg in make_reader(f).iter_messages(log_time_order=True)]
    counts: Counter[str] = Counter()
    with open(path, "rb") as f:  # mcap-ros2-support's reader decodes every message, or raises
        decoded = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(log_time_order=True))
    assert len(decoded) == len(raw) == n_written > 100
    for (schema, channel, message, ros_msg), (topic, data) in zip(decoded, raw, strict=True):
        assert channel.topic == topic and schema is not None
        counts[schema.name] += 1
        again = rostypes.deserialize(data, schema.name)  # and rosbags, on the same bytes
        if hasattr(ros_msg, "header"):
            assert again.header.frame_id == ros_msg.header.frame_id
            assert message.publish_time == rostypes.ns_of(again.header.stamp)
        if schema.name == rostypes.POINTCLOUD2:
            assert bytes(ros_msg.data) == again.data.tobytes() and ros_msg.width == again.width
        if schema.name == rostypes.MARKER_ARRAY:
            assert len(ros_msg.markers) == len(again.markers)
    assert set(counts) == set(rostypes.EXPORTED_TYPES)


def test_the_file_follows_the_ros2_profile(exported: tuple[Path, str]):
    path, _ = exported
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None  # rosbag2's reader needs the Statistics
    assert summary.statistics.message_count > 100
    for schema in summary.schemas.values():
        assert schema.encoding == "ros2msg" and schema.data.decode() == rostypes.msgdef(schema.name)
    for ch in summary.channels.values():
        assert ch.message_encoding == "cdr"
        assert ch.metadata["offered_qos_profiles"] == "[]"
        assert ch.metadata["topic_type_hash"] == rostypes.type_hash(summary.schemas[ch.schema_id].name)
    topics = {ch.topic for ch in summary.channels.values()}
    assert {"/tf", "/twingrasp/scene", "/twingrasp/perception/pipe", "/twingrasp/planner/candidates"} <= topics


def test_log_times_are_the_recordings_own(exported: tuple[Path, str], tmp_path: Path):
    path, _ = exported
    src_times = {m.log_time for m in mcapfile.read_messages(ROOT / "recordings" / "clean.mcap")}
    with open(path, "rb") as f:
        times = [msg.log_time for _, _, msg in make_reader(f).iter_messages()]
    assert times and set(times) <= src_times and times == sorted(times)
    report = export_recording(ROOT / "recordings" / "short_pipe.mcap", tmp_path / "short.mcap")
    assert sum(report.written.values()) > 0 and not report.rejected
