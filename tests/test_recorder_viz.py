"""The recorder writes Foxglove views beside the messages, valid against Foxglove's published schemas."""

from __future__ import annotations

import json
import time
from pathlib import Path

import jsonschema
import numpy as np
from factories import agent_state

from schemas import codec, topics
from schemas.arrays import PackedPoints
from schemas.messages import PipeCloud
from services import bus, mcapfile
from services.recorder import McapSink, RecordOptions

SCHEMAS = Path(__file__).parent / "data" / "foxglove"


def _sample(key: str, msg) -> bus.RawSample:  # type: ignore[no-untyped-def]
    return bus.RawSample(key, codec.encode(msg), codec.encoding_of(msg), time.time_ns(), None)


def test_recorded_viz_channels_validate(tmp_path):
    pipe = PipeCloud(
        stamp=5,
        sources=("alpha",),
        source_stamps=(5,),
        found=True,
        points=PackedPoints.from_xyz_rgb(
            np.random.default_rng(0).normal(size=(50, 3)), np.full((50, 3), 200, np.uint8)
        ),
        stages=(),
    )
    out = tmp_path / "v.mcap"
    sink = McapSink(RecordOptions(out=out), "p")
    sink.write(_sample(topics.PIPE.key("p"), pipe))
    sink.write(_sample(topics.STATE.key("p", vehicle="alpha"), agent_state(1)))
    sink.close()
    msgs = list(mcapfile.read_messages(out))
    viz = [m for m in msgs if "/viz/" in m.topic]
    assert {m.schema for m in viz} >= {"foxglove.PointCloud", "foxglove.SceneUpdate", "foxglove.FrameTransforms"}
    for m in viz:
        schema = json.loads((SCHEMAS / f"{m.schema.removeprefix('foxglove.')}.json").read_text())
        jsonschema.validate(json.loads(m.data), schema)
    cloud = next(json.loads(m.data) for m in viz if m.schema == "foxglove.PointCloud")
    assert cloud["point_stride"] == 16 and cloud["frame_id"] == "world"
    assert [m.topic for m in msgs if "/viz/" not in m.topic] == [
        topics.PIPE.key("p"),
        topics.STATE.key("p", vehicle="alpha"),
    ]
    sink2 = McapSink(RecordOptions(out=tmp_path / "n.mcap", viz=False), "p")
    sink2.write(_sample(topics.PIPE.key("p"), pipe))
    sink2.close()
    assert [m.topic for m in mcapfile.read_messages(tmp_path / "n.mcap")] == [topics.PIPE.key("p")]


def test_views_are_drawn_at_most_viz_rate_per_key_and_every_plan(tmp_path):
    pipe = PipeCloud(
        stamp=5, sources=("alpha",), source_stamps=(5,), found=True,
        points=PackedPoints.from_xyz_rgb(np.zeros((3, 3))), stages=(),
    )  # fmt: skip
    out = tmp_path / "r.mcap"
    sink = McapSink(RecordOptions(out=out, viz_rate=2.0), "p")
    t0 = 1_000_000_000_000
    for i in range(10):  # 10 Hz for 1 s, by receive time
        for key, msg in ((topics.PIPE.key("p"), pipe), (topics.STATE.key("p", vehicle="alpha"), agent_state(i))):
            raw = _sample(key, msg)
            sink.write(bus.RawSample(raw.key, raw.payload, raw.encoding, t0 + i * 100_000_000, None))
    sink.close()
    msgs = list(mcapfile.read_messages(out))
    assert sum(1 for m in msgs if m.topic == topics.PIPE.key("p")) == 10  # every message is recorded
    assert sum(1 for m in msgs if m.topic == "p/viz/pipe_cloud") == 2  # at 0 and 0.5 s
    assert sum(1 for m in msgs if m.topic == "p/viz/vehicles") == 2
    assert sink.viz_skipped == 16
