"""Viz benchmark: the cost of ``services.viz.to_foxglove`` per message, as the recorder pays it on every message.

    python benchmarks/bench_viz.py [--quick]

Prints a table of medians and 95th percentiles (conversion, and conversion + ``json.dumps`` of the output, which
is what the recorder and the live view write); writes nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from factories import camera_cloud, service_status  # noqa: E402
from helpers_candidates import pipe_candidates  # noqa: E402
from timing import Table  # noqa: E402

from schemas import topics  # noqa: E402
from schemas.arrays import PackedPoints  # noqa: E402
from schemas.geometry import Capsule, Pose, Quaternion, Vector3  # noqa: E402
from schemas.messages import (  # noqa: E402
    AgentState,
    ArmAssignment,
    ArmState,
    AssignmentStatus,
    GraspAssignment,
    Message,
    ObjectiveTerms,
    PipeCloud,
)
from services.viz import to_foxglove  # noqa: E402

PREFIX = "twingrasp"
TABLE = Table()


def pipe_cloud(n: int) -> PipeCloud:
    rng = np.random.default_rng(0)
    pts = PackedPoints.from_xyz_rgb(rng.normal(size=(n, 3)), rng.integers(0, 256, (n, 3), dtype=np.uint8))
    return PipeCloud(stamp=1, sources=("alpha", "beta"), source_stamps=(1, 1), found=True, points=pts, stages=())


def agent_state(n_hull: int = 3, n_links: int = 7) -> AgentState:
    def cap(i: int) -> Capsule:
        return Capsule(name=f"c{i}", a=Vector3(x=0.1 * i, y=0.0, z=2.0), b=Vector3(x=0.1 * i, y=0.5, z=2.3), radius=0.1)

    arm = ArmState(
        arm="bravo",
        joint_names=tuple(f"j{i}" for i in range(6)),
        joints=(0.0,) * 6,
        T_vehicle_armbase=Pose.identity(),
        links=tuple(cap(i) for i in range(n_links)),
    )
    pose = Pose(position=Vector3(x=1.0, y=-0.85, z=1.8), orientation=Quaternion.identity())
    return AgentState(vehicle="alpha", T_world_vehicle=pose, arms=(arm,), hull=tuple(cap(i) for i in range(n_hull)))


def plan() -> GraspAssignment:
    def arm(vehicle: str, y: float) -> ArmAssignment:
        pose = Pose(position=Vector3(x=2.0, y=y, z=3.0), orientation=Quaternion.identity())
        return ArmAssignment(
            vehicle=vehicle,
            arm="bravo",
            candidate_id=1,
            T_world_grasp=pose,
            T_world_pregrasp=pose,
            grasp_joints=(0.0,) * 6,
            pregrasp_joints=(0.0,) * 6,
            axial=0.5,
            load_share=0.5,
            manipulability=0.01,
            score=0.9,
        )

    return GraspAssignment(
        status=AssignmentStatus.OPTIMAL,
        arms=(arm("alpha", -0.7), arm("beta", 0.7)),
        objective=ObjectiveTerms(quality=1.0, load_sharing=0.0, bending=0.0, manipulability=0.1, total=1.1),
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="small sizes, a few seconds")
    quick = ap.parse_args().quick
    reps = 20 if quick else 300
    cases: list[tuple[str, str, Message]] = [
        ("CameraCloud 64x48 (not drawn)", topics.CAMERA.key(PREFIX, vehicle="alpha"), camera_cloud(0, 64, 48)),
        ("ServiceStatus (not drawn)", topics.STATUS.key(PREFIX, service="planner"), service_status(0)),
        ("PipeCloud 20k points", topics.PIPE.key(PREFIX), pipe_cloud(20_000)),
        ("GraspCandidates 105", topics.CANDIDATES.key(PREFIX), pipe_candidates()),
        ("GraspCandidates 400", topics.CANDIDATES.key(PREFIX), pipe_candidates(n_axial=50, angles=tuple(range(8)))),
        ("GraspAssignment 2 arms", topics.PLAN.key(PREFIX), plan()),
        ("AgentState 3 hull + 7 links", topics.STATE.key(PREFIX, vehicle="alpha"), agent_state()),
    ]
    for name, key, msg in cases:
        TABLE.timed(f"to_foxglove {name}", lambda k=key, m=msg: to_foxglove(k, m, PREFIX), reps)
        out = to_foxglove(key, msg, PREFIX)
        if out:
            TABLE.timed(
                f"  + VizMessage.encode, orjson ({sum(len(v.encode()) for v in out) / 1e3:.1f} kB)",
                lambda k=key, m=msg: [v.encode() for v in to_foxglove(k, m, PREFIX)],
                reps,
            )
            TABLE.timed(
                f"  + json.dumps instead ({sum(len(json.dumps(v.payload)) for v in out) / 1e3:.1f} kB)",
                lambda k=key, m=msg: [json.dumps(v.payload) for v in to_foxglove(k, m, PREFIX)],
                reps,
            )

    TABLE.print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
