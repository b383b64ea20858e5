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
