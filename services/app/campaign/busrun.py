"""One campaign mission through the real bus: router, services and agents as processes.

The campaign process is the mission's embedded router (a fresh port per mission). It writes the mission as a
JSON mission file, starts perception, planner and assignment and the two vehicle agents on it (the agents hover
at the mission's stations, without a camera stream), then publishes the same two camera clouds the in-process
run used, one at a time, waiting for each cloud's pipe, candidates and plan as the replay regression does, so
the run is as deterministic as the in-process one. The agents carry out what they accept; when every vehicle
of an optimal plan has finished (grasped or failed) or refused, the processes are stopped and what the bus
showed is judged exactly as the in-process run is.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path

from schemas import topics
from schemas.messages import (
    AgentState,
    AssignmentStatus,
    CameraCloud,
    GraspAssignment,
    GraspCandidates,
    PipeCloud,
    TaskPhase,
)
from services.app.campaign.runner import Steps
from services.app.mission_procs import LaunchError, MissionLayout, MissionProcesses
from services.errors import TwingraspError
from services.runtime import Service
from services.settings import BusSettings

DONE = (TaskPhase.GRASPED, TaskPhase.FAILED, TaskPhase.REFUSED, TaskPhase.ABORTED)


class BusRunError(TwingraspError):
    """A mission could not be run through the bus (a process did not start or did not answer in time)."""


@dataclass
class _Seen:
    pipes: list[PipeCloud] = field(default_factory=list)
    candidates: list[GraspCandidates] = field(default_factory=list)
    plans: list[GraspAssignment] = field(default_factory=list)
    states: dict[str, AgentState] = field(default_factory=dict)
    cond: threading.Condition = field(default_factory=threading.Condition)

    def add(self, bucket: list, item: object) -> None:  # type: ignore[type-arg]
        with self.cond:
            bucket.append(item)
            self.cond.notify_all()

    def on_state(self, _k: str, m: AgentState) -> None:
        with self.cond:
            self.states[m.vehicle] = m
            self.cond.notify_all()

    def wait(self, pred, timeout: float) -> bool:  # type: ignore[no-untyped-def]
        with self.cond:
            return self.cond.wait_for(pred, timeout)


def run_on_bus(mission_json: str, clouds: list[CameraCloud], vehicles: tuple[str, ...], workdir: Path,
               prefix: str = "twingrasp") -> Steps:  # fmt: skip
    """What the processes did with the clouds, as :class:`runner.Steps` (raises BusRunError)."""
    workdir.mkdir(parents=True, exist_ok=True)
    mission_file = workdir / "mission.json"
    mission_file.write_text(mission_json)
    layout = MissionLayout(
        prefix=prefix, vehicles=vehicles, agent_args=("--scenario", str(mission_file), "--camera-rate", "0")
    )
    children = MissionProcesses(layout, workdir)
    seen = _Seen()
    settings = BusSettings(mode="router", listen=(children.endpoint,), prefix=prefix)
    with Service("campaign", settings) as svc:
        svc.subscribe(topics.PIPE.key(prefix), PipeCloud, lambda k, m: seen.add(seen.pipes, m))
        svc.subscribe(topics.CANDIDATES.key(prefix), GraspCandidates, lambda k, m: seen.add(seen.candidates, m))
        svc.subscribe(topics.PLAN.key(prefix), GraspAssignment, lambda k, m: seen.add(seen.plans, m))
        svc.subscribe(topics.STATE.wildcard(prefix), AgentState, seen.on_state, per_key=True)
        alive = svc.liveliness()
        pubs = {v: svc.publisher(topics.CAMERA.key(prefix, vehicle=v), CameraCloud) for v in vehicles}
        svc.announce()
        try:
            children.start_services_and_agents()
            try:
                children.wait_ready(alive, timeout=90)
                children.wait_present(svc.session)
            except LaunchError as exc:
                raise BusRunError(str(exc)) from None
            for i, cloud in enumerate(clouds):
                n_pipes, n_cands, n_plans = len(seen.pipes), len(seen.candidates), len(seen.plans)
                pubs[cloud.vehicle].put(cloud)
                if not seen.wait(lambda n=n_pipes: len(seen.pipes) > n, 60):
                    raise BusRunError(f"no pipe for cloud {i} within 60 s; logs in {workdir}")
                if not seen.pipes[-1].found:
                    continue
                if not seen.wait(lambda n=n_cands: len(seen.candidates) > n, 60):
                    raise BusRunError(f"no candidates for cloud {i} within 60 s; logs in {workdir}")
                seq = seen.candidates[-1].seq
                if not seen.wait(lambda n=n_plans, s=seq: any(p.candidates_seq == s for p in seen.plans[n:]), 90):
                    raise BusRunError(f"no plan for cloud {i} within 90 s; logs in {workdir}")
            acting = {a.vehicle for p in seen.plans if p.status == AssignmentStatus.OPTIMAL for a in p.arms}

            def finished() -> bool:
                return all(v in seen.states and seen.states[v].phase in DONE for v in acting)

            if acting and not seen.wait(finished, 60):
                phases = {v: seen.states[v].phase.value for v in acting if v in seen.states}
                raise BusRunError(f"the vehicles did not finish within 60 s: {phases}; logs in {workdir}")
            final = dict(seen.states)
        finally:
            children.stop_all()  # services first: no plan is withdrawn at the end
    steps = Steps(pipes=list(seen.pipes), candidates=list(seen.candidates), plans=list(seen.plans))
    by_seq = {p.seq: p for p in seen.plans}
    for v, state in final.items():
        if state.phase == TaskPhase.REFUSED:
            steps.refused[v] = state.detail
        elif state.phase in (TaskPhase.GRASPED, TaskPhase.FAILED) and state.plan_seq in by_seq:
            plan = by_seq[state.plan_seq]
            steps.executed[v] = (plan, [a for a in plan.arms if a.vehicle == v])
    return steps
