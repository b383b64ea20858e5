"""The assignment service: the newest candidates and the live vehicles' reach reports in, the plan out.

Reach is asked of the vehicles themselves: the candidates go to each present vehicle's ``<vehicle>/reach``
queryable, and each vehicle answers for its own arms and body, so a vehicle of another kind joins without any
change here. Only an answer from the vehicle asked, on its key, naming it, for the candidates asked, and alone
is taken (``answers.py``); every query and every answer is published under ``assignment/reach_*`` so the
recording holds them.

A vehicle is present while it holds its liveliness token and its state was heard within ``--heartbeat``
seconds (``heartbeat.py``). When a vehicle of the plan stops being present the plan is withdrawn at once
(status names the vehicle and why); when it returns, the newest candidates are solved again.

Two workers do the work. The solve worker takes the newest candidates, asks for reach and publishes the plan.
The presence worker alone decides who is present and publishes withdrawals: the liveliness callback and the
state subscription only record what they saw and wake it, and it ticks at least every 50 ms for the heartbeat.
It is not the solve worker because a solve waits on the vehicles' answers (up to ``reach_timeout``), and a
withdrawal must not wait for that. A plan and the withdrawal naming it are published under one lock, in that
order; the plan stream and the ``assignment/solve`` replies are numbered by the plan publisher.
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
        self._answer_pubs_lock = threading.Lock()  # the solve worker and the solve queryable both relay answers
        self.watch = VehicleWatch(timeout=heartbeat)
        self._why_lost: dict[str, str] = {}
        self.state_sub: bus.Subscription | None = None  # the vehicles' states: their heartbeat
        self.plan: GraspAssignment | None = None
        self.planned_vehicles: set[str] = set()  # vehicles of the last optimal plan, kept after a withdrawal
        self.last_optimal: GraspAssignment | None = None
        self.withdrawn_seq: int | None = None  # the optimal plan last withdrawn
        self._lock = threading.Lock()  # the plan state above, held while a plan or a withdrawal is published
        self._watch_lock = threading.Lock()
        self._presence_wake = threading.Event()  # set by the callbacks: something to look at
        self.alive = svc.liveliness(self.on_token)
        self.worker: NewestWorker[GraspCandidates] = NewestWorker("assignment:solve", self._plan, svc.stop_event)
        self._presence = threading.Thread(target=self._presence_loop, name="assignment:presence", daemon=True)

    def start(self) -> None:
        self.worker.start()
        self._presence.start()

    def close(self) -> None:
        """Stop solving and watching and wait, before the publishers close."""
        self.worker.close()
        self._presence_wake.set()
        if self._presence.is_alive():
            self._presence.join(5.0)

    # ----------------------------------------------------------------------------------------- inputs

    def on_candidates(self, _key: str, candidates: GraspCandidates) -> None:
        self.worker.offer(candidates)

    def on_token(self, name: str, up: bool) -> None:
        """Zenoh's liveliness callback: record the change; the presence worker acts on it."""
        with self._watch_lock:
            self.watch.token(name, up)
            if not up:
                self._why_lost[name] = "lost its liveliness"
        self._presence_wake.set()

    def on_state(self, key: str, state: AgentState) -> None:
        names = topics.STATE.match(key, self.svc.prefix)
        if names is None or names["vehicle"] != state.vehicle:
            raise InputError(f"a state naming vehicle {state.vehicle!r} on {key}: not taken as its heartbeat")
        with self._watch_lock:
            self.watch.heard(state.vehicle, time.monotonic())
        self._presence_wake.set()

    def present(self) -> frozenset[str]:
        """The vehicles holding a token whose state was heard within the heartbeat."""
        with self._watch_lock:
            return self.watch.present(time.monotonic())

    # ----------------------------------------------------------------------------------------- presence

    def _presence_loop(self) -> None:
        period = min(0.05, self.watch.timeout / 10)
        while not self.svc.stop_event.is_set():
            self._presence_wake.wait(period)
            self._presence_wake.clear()  # before the tick: a change recorded during it wakes the next one
            if self.svc.stop_event.is_set():
                return
            self._tick()

    def _tick(self) -> None:
        """Act on who is present now (the presence worker only): an expected or planned vehicle that went
        degrades the service, one that returns clears that and solves again, and the newest optimal plan is
        withdrawn while a vehicle of it is not present (whether or not a tick saw that vehicle come)."""
        if self.state_sub is not None and len(self.state_sub.inbox):
            return  # states wait to be handled: this process is behind, not the vehicles silent
        now = time.monotonic()
        with self._lock:
            last = self.last_optimal
            needed = {a.vehicle for a in last.arms} if last is not None and self.withdrawn_seq != last.seq else set()
            watched = set(self.config.expected_vehicles) | self.planned_vehicles
        with self._watch_lock:
            changes = self.watch.changes(now)
            present = self.watch.present(now)
            missing = needed - present
            why = {name: self._why_gone(name, now) for name in missing}
        self.svc.gauge("vehicles_present", len(present))  # harnesses wait on it before their first cloud
        for name, up in changes:
            if name in watched and up:
                self.svc.recover(f"vehicle {name} missing")
                self.worker.kick()  # plan again with the newest candidates
            elif name in watched:
                self.svc.degrade(f"vehicle {name} missing")
        for name in sorted(missing):
            self.svc.degrade(f"vehicle {name} missing")
            self._withdraw(name, why[name])

    def _why_gone(self, name: str, now: float) -> str:
        """Why ``name`` is not present, in words (the watch lock is held)."""
        silent = self.watch.silent_for(name, now)
        if name in self.watch.tokens and silent is not None:
            return f"not heard for {silent:.2f} s (heartbeat {self.watch.timeout:.2f} s)"
        return self._why_lost.get(name, "lost its liveliness")

    def _withdraw(self, name: str, why: str) -> None:
        """Publish a withdrawal naming ``name`` when the newest optimal plan needs it, ``name`` is still not
        present and nothing has withdrawn the plan yet, even if a non-optimal plan came after it (a reach query
        that raced the loss), so everyone who acts on the optimal plan hears that it is void. Decided and
        published under the lock a plan is published under: it names the plan that went out last."""
        with self._lock:
            last = self.last_optimal
            if last is None or name not in {a.vehicle for a in last.arms} or self.withdrawn_seq == last.seq:
                return
            if name in self.present():
                return  # back since the tick looked (or in a plan published since, which checked it)
            self.plan = self.pub.put(
                GraspAssignment(
                    stamp=time.time_ns(),
                    status=AssignmentStatus.WITHDRAWN,
                    reasons=(f"vehicle {name} {why}: plan {last.seq} withdrawn",),
                    candidates_seq=last.candidates_seq,
                    candidates_stamp=last.candidates_stamp,
                    vehicles=tuple(v for v in last.vehicles if v != name),
                    missing=(name,),
                )
            )
            self.withdrawn_seq = last.seq
        self.svc.count("withdrawn")
        self.svc.set_detail(f"plan withdrawn: vehicle {name} missing ({why})")

    # ----------------------------------------------------------------------------------------- solving

    def _answer_pub(self, vehicle: str) -> bus.Publisher[ReachReport]:
        with self._answer_pubs_lock:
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
        self.asked_pub.forward(query)  # the query as the vehicles get it: its seq is the candidate set's
        vehicles = sorted(self.present())
        keys = [topics.REACH.key(p, vehicle=v) for v in vehicles]
        answers = bus.ask_each(self.svc.session, keys, query, ReachReport, timeout=self.reach_timeout)
        for a in answers:
            names = topics.REACH.match(a.asked, p)
            if a.message is not None and names is not None:
                self._answer_pub(names["vehicle"]).forward(a.message)  # the vehicle's answer, as it came
        taken = take_answers(answers, query, p)
        for err in taken.failed:
            self.svc.report_error(topics.REACH.wildcard(p), err, kind="ReachFailed")
        for why in taken.refused:
            self.svc.count("reach_refused")
            self.svc.report_error(topics.REACH.wildcard(p), ReachRefused(why))
        present = self.present()
        return [r for r in taken.reports if r.vehicle in present]

    def solve(self, candidates: GraspCandidates, reports: list[ReachReport] | None = None) -> GraspAssignment:
        """The assignment for ``candidates``, not numbered yet (the plan publisher numbers it)."""
        t0 = time.perf_counter()
        if reports is None:
            reports = self.reports_for(candidates)
        t_reach = time.perf_counter() - t0
        result = solve(candidates, reports, self.config, stamp=time.time_ns())
        result = result.model_copy(update={"total_seconds": time.perf_counter() - t0, "reach_seconds": t_reach})
        self.svc.count(f"plans_{result.status.value}")
        return result

    def _plan(self, candidates: GraspCandidates) -> None:
        try:
            result = self.solve(candidates)
        except Exception as exc:  # the service keeps serving; the failure shows in its status
            self.svc.report_error(topics.CANDIDATES.key(self.svc.prefix), exc)
            return
        with self._lock:  # checked and published in one go: a withdrawal cannot slip in between
            gone = {a.vehicle for a in result.arms} - self.present()
            if gone:  # a vehicle vanished while we solved: do not hand out a plan that needs it
                return
            result = self.plan = self.pub.put(result)
            if result.status == AssignmentStatus.OPTIMAL:
                self.planned_vehicles = {a.vehicle for a in result.arms}
                self.last_optimal = result
        self.svc.set_detail(
            f"plan {result.seq}: {result.status.value}" + (f" ({'; '.join(result.reasons)})" if result.reasons else "")
        )

    def on_request(self, request: SolveRequest) -> GraspAssignment:
        self.svc.count("requests")
        reports = list(request.reports) if request.reports is not None else None
        return self.pub.number(self.solve(request.candidates, reports))  # numbered with the plan stream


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
