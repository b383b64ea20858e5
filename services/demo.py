"""``twingrasp demo``: one TWINBOT-style mission in the simulated tank, every part a real process on the bus.

The demo process is the embedded Zenoh router (a Python session in router mode on 127.0.0.1); it starts the
recorder, perception, planner, assignment and two vehicle agents as child processes connected to it, watches
the mission through the bus alone, stops everything cleanly, and prints a summary (pipe against ground truth,
chosen grasps, margins, timings, the recording) and draws a PNG.
"""

from __future__ import annotations

import argparse
import signal
import socket
import subprocess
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
from services.runtime import Service, install_stop_signals
from services.settings import BusSettings

SERVICES = ("perception", "planner", "assignment")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Watch:
    """What the demo has seen on the bus."""

    states: dict[str, AgentState] = field(default_factory=dict)
    plans: list[tuple[float, GraspAssignment]] = field(default_factory=list)  # (monotonic receive time, plan)
    candidates: GraspCandidates | None = None
    pipe: PipeCloud | None = None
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

    def on_pipe(self, _k: str, m: PipeCloud) -> None:
        if m.found:
            self.pipe = m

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


class Children:
    """The mission's processes; stopped newest first with SIGINT."""

    def __init__(self, endpoint: str, prefix: str, logdir: Path) -> None:
        self.common = ["--connect", endpoint, "--prefix", prefix]
        self.logdir = logdir
        self.procs: dict[str, subprocess.Popen[bytes]] = {}

    def start(self, name: str, args: list[str]) -> None:
        with open(self.logdir / f"{name}.log", "wb") as log:
            self.procs[name] = subprocess.Popen(
                [sys.executable, "-m", "services.cli", *args, *self.common], stdout=log, stderr=subprocess.STDOUT
            )

    def kill(self, name: str) -> None:
        p = self.procs.pop(name)
        p.kill()
        p.wait()

    def stop(self, name: str, timeout: float = 20.0) -> int | None:
        p = self.procs.pop(name, None)
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
        try:
            return p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            return p.wait()

    def dead(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is not None]

    def stop_all(self) -> None:
        for name in reversed(list(self.procs)):
            self.stop(name)


def run_mission(args: argparse.Namespace) -> int:
    from agents.missions import load_mission  # the demo is the harness above both layers: it may know the tank

    mission = load_mission(args.scenario)
    out: Path = args.out or Path("out") / f"demo-{mission.name}.mcap"
    out.parent.mkdir(parents=True, exist_ok=True)
    logdir = out.with_suffix(".logs")
    logdir.mkdir(exist_ok=True)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    prefix = args.prefix
    settings = BusSettings(mode="router", listen=(endpoint,), prefix=prefix)
    stop = threading.Event()
    install_stop_signals(stop)
    watch = Watch()
    vehicles = mission.vehicles
    children = Children(endpoint, prefix, logdir)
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
        children.start("recorder", ["record", str(out)])
        if not alive.wait_for({"recorder"}, 30):
            print("error: the recorder did not start; see " + str(logdir), file=sys.stderr)
            children.stop_all()
            return 1
        for name in SERVICES:
            extra = ["--vehicles", *vehicles] if name == "assignment" else []
            children.start(name, [name, *extra])
        agent_args = [
            "--scenario",
            args.scenario,
            "--camera-rate",
            str(mission.camera_rate),
            "--resolution",
            mission.resolution,
            "--seed",
            str(mission.seed),
        ]
        for v in vehicles:
            children.start(v, ["agent", "--name", v, *agent_args])
        outcome = "timeout"
        last_line = -5.0
        try:
            while not stop.is_set():
                watch.changed.wait(0.5)
                watch.changed.clear()
                now = time.monotonic() - t0
                if not args.quiet and sys.stderr.isatty():
                    print("\r" + watch.progress(now, vehicles)[:160].ljust(160), end="", file=sys.stderr, flush=True)
                elif not args.quiet and now - last_line >= 5.0:
                    print(watch.progress(now, vehicles), file=sys.stderr, flush=True)
                    last_line = now
                dead = children.dead()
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
                if (
                    lost_at is not None
                    and withdrawn_after is None
                    and plan is not None
                    and plan.status == AssignmentStatus.WITHDRAWN
                ):
                    withdrawn_after = watch.plans[-1][0] - lost_at
                if lost_at is not None and not restarted and time.monotonic() - lost_at >= mission.lost_for:
                    assert mission.lose_vehicle is not None
                    children.start(mission.lose_vehicle, ["agent", "--name", mission.lose_vehicle, *agent_args])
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
            children.stop_all()
    from services.demo_report import draw_png, summary

    png = out.with_suffix(".png")
    try:
        draw_png(watch, png)
    except Exception as exc:  # the drawing is a convenience; its failure does not hide the summary
        print(f"(could not draw {png}: {exc})", file=sys.stderr)
        png = None  # type: ignore[assignment]
    print(summary(mission, watch, outcome, time.monotonic() - t0, out, png, withdrawn_after))
    ok = outcome == mission.expect and (not mission.lose_vehicle or withdrawn_after is not None)
    return 0 if ok else 1


def add_arguments(p: argparse.ArgumentParser) -> None:
    from agents.missions import mission_names

    p.add_argument("--scenario", default="clean", help=f"mission: {', '.join(mission_names())} or a TOML file")
    p.add_argument("--out", type=Path, help="recording (default out/demo-<scenario>.mcap)")
    p.add_argument("--timeout", type=float, default=240.0, help="give up after this many seconds")
    p.add_argument("--prefix", default="twingrasp", help="key prefix of the mission")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def run(args: argparse.Namespace) -> int:
    return run_mission(args)
