"""The assignment service: the newest candidates and the live vehicles' reach reports in, the plan out.

Reach is asked of the vehicles themselves: the candidates go to every ``<vehicle>/reach`` queryable in one
query, and each vehicle answers for its own arms and body, so a vehicle of another kind joins without any
change here. When a vehicle of the plan loses its liveliness the plan is withdrawn at once (status names the
vehicle); when it returns, the newest candidates are solved again.
"""

from __future__ import annotations

import argparse
import threading
import time
from pathlib import Path

from schemas import topics
from schemas.messages import AssignmentStatus, GraspAssignment, GraspCandidates, ReachQuery, ReachReport, SolveRequest
from services import bus
from services.assignment.config import AssignmentConfig, load_config
from services.assignment.solver import solve
from services.runtime import NewestWorker, Service
from services.settings import BusSettings, add_bus_arguments, settings_from_args

NAME = "assignment"


class AssignmentNode:
    def __init__(self, svc: Service, config: AssignmentConfig, reach_timeout: float) -> None:
        self.svc = svc
        self.config = config
        self.reach_timeout = reach_timeout
        self.pub = svc.publisher(topics.PLAN.key(svc.prefix), GraspAssignment)
        self.seq = 0
        self.plan: GraspAssignment | None = None
        self.planned_vehicles: set[str] = set()  # vehicles of the last optimal plan, kept after a withdrawal
        self.last_optimal: GraspAssignment | None = None
        self.withdrawn_seq: int | None = None  # the optimal plan last withdrawn
        self._lock = threading.Lock()
        self.alive = svc.liveliness(self.on_liveliness)
        self.worker: NewestWorker[GraspCandidates] = NewestWorker("assignment:solve", self._plan, svc.stop_event)

    def start(self) -> None:
        self.worker.start()

    def close(self) -> None:
        """Stop solving and wait, before the publisher closes."""
        self.worker.close()

    # ----------------------------------------------------------------------------------------- inputs

    def on_candidates(self, _key: str, candidates: GraspCandidates) -> None:
        self.worker.offer(candidates)

    def on_liveliness(self, name: str, up: bool) -> None:
        expected = set(self.config.expected_vehicles)
        with self._lock:
            planned = set(self.planned_vehicles)
        if not up and (name in expected or name in planned):
            self.svc.degraded_reasons.add(f"vehicle {name} missing")
            self._withdraw(name)
        elif up and name in expected | planned:
            self.svc.degraded_reasons.discard(f"vehicle {name} missing")
            self.worker.kick()  # plan again with the newest candidates

    def _withdraw(self, name: str) -> None:
        """Publish a withdrawal naming ``name`` when the newest optimal plan needs it and nothing has withdrawn
        it yet, even if a non-optimal plan came after it (a reach query that raced the loss), so everyone who
        acts on the optimal plan hears that it is void."""
        with self._lock:
            last = self.last_optimal
            if last is None or name not in {a.vehicle for a in last.arms} or self.withdrawn_seq == last.seq:
                return
            withdrawn = GraspAssignment(
                stamp=time.time_ns(),
                seq=self._next_seq(),
                status=AssignmentStatus.WITHDRAWN,
                reasons=(f"vehicle {name} lost its liveliness: plan {last.seq} withdrawn",),
                candidates_seq=last.candidates_seq,
                candidates_stamp=last.candidates_stamp,
                vehicles=tuple(v for v in last.vehicles if v != name),
                missing=(name,),
            )
            self.plan = withdrawn
            self.withdrawn_seq = last.seq
        self.pub.put(withdrawn)
        self.svc.counters["withdrawn"] += 1
        self.svc.detail = f"plan withdrawn: vehicle {name} missing"

    def _next_seq(self) -> int:
        seq = self.seq
        self.seq += 1
        return seq

    # ----------------------------------------------------------------------------------------- solving

    def reports_for(self, candidates: GraspCandidates) -> list[ReachReport]:
        reports, errors = bus.gather(
            self.svc.session,
            topics.REACH.wildcard(self.svc.prefix),
            ReachQuery.of(candidates, stamp=time.time_ns()),
            ReachReport,
            timeout=self.reach_timeout,
        )
        for err in errors:
            self.svc.report_error(topics.REACH.wildcard(self.svc.prefix), err, kind="ReachFailed")
        alive = self.alive.alive
        return [r for r in reports if r.vehicle in alive]

    def solve(self, candidates: GraspCandidates, reports: list[ReachReport] | None = None) -> GraspAssignment:
        t0 = time.perf_counter()
        if reports is None:
            reports = self.reports_for(candidates)
        t_reach = time.perf_counter() - t0
        with self._lock:
            seq = self._next_seq()
        result = solve(candidates, reports, self.config, seq=seq, stamp=time.time_ns())
        result = result.model_copy(update={"total_seconds": time.perf_counter() - t0, "reach_seconds": t_reach})
        self.svc.counters[f"plans_{result.status.value}"] += 1
        return result

    def _plan(self, candidates: GraspCandidates) -> None:
        try:
            result = self.solve(candidates)
        except Exception as exc:  # the service keeps serving; the failure shows in its status
            self.svc.report_error(topics.CANDIDATES.key(self.svc.prefix), exc)
            return
        gone = {a.vehicle for a in result.arms} - self.alive.alive
        if gone:  # a vehicle vanished while we solved: do not hand out a plan that needs it
            return
        with self._lock:
            self.plan = result
            if result.status == AssignmentStatus.OPTIMAL:
                self.planned_vehicles = {a.vehicle for a in result.arms}
                self.last_optimal = result
        self.pub.put(result)
        self.svc.detail = f"plan {result.seq}: {result.status.value}" + (
            f" ({'; '.join(result.reasons)})" if result.reasons else ""
        )

    def on_request(self, request: SolveRequest) -> GraspAssignment:
        self.svc.counters["requests"] += 1
        return self.solve(request.candidates, list(request.reports) if request.reports is not None else None)


def main(settings: BusSettings, config: AssignmentConfig | None = None, reach_timeout: float = 15.0) -> None:
    with Service(NAME, settings) as svc:
        node = AssignmentNode(svc, config or AssignmentConfig(), reach_timeout)
        svc.subscribe(topics.CANDIDATES.key(svc.prefix), GraspCandidates, node.on_candidates, maxlen=1)
        svc.serve(topics.SOLVE_QUERY.key(svc.prefix), SolveRequest, node.on_request)
        svc.own(node)  # closed before its publisher: owned later, closed earlier
        node.start()
        svc.run_until_stopped()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--assignment-config", type=Path, help="assignment config (TOML or JSON)")
    p.add_argument("--vehicles", nargs="+", metavar="NAME", help="vehicles the mission needs (overrides config)")
    p.add_argument("--reach-timeout", type=float, default=15.0, help="deadline for the vehicles' reach answers [s]")
    add_bus_arguments(p)


def run(args: argparse.Namespace) -> int:
    config = load_config(args.assignment_config) if args.assignment_config else AssignmentConfig()
    if args.vehicles:
        config = config.model_copy(update={"expected_vehicles": tuple(args.vehicles)})
    main(settings_from_args(args), config, args.reach_timeout)
    return 0
