"""Service level, a real planner process: its candidate stream and its ``planner/plan`` queryable number their
messages from one counter, so a candidate set's seq names one set (the vehicles' reach answers key on it)."""

from __future__ import annotations

import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from procs import Process, wait_alive

from schemas import topics
from schemas.arrays import PackedPoints
from schemas.messages import GraspCandidates, PipeCloud, PlanRequest
from services import bus
from services.testing.scans import half_visible_pipe

pytestmark = [pytest.mark.service]


def _points() -> PackedPoints:
    xyz = half_visible_pipe(0.05, 2.0, n_points=3000, seed=4).points
    return PackedPoints.from_xyz_rgb(xyz, np.full((len(xyz), 3), 200, dtype=np.uint8))


def test_stream_and_queryable_answered_at_once_never_share_a_seq(router, prefix, session, tmp_path: Path) -> None:
    planner = Process(["planner", "--connect", router, "--prefix", prefix], tmp_path, "planner")
    try:
        wait_alive(session, prefix, "planner")
        points = _points()
        cond = threading.Condition()
        stream: list[int] = []

        def on_candidates(_key: str, m: GraspCandidates) -> None:
            with cond:
                stream.append(m.seq)
                cond.notify_all()

        sub = bus.Subscription(session, topics.CANDIDATES.key(prefix), on_candidates, model=GraspCandidates)
        pub = bus.Publisher(session, topics.PIPE.key(prefix), PipeCloud)
        pipe = PipeCloud(stamp=time.time_ns(), sources=("alpha",), source_stamps=(1,), found=True, points=points,
                         stages=())
        replies: list[int] = []

        def ask() -> None:  # keeps the queryable's worker planning while the stream's worker plans too
            for _ in range(12):
                replies.append(bus.request(session, topics.PLAN_QUERY.key(prefix), PlanRequest(points=points),
                                           GraspCandidates, timeout=60).seq)  # fmt: skip

        asker = threading.Thread(target=ask)
        asker.start()
        sent = 0
        while asker.is_alive() or sent < 12:
            pub.put(pipe)  # one pipe at a time: each is planned (a keep-newest slot drops nothing)
            sent += 1
            with cond:
                assert cond.wait_for(lambda n=sent: len(stream) >= n, 60), f"{len(stream)} of {sent} sets streamed"
        asker.join(60)
        everything = stream + replies
        twice = {seq: n for seq, n in Counter(everything).items() if n > 1}
        assert not twice, f"seqs handed out twice: {twice} (stream {stream}, replies {replies})"
        assert stream == sorted(stream)
        for e in (pub, sub):
            e.close()
    finally:
        planner.stop()
