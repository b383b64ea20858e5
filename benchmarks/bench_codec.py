"""Codec benchmark: the camera clouds' wire formats, and a 480-candidate GraspCandidates, packed vs objects.

    python benchmarks/bench_codec.py [--quick] [--count 480] [--no-clouds] [--no-candidates] [--hops 30]

Clouds (first): a rendered 640x480 clean-tank CameraCloud and a 20k-point PipeCloud, as JSON with base64 inside
(the format before) and packed (schemas/packed.py: the JSON header, then the raw records): encode, decode,
decode + the views perception reads (``xyz32`` and the records); the recorder's choice (write the packed payload
as it is, or re-encode it to JSON); the camera view the recorder draws; and one hop of each payload from a client
through a router process to another client (``--hops`` samples of each, alternating), which is the transport part
of "frame published -> pipe received", with the packed payload also put from a Zenoh shared-memory buffer.

Version 1 held every candidate as a frozen model (a copy of that model is kept below, ``V1GraspCandidates``);
version 2 packs them as one record per candidate. Both messages carry the same candidates (a synthetic set of
``--count`` on a 2.5 m pipe). The process first imports what the assignment service imports (cvxpy, scipy,
zenoh, ...), so the cyclic collector has a service's heap to walk. Rows:

- ``v1 decode, collector on``: the objects with nothing done about the collector;
- ``v1 decode, heap frozen + collector paused``: what the services did for version 1 (``gc.freeze`` of the
  start-up heap, the collector paused while a large message decodes);
- ``v2 decode, collector on`` and ``v2 decode, heap frozen``: the packed message, with neither workaround and
  with the frozen heap (it should not matter any more);
- ``ReachReport ... answers``: a vehicle's answer for the same candidates, with and without the frozen heap.
  Version 2 packs each arm's answers as one record per candidate (``schemas/reach.py``); version 1 held one
  model per answer (run this file from a checkout before that change for its rows).

Each timing gives two rows, the wall time and the thread's CPU time (a shared machine adds waits for a core to
the first). Prints a median / p95 table and the JSON sizes; writes nothing.
"""

from __future__ import annotations

import argparse
import gc
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from timing import Table

from schemas import codec
from schemas.geometry import Pose, Vector3
from schemas.ints import I64, U63
from schemas.messages import GraspCandidates, Message, PipeModel, ReachReport

TABLE = Table()


