"""The assignment service: the newest candidates and the live vehicles' reach reports in, the plan out.

Reach is asked of the vehicles themselves: the candidates go to each present vehicle's ``<vehicle>/reach``
queryable, and each vehicle answers for its own arms and body, so a vehicle of another kind joins without any
change here. Only an answer from the vehicle asked, on its key, naming it, for the candidates asked, and alone
is taken (``answers.py``); every query and every answer is published under ``assignment/reach_*`` so the
recording holds them.

A vehicle is present while it holds its liveliness token and its state was heard within ``--heartbeat``
seconds (``heartbeat.py``). When a vehicle of the plan stops being present the plan is withdrawn at once
(status names the vehicle and why); when it returns, the newest candidates are solved again.
"""

from __future__ import annotations

import threading
import time

from schemas import topics
from schemas.messages import (
    AgentState,
    AssignmentStatus,
    GraspAssignment,
    GraspCandidates,
    ReachQuery,
    ReachReport,
    SolveRequest,
)
from services import bus
from services.assignment import InputError
from services.assignment.answers import ReachRefused, take_answers
from services.assignment.config import AssignmentConfig
from services.assignment.heartbeat import VehicleWatch
from services.assignment.solver import solve
from services.runtime import NewestWorker, Service
from services.settings import BusSettings

NAME = "assignment"


