"""``twingrasp replay FILE --through-services``: the recorded camera clouds through today's services.

The harness starts perception, planner, assignment and the mission's vehicle agents (without cameras, hovering
where the mission puts them) on an embedded router, publishes the recorded clouds one at a time, waits for each
cloud's pipe, candidates and plan, and compares the final plan with the recording's. One cloud at a time keeps
the run deterministic: the same inputs and seeds give the same plan. ``--write OUT.mcap`` records the run, which
is how the sample missions in ``recordings/`` are made (``--downsample N`` keeps every N-th row and column).
The services run with the recorded mission's tables and any ``--<service>-config`` file given
(``services.app.missions``), started and stopped by ``services.app.mission_procs``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from schemas import codec, topics
from schemas.arrays import PackedPoints
from schemas.messages import AssignmentStatus, CameraCloud, GraspAssignment, GraspCandidates, PipeCloud
from services.app.config_flags import config_files_given
from services.app.mission_procs import RECORDER, SERVICES, LaunchError, MissionLayout, MissionProcesses
from services.app.missions import load_mission, service_config_files
from services.errors import TwingraspError
from services.mcapfile import RecordedMessage, RecordingError, info, read_messages
from services.plancompare import TOLERANCES, compare_plans
from services.runtime import Service
from services.settings import BusSettings


def downsample_cloud(cloud: CameraCloud, factor: int) -> CameraCloud:
    """Every ``factor``-th row and column of an organised cloud, with the intrinsics scaled to match."""
    if factor <= 1:
        return cloud
    w, h = cloud.intrinsics.width, cloud.intrinsics.height
    rec = cloud.points.to_records().reshape(h, w)[::factor, ::factor]
    xyz = np.stack([rec["x"], rec["y"], rec["z"]], axis=-1).reshape(-1, 3)
    rgb = cloud.points.rgb()
    rgb_small = None if rgb is None else rgb.reshape(h, w, 3)[::factor, ::factor].reshape(-1, 3)
    hh, ww = rec.shape
    k = cloud.intrinsics
    intr = k.model_copy(
        update={
            "width": ww,
            "height": hh,
            "fx": k.fx / factor,
            "fy": k.fy / factor,
            "cx": k.cx / factor,
            "cy": k.cy / factor,
        }
    )
    return cloud.model_copy(update={"intrinsics": intr, "points": PackedPoints.from_xyz_rgb(xyz, rgb_small)})


@dataclass
class Collected:
    pipes: list[PipeCloud] = field(default_factory=list)
    candidates: list[GraspCandidates] = field(default_factory=list)
    plans: list[GraspAssignment] = field(default_factory=list)
    cond: threading.Condition = field(default_factory=threading.Condition)

    def add(self, bucket: list, item: object) -> None:  # type: ignore[type-arg]
        with self.cond:
            bucket.append(item)
            self.cond.notify_all()

    def wait(self, pred, timeout: float) -> bool:  # type: ignore[no-untyped-def]
        with self.cond:
            return self.cond.wait_for(pred, timeout)


def run_regression(args: argparse.Namespace) -> int:
    path: Path = args.file
    try:
        meta = info(path)["metadata"].get("twingrasp.mission", {})
        messages = list(read_messages(path))
        if not any(m.schema == "CameraCloud" and not m.rejected for m in messages):
            raise RecordingError(f"{path} holds no camera clouds to replay")
        first = next(m for m in messages if m.schema == "CameraCloud" and not m.rejected)
        codec.decode(first.data, CameraCloud, encoding=first.zenoh_encoding)
    except (RecordingError, codec.DecodeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.write and Path(args.write).exists():
        print(f"error: {args.write} exists; remove it or --write elsewhere", file=sys.stderr)
        return 1
    workdir = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="twingrasp-regression-"))
    rc = 1
    try:
        workdir.mkdir(parents=True, exist_ok=True)
        rc = _run(args, path, messages, meta, workdir)
    except OSError as exc:
        print(f"error: {exc}", file=sys.stderr)
    finally:
        if not args.workdir:
            if rc == 0:
                shutil.rmtree(workdir, ignore_errors=True)
            else:
                print(f"the services' logs are in {workdir}", file=sys.stderr)
    return rc


def _run(
    args: argparse.Namespace, path: Path, messages: list[RecordedMessage], meta: dict[str, str], workdir: Path
) -> int:
    """The harness itself (see the module docstring); the services' logs go to ``workdir``."""
    mission = meta.get("mission", "clean")
    prefix = args.prefix
    clouds = [codec.decode(m.data, CameraCloud, encoding=m.zenoh_encoding)
              for m in messages if m.schema == "CameraCloud" and not m.rejected]  # fmt: skip
    recorded = [codec.decode(m.data, GraspAssignment) for m in messages if m.schema == "GraspAssignment"]
    if args.max_clouds:
        clouds = clouds[-args.max_clouds :]
    clouds = [downsample_cloud(c, args.downsample) for c in clouds]
    vehicles = sorted({c.vehicle for c in clouds})
    try:
        configs = service_config_files(load_mission(mission), config_files_given(args), workdir)
    except TwingraspError as exc:  # the recording's mission, or a config file given, that cannot be used
        print(f"error: {exc}", file=sys.stderr)
        return 1
    layout = MissionLayout(
        prefix=prefix,
        vehicles=tuple(vehicles),
        service_configs=configs,
        agent_args=["--scenario", mission, "--camera-rate", "0"],
    )
    children = MissionProcesses(layout, workdir)
    got = Collected()
    new_final: GraspAssignment | None = None
    settings = BusSettings(mode="router", listen=(children.endpoint,), prefix=prefix)
    with Service("regression", settings) as svc:
        svc.subscribe(topics.PIPE.key(prefix), PipeCloud, lambda k, m: got.add(got.pipes, m))
        svc.subscribe(topics.CANDIDATES.key(prefix), GraspCandidates, lambda k, m: got.add(got.candidates, m))
        svc.subscribe(topics.PLAN.key(prefix), GraspAssignment, lambda k, m: got.add(got.plans, m))
        alive = svc.liveliness()
        pubs = {v: svc.publisher(topics.CAMERA.key(prefix, vehicle=v), CameraCloud) for v in vehicles}
        svc.announce()
        try:
            if args.write:
                children.start_recorder(args.write, "--metadata", f"mission={mission}")
            children.start_services_and_agents()
            try:
                children.wait_ready(alive, timeout=60)
                children.wait_present(svc.session)  # every vehicle asked from the first cloud, as when recorded
            except LaunchError as exc:
                print(f"error: {exc}", file=sys.stderr)
                return 1
            for i, cloud in enumerate(clouds):
                n_pipes, n_plans = len(got.pipes), len(got.plans)
                pubs[cloud.vehicle].put(cloud)
                if not got.wait(lambda n=n_pipes: len(got.pipes) > n, 30):
                    print(f"error: no pipe for cloud {i} within 30 s", file=sys.stderr)
                    return 1
                pipe = got.pipes[-1]
                if pipe.found and not got.wait(lambda n=n_plans: len(got.plans) > n, 60):
                    print(f"error: no plan for cloud {i} within 60 s", file=sys.stderr)
                    return 1
                if not args.quiet:
                    plan = got.plans[-1] if got.plans else None
                    print(
                        f"cloud {i + 1}/{len(clouds)} {cloud.vehicle}: pipe {pipe.points.count} pts, "
                        f"plan {plan.status.value if plan else '-'}",
                        file=sys.stderr,
                    )
            new_final = got.plans[-1] if got.plans else None  # the plan of the last cloud, before teardown
        finally:
            codes = children.stop_all()
    if args.write and codes.get(RECORDER) != 0:
        print(f"error: the recorder exited {codes.get(RECORDER)}; logs in {workdir}", file=sys.stderr)
        return 1
    old_final = _final(recorded)
    print(
        f"replayed {len(clouds)} clouds through {', '.join(SERVICES)} and {', '.join(vehicles)}: "
        f"{len(got.plans)} plans (recording had {len(recorded)})"
    )
    if args.write:
        print(f"wrote {args.write}")
        return 0 if new_final is not None else 1
    diffs = compare_plans(old_final, new_final)
    t = TOLERANCES
    print(
        f"compared status, reasons, per arm candidate, grasp and pre-grasp poses, joints, load share, margins and "
        f"objective (tolerances: {t.position * 1e3:g} mm, {t.angle:g} rad, joints {t.joint:g} rad, "
        f"share {t.share:g}, margins {t.margin * 1e3:g} mm, values {t.value:g})"
    )
    if diffs:
        print("the plan differs from the recording:")
        print("\n".join(f"  - {d}" for d in diffs))
        return 1
    assert new_final is not None  # compare_plans reports a missing plan as a difference
    arms = ", ".join(f"{a.vehicle}/{a.arm} candidate {a.candidate_id}" for a in new_final.arms)
    print(f"same plan as the recording: {new_final.status.value}, {arms}")
    return 0


def _final(plans: list[GraspAssignment]) -> GraspAssignment | None:
    decided = [p for p in plans if p.status in (AssignmentStatus.OPTIMAL, AssignmentStatus.INFEASIBLE)]
    return decided[-1] if decided else (plans[-1] if plans else None)
