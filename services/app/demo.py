"""``twingrasp demo``: one TWINBOT-style mission in the simulated tank, every part a real process on the bus.

The demo process is the embedded Zenoh router (a Python session in router mode on 127.0.0.1); it starts the
recorder, perception, planner, assignment and two vehicle agents as child processes connected to it, watches
the mission through the bus alone, stops everything cleanly, and prints a summary (pipe against ground truth,
chosen grasps, margins, timings, the recording) and draws a PNG.

With ``--secure`` the mission runs on a secured bus: a fresh CA and identities (``twingrasp secure init``) in
the log directory, the router on mutual TLS with access control by certificate, every process its client.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from schemas import topics
from schemas.messages import (
    AgentState,
    AssignmentStatus,
    GraspAssignment,
    GraspCandidates,
    PipeCloud,
    ServiceStatus,
    TaskPhase,
)
from services.app.mission_procs import RECORDER, SERVICES, LaunchError, MissionLayout, MissionProcesses
from services.app.process import free_port
from services.errors import TwingraspError
from services.runtime import Service, install_stop_signals
from services.settings import BusSettings


@dataclass
class Watch:
    """What the demo has seen on the bus."""

    states: dict[str, AgentState] = field(default_factory=dict)
    plans: list[tuple[float, GraspAssignment]] = field(default_factory=list)  # (monotonic receive time, plan)
    candidates: GraspCandidates | None = None
    pipe: PipeCloud | None = None
    candidates_by_seq: dict[int, GraspCandidates] = field(default_factory=dict)
    pipes_by_stamp: dict[int, PipeCloud] = field(default_factory=dict)
    final_states: dict[str, AgentState] | None = None  # vehicle states when the outcome was decided
    statuses: dict[str, ServiceStatus] = field(default_factory=dict)
    frames: int = 0
    changed: threading.Event = field(default_factory=threading.Event)

    def on_state(self, _k: str, m: AgentState) -> None:
        self.states[m.vehicle] = m
        self.changed.set()

    def on_plan(self, _k: str, m: GraspAssignment) -> None:
        self.plans.append((time.monotonic(), m))
        self.changed.set()

    def on_candidates(self, _k: str, m: GraspCandidates) -> None:
        self.candidates = m
        self.candidates_by_seq[m.seq] = m
        while len(self.candidates_by_seq) > 100:
            self.candidates_by_seq.pop(next(iter(self.candidates_by_seq)))

    def on_pipe(self, _k: str, m: PipeCloud) -> None:
        if m.found:
            self.pipe = m
            self.pipes_by_stamp[m.stamp] = m
            while len(self.pipes_by_stamp) > 100:
                self.pipes_by_stamp.pop(next(iter(self.pipes_by_stamp)))

    def planned_on(self, plan: GraspAssignment | None) -> tuple[GraspCandidates | None, PipeCloud | None]:
        """The candidates and pipe cloud a plan was made from (the newest ones when unknown)."""
        if plan is None:
            return self.candidates, self.pipe
        cands = self.candidates_by_seq.get(plan.candidates_seq, self.candidates)
        pipe = self.pipes_by_stamp.get(cands.pipe_stamp, self.pipe) if cands is not None else self.pipe
        return cands, pipe

    def shown_plan(self) -> GraspAssignment | None:
        """The last optimal plan, else the last plan."""
        optimal = [p for _, p in self.plans if p.status == AssignmentStatus.OPTIMAL]
        return optimal[-1] if optimal else self.latest_plan()

    def on_status(self, _k: str, m: ServiceStatus) -> None:
        self.statuses[m.service] = m

    def latest_plan(self) -> GraspAssignment | None:
        return self.plans[-1][1] if self.plans else None

    def all_grasped(self, vehicles: tuple[str, ...]) -> bool:
        return all(v in self.states and self.states[v].phase == TaskPhase.GRASPED for v in vehicles)

    def progress(self, t: float, vehicles: tuple[str, ...]) -> str:
        plan = self.latest_plan()
        perc = self.statuses.get("perception")
        parts = [
            f"[{t:6.1f} s]",
            f"frames {perc.counters.get('frames', 0) if perc else 0}",
            f"pipe {self.pipe.points.count if self.pipe else 0} pts",
            f"candidates {len(self.candidates.candidates) if self.candidates else 0}",
            f"plan {plan.status.value + ' #' + str(plan.seq) if plan else '-'}",
        ]
        parts += [f"{v}: {self.states[v].phase.value if v in self.states else 'starting'}" for v in vehicles]
        return "  ".join(parts)


def run_mission(args: argparse.Namespace) -> int:
    from services.app.config_flags import config_files_given
    from services.app.missions import load_mission, service_config_files

    try:
        mission = load_mission(args.scenario)
        out: Path = args.out or Path("out") / f"demo-{mission.name}.mcap"
        out.parent.mkdir(parents=True, exist_ok=True)
        logdir = out.with_suffix(".logs")
        logdir.mkdir(exist_ok=True)
        configs = service_config_files(mission, config_files_given(args), logdir)
    except (TwingraspError, OSError) as exc:  # a bad mission or config file, an output that cannot be made
        print(f"error: {exc}", file=sys.stderr)
        return 2
    port = free_port()
    prefix = args.prefix
    vehicles = mission.vehicles
    zenoh_configs: dict[str, Path] = {}  # process name -> its Zenoh --config
    if args.secure:
        from services.secure import init as secure_init

        secdir = logdir / "secure"
        secure_init(secdir, tuple(vehicles), ("127.0.0.1",), port, prefix, force=True)
        endpoint = f"tls/127.0.0.1:{port}"
        settings = BusSettings(mode="router", config_file=secdir / "router.json5", prefix=prefix)
        zenoh_configs = {n: secdir / f"{n}.json5" for n in (RECORDER, *SERVICES, *vehicles)}
    else:
        endpoint = f"tcp/127.0.0.1:{port}"
        settings = BusSettings(mode="router", listen=(endpoint,), prefix=prefix)
    layout = MissionLayout(
        prefix=prefix,
        vehicles=vehicles,
        service_configs=configs,
        agent_args=[
            "--scenario",
            args.scenario,
            "--camera-rate",
            str(mission.camera_rate),
            "--resolution",
            mission.resolution,
            "--seed",
            str(mission.seed),
        ],
        zenoh_configs=zenoh_configs,
    )
    stop = threading.Event()
    install_stop_signals(stop)
    watch = Watch()
    children = MissionProcesses(layout, logdir, endpoint)
    t0 = time.monotonic()
    lost_at: float | None = None
    withdrawn_after: float | None = None
    restarted = False
    say = (lambda *a, **k: None) if args.quiet else print
    with Service("demo", settings) as svc:
        svc.subscribe(topics.STATE.wildcard(prefix), AgentState, watch.on_state, per_key=True)
        svc.subscribe(topics.PLAN.key(prefix), GraspAssignment, watch.on_plan)
        svc.subscribe(topics.CANDIDATES.key(prefix), GraspCandidates, watch.on_candidates, maxlen=1)
        svc.subscribe(topics.PIPE.key(prefix), PipeCloud, watch.on_pipe, maxlen=1)
        svc.subscribe(topics.STATUS.wildcard(prefix), ServiceStatus, watch.on_status, per_key=True)
        alive = svc.liveliness()
        svc.announce()
        say(f"mission {mission.name}: {mission.description}")
        outcome = "timeout"
        try:
            children.start_recorder(out, "--overwrite", "--metadata", f"mission={args.scenario}")
            try:
                children.wait_ready(alive, [RECORDER], 30)
            except LaunchError as exc:
                print(f"error: the recorder did not start: {exc}", file=sys.stderr)
                return 1
            children.start_services_and_agents()
            last_line = -5.0
            while not stop.is_set():
                watch.changed.wait(0.5)
                watch.changed.clear()
                now = time.monotonic() - t0
                if not args.quiet and sys.stderr.isatty():
                    print("\r" + watch.progress(now, vehicles)[:160].ljust(160), end="", file=sys.stderr, flush=True)
                elif not args.quiet and now - last_line >= 5.0:
                    print(watch.progress(now, vehicles), file=sys.stderr, flush=True)
                    last_line = now
                gone = mission.lose_vehicle if lost_at is not None and not restarted else None  # killed on purpose
                dead = [n for n in children.dead() if n != gone]
                if dead:
                    outcome = f"process(es) {', '.join(dead)} exited early; logs in {logdir}"
                    break
                plan = watch.latest_plan()
                if (
                    mission.lose_vehicle
                    and plan is not None
                    and lost_at is None
                    and plan.status == AssignmentStatus.OPTIMAL
                ):
                    children.kill(mission.lose_vehicle)
                    lost_at = time.monotonic()
                if lost_at is not None and withdrawn_after is None:  # any withdrawal since, not only the latest plan
                    t_withdrawn = next(
                        (t for t, p in list(watch.plans) if t >= lost_at and p.status == AssignmentStatus.WITHDRAWN),
                        None,
                    )
                    withdrawn_after = None if t_withdrawn is None else t_withdrawn - lost_at
                if lost_at is not None and not restarted and time.monotonic() - lost_at >= mission.lost_for:
                    assert mission.lose_vehicle is not None
                    children.restart(mission.lose_vehicle)
                    restarted = True
                if mission.expect == "infeasible" and plan is not None and plan.status == AssignmentStatus.INFEASIBLE:
                    outcome = "infeasible"
                    break
                if (
                    mission.expect == "grasped"
                    and watch.all_grasped(vehicles)
                    and (not mission.lose_vehicle or restarted)
                ):
                    outcome = "grasped"
                    break
                if now > args.timeout:
                    break
            if not args.quiet and sys.stderr.isatty():
                print(file=sys.stderr)
        finally:
            watch.final_states = dict(watch.states)
            children.stop_all()
    from services.app.demo_report import draw_png, summary

    png = out.with_suffix(".png")
    try:
        draw_png(watch, png)
    except Exception as exc:  # the drawing is a convenience; its failure does not hide the summary
        print(f"(could not draw {png}: {exc})", file=sys.stderr)
        png = None  # type: ignore[assignment]
    print(summary(mission, watch, outcome, time.monotonic() - t0, out, png, withdrawn_after))
    ok = outcome == mission.expect and (not mission.lose_vehicle or withdrawn_after is not None)
    return 0 if ok else 1