class AssignmentNode:
    def __init__(self, svc: Service, config: AssignmentConfig, reach_timeout: float, heartbeat: float = 1.0) -> None:
        self.svc = svc
        self.config = config
        self.reach_timeout = reach_timeout
        self.pub = svc.publisher(topics.PLAN.key(svc.prefix), GraspAssignment)
        self.asked_pub = svc.publisher(topics.REACH_ASKED.key(svc.prefix), ReachQuery)
        self._answer_pubs: dict[str, bus.Publisher[ReachReport]] = {}
        self.watch = VehicleWatch(timeout=heartbeat)
        self._why_lost: dict[str, str] = {}
        self.state_sub: bus.Subscription | None = None  # the vehicles' states: their heartbeat
        self.seq = 0
        self.plan: GraspAssignment | None = None
        self.planned_vehicles: set[str] = set()  # vehicles of the last optimal plan, kept after a withdrawal
        self.last_optimal: GraspAssignment | None = None
        self.withdrawn_seq: int | None = None  # the optimal plan last withdrawn
        self._lock = threading.Lock()
        self._watch_lock = threading.Lock()
        self._tick_lock = threading.Lock()
        self.alive = svc.liveliness(self.on_token)
        self.worker: NewestWorker[GraspCandidates] = NewestWorker("assignment:solve", self._plan, svc.stop_event)
        self._watchdog = threading.Thread(target=self._watch_loop, name="assignment:heartbeat", daemon=True)

    def start(self) -> None:
        self.worker.start()
        self._watchdog.start()

    def close(self) -> None:
        """Stop solving and watching and wait, before the publishers close."""
        self.worker.close()
        if self._watchdog.is_alive():
            self._watchdog.join(5.0)

    # ----------------------------------------------------------------------------------------- inputs

    def on_candidates(self, _key: str, candidates: GraspCandidates) -> None:
        self.worker.offer(candidates)

    def on_token(self, name: str, up: bool) -> None:
        with self._watch_lock:
            self.watch.token(name, up)
            if not up:
                self._why_lost[name] = "lost its liveliness"
        self._tick()

    def on_state(self, key: str, state: AgentState) -> None:
        names = topics.STATE.match(key, self.svc.prefix)
        if names is None or names["vehicle"] != state.vehicle:
            raise InputError(f"a state naming vehicle {state.vehicle!r} on {key}: not taken as its heartbeat")
        with self._watch_lock:
            self.watch.heard(state.vehicle, time.monotonic())
        self._tick()

    def present(self) -> frozenset[str]:
        """The vehicles holding a token whose state was heard within the heartbeat."""
        with self._watch_lock:
            return self.watch.present(time.monotonic())

    def _tick(self) -> None:
        with self._tick_lock:  # changes are delivered in the order they were seen
            self._tick_locked()

    def _tick_locked(self) -> None:
        if self.state_sub is not None and len(self.state_sub.inbox):
            return  # states wait to be handled: this process is behind, not the vehicles silent
        now = time.monotonic()
        with self._watch_lock:
            changes = self.watch.changes(now)
            why = {}
            for name, up in changes:
                silent = self.watch.silent_for(name, now)
                if not up and name in self.watch.tokens and silent is not None:
                    why[name] = f"not heard for {silent:.2f} s (heartbeat {self.watch.timeout:.2f} s)"
                else:
                    why[name] = self._why_lost.get(name, "lost its liveliness")
        for name, up in changes:
            self.on_liveliness(name, up, why[name])

    def _watch_loop(self) -> None:
        period = min(0.05, self.watch.timeout / 10)
        while not self.svc.stop_event.wait(period):
            self._tick()

    def on_liveliness(self, name: str, up: bool, why: str = "lost its liveliness") -> None:
        expected = set(self.config.expected_vehicles)
        with self._lock:
            planned = set(self.planned_vehicles)
        if not up and (name in expected or name in planned):
            self.svc.degraded_reasons.add(f"vehicle {name} missing")
            self._withdraw(name, why)
        elif up and name in expected | planned:
            self.svc.degraded_reasons.discard(f"vehicle {name} missing")
            self.worker.kick()  # plan again with the newest candidates

    def _withdraw(self, name: str, why: str = "lost its liveliness") -> None:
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
                reasons=(f"vehicle {name} {why}: plan {last.seq} withdrawn",),
                candidates_seq=last.candidates_seq,
                candidates_stamp=last.candidates_stamp,
                vehicles=tuple(v for v in last.vehicles if v != name),
                missing=(name,),
            )
            self.plan = withdrawn
            self.withdrawn_seq = last.seq
        self.pub.put(withdrawn)
        self.svc.counters["withdrawn"] += 1
        self.svc.detail = f"plan withdrawn: vehicle {name} missing ({why})"

    def _next_seq(self) -> int:
        seq = self.seq
        self.seq += 1
        return seq

    # ----------------------------------------------------------------------------------------- solving

    def _answer_pub(self, vehicle: str) -> bus.Publisher[ReachReport]:
        pub = self._answer_pubs.get(vehicle)
        if pub is None:
            pub = self.svc.publisher(topics.REACH_ANSWER.key(self.svc.prefix, vehicle=vehicle), ReachReport)
            self._answer_pubs[vehicle] = pub
        return pub

    def reports_for(self, candidates: GraspCandidates) -> list[ReachReport]:
        """Ask each present vehicle; the answers taken (see answers.py). Queries and answers are published."""
        p = self.svc.prefix
        if candidates.frame_id != "world":
            raise InputError(f"candidates in frame {candidates.frame_id!r}: reach is asked in 'world' only")
        query = ReachQuery.of(candidates, stamp=time.time_ns())
        self.asked_pub.put(query)
        vehicles = sorted(self.present())
        keys = [topics.REACH.key(p, vehicle=v) for v in vehicles]
        answers = bus.ask_each(self.svc.session, keys, query, ReachReport, timeout=self.reach_timeout)
        for a in answers:
            names = topics.REACH.match(a.asked, p)
            if a.message is not None and names is not None:
                self._answer_pub(names["vehicle"]).put(a.message)
        taken = take_answers(answers, query, p)
        for err in taken.failed:
            self.svc.report_error(topics.REACH.wildcard(p), err, kind="ReachFailed")
        for why in taken.refused:
            self.svc.counters["reach_refused"] += 1
            self.svc.report_error(topics.REACH.wildcard(p), ReachRefused(why))
        present = self.present()
        return [r for r in taken.reports if r.vehicle in present]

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
        gone = {a.vehicle for a in result.arms} - self.present()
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


def main(
    settings: BusSettings, config: AssignmentConfig | None = None, reach_timeout: float = 15.0, heartbeat: float = 1.0
) -> None:
    with Service(NAME, settings) as svc:
        node = AssignmentNode(svc, config or AssignmentConfig(), reach_timeout, heartbeat)
        node.state_sub = svc.subscribe(topics.STATE.wildcard(svc.prefix), AgentState, node.on_state, per_key=True)
        svc.subscribe(topics.CANDIDATES.key(svc.prefix), GraspCandidates, node.on_candidates, maxlen=1)
        svc.serve(topics.SOLVE_QUERY.key(svc.prefix), SolveRequest, node.on_request)
        svc.own(node)  # closed before its publisher: owned later, closed earlier
        node.start()
        svc.run_until_stopped()
