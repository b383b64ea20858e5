"""Codec benchmark: encode and decode of a 480-candidate GraspCandidates, packed (version 2) vs objects (version 1).

    python benchmarks/bench_codec.py [--quick] [--count 480]

Version 1 held every candidate as a frozen model (a copy of that model is kept below, ``V1GraspCandidates``);
version 2 packs them as one record per candidate. Both messages carry the same candidates (a synthetic set of
``--count`` on a 2.5 m pipe). The process first imports what the assignment service imports (cvxpy, scipy,
zenoh, ...), so the cyclic collector has a service's heap to walk. Rows:

- ``v1 decode, collector on``: the objects with nothing done about the collector;
- ``v1 decode, heap frozen + collector paused``: what the services did for version 1 (``gc.freeze`` of the
  start-up heap, the collector paused while a large message decodes);
- ``v2 decode, collector on`` and ``v2 decode, heap frozen``: the packed message, with neither workaround and
  with the frozen heap (it should not matter any more);
- ``ReachReport ... answers``: a vehicle's answer for the same candidates (one model per candidate still), with
  and without the frozen heap: what the freeze would still buy.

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--count", type=int, default=480, help="candidates per message")
    args = parser.parse_args()
    reps = 30 if args.quick else 300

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