class V1GraspScores(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    support: float = Field(ge=0, le=1)
    fit: float = Field(ge=0, le=1)
    com: float = Field(ge=0, le=1)
    normal: float = Field(ge=0, le=1)
    total: float = Field(ge=0, le=1)


class V1GraspCandidate(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    id: U63 = Field(ge=0)
    T_frame_grasp: Pose
    approach: Vector3
    closing: Vector3
    T_frame_pregrasp: Pose
    axial: float
    angle: float
    width: float = Field(ge=0)
    scores: V1GraspScores


class V1GraspCandidates(Message):
    """GraspCandidates version 1, as it was: a tuple of candidate models."""

    VERSION: ClassVar[int] = 1

    schema_version: I64 = 1
    frame_id: str = "world"
    pipe: PipeModel
    candidates: tuple[V1GraspCandidate, ...]
    pipe_stamp: U63 = Field(default=0, ge=0)
    seconds: float = Field(default=0.0, ge=0)
    note: str = ""


def as_v1(msg: GraspCandidates) -> V1GraspCandidates:
    """The same candidates as version-1 objects."""
    a = msg.arrays()
    approach, closing = a.approach(), a.closing()
    cands = []
    for i in range(len(a)):
        c = a.at(i)
        cands.append(
            V1GraspCandidate(
                id=c.id,
                T_frame_grasp=c.T_frame_grasp,
                approach=Vector3.of(approach[i]),
                closing=Vector3.of(closing[i]),
                T_frame_pregrasp=c.T_frame_pregrasp,
                axial=c.axial,
                angle=c.angle,
                width=c.width,
                scores=V1GraspScores(**c.scores()),
            )
        )
    return V1GraspCandidates(stamp=msg.stamp, seq=msg.seq, pipe=msg.pipe, candidates=tuple(cands))


def timed(name: str, fn: Callable[[], object], reps: int) -> None:
    """Rows of the wall time and of this thread's CPU time of ``fn`` [ms] (the CPU time leaves out the waits
    for a core that a shared machine adds to the wall time)."""
    fn()
    wall, cpu = [], []
    for _ in range(reps):
        w, c = time.perf_counter(), time.thread_time()
        fn()
        cpu.append(time.thread_time() - c)
        wall.append(time.perf_counter() - w)
    TABLE.times(name, np.array(wall) * 1e3, "ms")
    TABLE.times(f"{name}, CPU", np.array(cpu) * 1e3, "ms")


def _service_heap() -> int:
    """Import what the assignment service imports; the number of objects the collector tracks."""
    import services.assignment.service
    import services.planner.planning  # noqa: F401

    gc.collect()
    return len(gc.get_objects())


def clouds(reps: int, hops: int) -> None:
    """The camera-cloud rows (see the module docstring)."""
    import tempfile

    from bench_mission import frames, one_hop

    from schemas.arrays import PackedPoints
    from schemas.messages import CameraCloud, PipeCloud
    from services.viz import to_foxglove

    cam = frames(1)["alpha"][0].model_copy(update={"stamp": time.time_ns(), "seq": 7})
    rng = np.random.default_rng(1)
    xyz = rng.normal([2.0, 0.0, 3.0], 0.05, (20_000, 3))
    pipe = PipeCloud(stamp=cam.stamp, sources=("alpha",), source_stamps=(cam.stamp,), found=True, stages=(),
                     points=PackedPoints.from_xyz_rgb(xyz, rng.integers(0, 256, (20_000, 3))))  # fmt: skip
    for name, msg, cls in (("CameraCloud 640x480", cam, CameraCloud), ("PipeCloud 20k", pipe, PipeCloud)):
        j, p = codec.encode(msg), codec.pack(msg)
        assert codec.decode(j, cls) == codec.decode(p, cls) == msg  # the same model from both
        assert bytes(codec.decode(p, cls).points.data) == bytes(msg.points.data)  # bit-exact

        def read(payload: bytes, cls: type[Message] = cls) -> None:
            m = codec.decode(payload, cls)
            m.points.xyz32(), m.points.to_records()  # type: ignore[attr-defined]  # what perception reads

        timed(f"{name}: JSON+base64 encode", lambda msg=msg: codec.encode(msg), reps)
        timed(f"{name}: packed encode", lambda msg=msg: codec.pack(msg), reps)
        timed(f"{name}: JSON+base64 decode", lambda j=j, cls=cls: codec.decode(j, cls), reps)
        timed(f"{name}: packed decode", lambda p=p, cls=cls: codec.decode(p, cls), reps)
        timed(f"{name}: JSON+base64 decode + xyz32 + records", lambda j=j: read(j), reps)
        timed(f"{name}: packed decode + xyz32 + records", lambda p=p: read(p), reps)
        TABLE.value(f"{name}: JSON+base64 size", len(j) / 1e6, "MB")
        TABLE.value(f"{name}: packed size", len(p) / 1e6, "MB")
    p = codec.pack(cam)
    timed("recorder: packed cloud re-encoded to JSON (decode + encode)",
          lambda: codec.encode(codec.decode(p, CameraCloud)), reps)  # fmt: skip
    timed("recorder: packed cloud decoded only (kept as received)", lambda: codec.decode(p, CameraCloud), reps)
    key = f"bench/{cam.vehicle}/camera/points"
    timed("recorder: camera view (every 2nd pixel and row) + orjson",
          lambda: [v.encode() for v in to_foxglove(key, codec.decode(p, CameraCloud), "bench")], reps)  # fmt: skip
    TABLE.value("recorder: camera view size", len(to_foxglove(key, cam, "bench")[0].encode()) / 1e6, "MB")
    if hops <= 0:
        return
    j = codec.encode(cam)
    by: dict[str, list[float]] = {"JSON+base64": [], "packed": []}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(3):  # three rounds, alternating, so both see the same machine
            by["JSON+base64"] += one_hop(Path(tmp), False, j, max(1, hops // 3))
            by["packed"] += one_hop(Path(tmp), False, p, max(1, hops // 3))
    for fmt, ts in by.items():
        TABLE.times(f"CameraCloud 640x480 one router hop, {fmt} payload", np.array(ts) * 1e3, "ms")
    for fmt, ts in shm_hops(p, hops).items():
        TABLE.times(f"CameraCloud 640x480 one router hop, packed, {fmt}", np.array(ts) * 1e3, "ms")


def shm_hops(payload: bytes, n: int) -> dict[str, list[float]]:
    """Seconds for ``payload`` through a router process, put as bytes or written into a Zenoh shared-memory buffer
    (the write included), until the receiver's callback and until it holds the bytes (``to_bytes``), alternating
    in rounds. The product's publishers do the second with packed payloads (``services.bus.SharedMemoryWriter``);
    bytes are copied by Zenoh into a pool of its own on one host (its transport optimisation, on by default)."""
    import json
    import tempfile
    import threading

    import zenoh

    from services.app.process import Process, free_port, wait_port

    port = free_port()
    out: dict[str, list[float]] = {k: [] for k in ("bytes: arrived", "bytes: + to_bytes", "shm: arrived",
                                                    "shm: + to_bytes")}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        router = Process(["router", "--listen", f"tcp/127.0.0.1:{port}"], Path(tmp), "shm-router")
        try:
            wait_port(port, timeout=90)
            conf = zenoh.Config()
            conf.insert_json5("mode", '"client"')
            conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
            conf.insert_json5("scouting/multicast/enabled", "false")
            conf.insert_json5("transport/shared_memory/enabled", "true")
            got = threading.Condition()
            arrived: list[tuple[int, int]] = []

            def on(sample: zenoh.Sample) -> None:
                t = time.perf_counter_ns()
                data = sample.payload.to_bytes()
                assert len(data) == len(payload)
                with got:
                    arrived.append((t, time.perf_counter_ns()))
                    got.notify_all()

            with zenoh.open(conf) as a, zenoh.open(conf) as b:
                sub = b.declare_subscriber("bench/shm", on)
                pub = a.declare_publisher("bench/shm", congestion_control=zenoh.CongestionControl.BLOCK)
                provider = zenoh.shm.ShmProvider.default_backend(zenoh.shm.MemoryLayout(16 * len(payload)))
                policy = zenoh.shm.BlockOn(zenoh.shm.GarbageCollect())
                for _ in range(3):
                    for mode in ("bytes", "shm"):
                        for i in range(max(1, n // 3) + 1):
                            with got:
                                k = len(arrived)
                            t0 = time.perf_counter_ns()
                            if mode == "shm":
                                buf = provider.alloc(zenoh.shm.MemoryLayout(len(payload)), policy)
                                buf[0 : len(payload)] = payload
                                pub.put(buf)
                                del buf
                            else:
                                pub.put(payload)
                            with got:
                                if not got.wait_for(lambda k=k: len(arrived) > k, 30):
                                    raise TimeoutError("a frame did not arrive within 30 s")
                                t1, t2 = arrived[k]
                            if i:  # the first one also sets up the route
                                out[f"{mode}: arrived"].append((t1 - t0) / 1e9)
                                out[f"{mode}: + to_bytes"].append((t2 - t0) / 1e9)
                pub.undeclare()
                sub.undeclare()
        finally:
            router.stop()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--count", type=int, default=480, help="candidates per message")
    parser.add_argument("--no-clouds", action="store_true", help="leave out the camera-cloud rows")
    parser.add_argument("--no-candidates", action="store_true", help="leave out the candidate rows")
    parser.add_argument("--hops", type=int, default=30, help="router hops of each cloud payload (0: none)")
    args = parser.parse_args()
    reps = 30 if args.quick else 300
    if not args.no_clouds:
        clouds(max(10, reps // 10), 4 if args.quick else args.hops)
    if args.no_candidates:
        TABLE.print()
        return

    from services.testing.assignment_instances import make_candidates, make_report

    heap = _service_heap()
    new = make_candidates(np.random.default_rng(0), args.count, 2.5)
    old = as_v1(new)
    b_new, b_old = codec.encode(new), codec.encode(old)
    # Both carry the same numbers: the packed columns equal the objects' fields.
    back = codec.decode(b_new, GraspCandidates).arrays()
    assert np.array_equal(back.grasp_xyz, [c.T_frame_grasp.position.to_numpy() for c in old.candidates])
    assert np.array_equal(back.total, [c.scores.total for c in old.candidates])

    b_report = codec.encode(make_report("alpha", (1.25, -0.6, 1.6), new))
    n = args.count
    timed(f"v1 encode {n}", lambda: codec.encode(old), reps)
    timed(f"v2 encode {n}", lambda: codec.encode(new), reps)
    timed(f"v1 decode {n}, collector on", lambda: V1GraspCandidates.model_validate_json(b_old), reps)
    gc.collect()
    gc.freeze()

    def old_paused() -> None:
        with _Paused():
            V1GraspCandidates.model_validate_json(b_old)

    timed(f"v1 decode {n}, heap frozen + collector paused", old_paused, reps)
    timed(f"v2 decode {n}, heap frozen", lambda: codec.decode(b_new, GraspCandidates), reps)
    timed(f"ReachReport {n} answers decode, heap frozen", lambda: codec.decode(b_report, ReachReport), reps)
    gc.unfreeze()
    timed(f"v2 decode {n}, collector on", lambda: codec.decode(b_new, GraspCandidates), reps)
    timed(f"ReachReport {n} answers decode, collector on", lambda: codec.decode(b_report, ReachReport), reps)
    msg = codec.decode(b_new, GraspCandidates)
    TABLE.timed(f"v2 columns of a decoded message {n}", lambda: msg.arrays().grasp_xyz, reps, 1e6, "us")
    TABLE.value(f"v1 message size {n}", len(b_old) / 1e3, "kB")
    TABLE.value(f"v2 message size {n}", len(b_new) / 1e3, "kB")
    TABLE.value(f"ReachReport size {n} answers", len(b_report) / 1e3, "kB")
    TABLE.value("objects tracked by the collector at start", heap, "objects")
    TABLE.print()


class _Paused:
    """The collector paused (the version-1 decode path's ``paused_gc``)."""

    def __enter__(self) -> None:
        self.was = gc.isenabled()
        gc.disable()

    def __exit__(self, *exc: object) -> None:
        if self.was:
            gc.enable()


if __name__ == "__main__":
    main()
