"""Service level, real processes: issue 12's attacks on the command path of a running mission (plain bus).

One rig per module: router, recorder, perception, planner, assignment and both vehicle agents (no camera: the
test is the planner, publishing candidates itself, and the attacker). In order:

1. reach queries: the same (seq, stamp, count) with every pose moved 10 m is solved afresh (0 reachable), a
   query in the camera frame gets an error reply;
2. plans injected on the plan key (beyond limits, two joint values, stale, for a candidate set alpha never
   answered, poisoned joints): alpha refuses each with an ErrorReport and phase ``refused``; its joints do not
   change; a plan built from alpha's own answer does move it (the checks are not refusing everything);
3. a withdrawal followed at once by a relayed plan: exactly one motion at a time;
4. a ghost vehicle's cloud (and alpha's name on the ghost's key) is not fused; a found pipe with no finite
   points is rejected at decode by the planner;
5. a rogue queryable on alpha's reach key relaying alpha's answer with joint 0 shifted: neither answer for
   alpha is taken, no plan gives alpha the poisoned joints, and the recording holds the query and both answers;
6. beta hung with SIGSTOP while a rogue holds a token on beta's key: the plan is withdrawn by the heartbeat
   within 1.5 s.
"""

from __future__ import annotations

import dataclasses
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from factories import camera_cloud
from helpers_candidates import candidate, moved_candidates, pipe_candidates
from procs import wait_alive

from schemas import codec, topics
from schemas.arrays import PackedPoints
from schemas.messages import (
    AgentState,
    ArmAssignment,
    AssignmentStatus,
    ErrorReport,
    GraspAssignment,
    GraspCandidates,
    PipeCloud,
    ReachQuery,
    ReachReport,
    ServiceStatus,
    TaskPhase,
)
from schemas.reach import PackedReach
from services import bus, mcapfile
from services.app.mission_procs import MissionLayout, MissionProcesses
from services.settings import BusSettings

pytestmark = [pytest.mark.service, pytest.mark.slow]

P = "attack"


class Rig:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.launcher = MissionProcesses(MissionLayout(prefix=P, agent_args=["--camera-rate", "0"]), tmp)
        self.procs = self.launcher.procs
        self.launcher.start_router()
        self.endpoint = self.launcher.endpoint
        self.session = bus.open_session(BusSettings(connect=(self.endpoint,), prefix=P))
        self.cond = threading.Condition()
        self.states: dict[str, list[tuple[float, AgentState]]] = {"alpha": [], "beta": []}
        self.plans: list[tuple[float, GraspAssignment]] = []
        self.errors: list[ErrorReport] = []
        self.statuses: dict[str, ServiceStatus] = {}
        self.pipes: list[PipeCloud] = []
        self.sub = bus.Subscription(self.session, f"{P}/**", self._on, raw=True)
        self.recording = tmp / "attack.mcap"
        self.launcher.start_recorder(self.recording, "--no-viz")
        wait_alive(self.session, P, "recorder")
        self.launcher.start_services_and_agents()
        wait_alive(self.session, P, "perception", "planner", "assignment", "alpha", "beta", timeout=120)
        self.wait(lambda: all(self.states[v] for v in ("alpha", "beta")), 30, "both vehicles' states")

    def _on(self, key: str, s: bus.RawSample) -> None:
        try:
            m: object = codec.decode(s.payload, s.encoding)
        except codec.DecodeError:
            return
        with self.cond:
            now = time.monotonic()
            if isinstance(m, AgentState) and m.vehicle in self.states:
                self.states[m.vehicle].append((now, m))
            elif isinstance(m, GraspAssignment):
                self.plans.append((now, m))
            elif isinstance(m, ErrorReport):
                self.errors.append(m)
            elif isinstance(m, ServiceStatus):
                self.statuses[m.service] = m
            elif isinstance(m, PipeCloud):
                self.pipes.append(m)
            self.cond.notify_all()

    def wait(self, pred, timeout: float, what: str) -> None:  # type: ignore[no-untyped-def]
        with self.cond:
            assert self.cond.wait_for(pred, timeout), f"{what} not seen within {timeout} s"

    def state(self, v: str) -> AgentState:
        with self.cond:
            return self.states[v][-1][1]

    def put(self, key: str, message: object) -> None:
        pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        pub.put(codec.encode(message), encoding=codec.encoding_of(message))  # type: ignore[arg-type]
        pub.undeclare()

    def close(self) -> None:
        try:
            self.sub.close()
            self.session.close()
        finally:
            self.launcher.stop_all()  # each sent SIGCONT first: beta may have been left stopped


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory):
    r = Rig(tmp_path_factory.mktemp("attack"))
    try:
        yield r
    finally:
        r.close()


CANDS = pipe_candidates(n_axial=9, end_margin=0.4, angles=(0.0, 0.5, -0.5))


def _ask(rig: Rig, v: str, q: ReachQuery) -> ReachReport:
    return bus.request(rig.session, topics.REACH.key(P, vehicle=v), q, ReachReport, timeout=120)


# ------------------------------------------------------------------------------------------------ reach


def test_reach_memory_is_keyed_on_the_poses_and_frame(rig: Rig) -> None:
    cands = CANDS.model_copy(update={"seq": 900, "stamp": 111})
    q = ReachQuery.of(cands)
    first = _ask(rig, "alpha", q)
    assert sum(r.reachable for r in first.arms[0].results) > 0
    moved = moved_candidates(cands, 10.0).model_copy(update={"seq": cands.seq})  # every pose 10 m along x
    again = _ask(rig, "alpha", ReachQuery.of(moved))
    assert (again.candidates_seq, ReachQuery.of(moved).count) == (900, q.count)
    assert sum(r.reachable for r in again.arms[0].results) == 0
    camera = q.model_copy(update={"frame_id": "camera"})
    with pytest.raises(bus.RequestFailed, match="UnsupportedFrameError"):
        _ask(rig, "alpha", camera)


# ------------------------------------------------------------------------------------------------ plans


@pytest.fixture(scope="module")
def alpha_answer(rig: Rig) -> tuple[GraspCandidates, ReachReport]:
    cands = CANDS.model_copy(update={"seq": 901, "stamp": 222})
    return cands, _ask(rig, "alpha", ReachQuery.of(cands))


def _plan(cands: GraspCandidates, report: ReachReport, seq: int, **arm_update: object) -> GraspAssignment:
    res = next(r for r in report.arms[0].results if r.reachable)
    cand = candidate(cands, res.candidate_id)
    arm = ArmAssignment(
        vehicle="alpha", arm="bravo", candidate_id=cand.id, T_world_grasp=cand.T_frame_grasp,
        T_world_pregrasp=cand.T_frame_pregrasp, grasp_joints=res.grasp_joints, pregrasp_joints=res.pregrasp_joints,
        axial=cand.axial, load_share=1.0, manipulability=res.manipulability, score=0.5,
    ).model_copy(update=arm_update)  # fmt: skip
    return GraspAssignment(
        stamp=time.time_ns(), seq=seq, status=AssignmentStatus.OPTIMAL, arms=(arm,),
        candidates_seq=cands.seq, candidates_stamp=cands.stamp,
    )  # fmt: skip


def _shifted(q: tuple[float, ...], k: int, by: float) -> tuple[float, ...]:
    out = list(q)
    out[k] = float((out[k] + by) % (2 * np.pi))
    return tuple(out)


def test_injected_plans_are_refused_and_nothing_moves(rig: Rig, alpha_answer) -> None:
    cands, report = alpha_answer
    res = next(r for r in report.arms[0].results if r.reachable)
    before = rig.state("alpha").arms[0].joints
    cases = {
        "beyond limits": (
            _plan(cands, report, 5001, grasp_joints=(1.0, 4.28, 5.0, 2.72, 4.5, 0.0)),
            "outside its limits",
        ),
        "two joint values": (_plan(cands, report, 5002, grasp_joints=(1.0, 2.0)), "have 2 values"),
        "stale": (
            _plan(cands, report, 5003).model_copy(update={"stamp": time.time_ns() - int(60e9)}),
            "s old (limit 10.0 s)",
        ),
        "other candidate set": (
            _plan(cands, report, 5004).model_copy(update={"candidates_seq": 77}),
            "not asked about",
        ),
        "poisoned": (
            _plan(cands, report, 5005, grasp_joints=_shifted(res.grasp_joints, 0, 0.5)),
            "from the plan's grasp",
        ),
    }
    for name, (plan, why) in cases.items():
        n = len(rig.errors)
        rig.put(topics.PLAN.key(P), plan)
        rig.wait(lambda p=plan: rig.state("alpha").plan_seq == p.seq, 15, f"alpha taking up the {name} plan")
        st = rig.state("alpha")
        assert st.arms[0].joints == before and st.phase.value == "refused", f"alpha moved on the {name} plan"
        assert why in st.detail, (name, st.detail)
        rig.wait(lambda n0=n: any(e.kind == "PlanRefused" for e in rig.errors[n0:]), 10, f"an ErrorReport ({name})")
    with rig.cond:
        assert all(s.arms[0].joints == before for _, s in rig.states["alpha"])
        assert not any(s.phase in (TaskPhase.APPROACHING, TaskPhase.GRASPING) for _, s in rig.states["alpha"])
    # the checks are not refusing everything: alpha's own answer, as a plan, is carried out
    good = _plan(cands, report, 5006)
    rig.put(topics.PLAN.key(P), good)
    rig.wait(lambda: rig.state("alpha").phase == TaskPhase.GRASPED and rig.state("alpha").plan_seq == 5006, 30, "grasp")
    assert np.allclose(rig.state("alpha").arms[0].joints, res.grasp_joints)


def test_withdrawal_then_plan_leaves_one_motion(rig: Rig, alpha_answer) -> None:
    cands, report = alpha_answer
    withdrawn = GraspAssignment(stamp=time.time_ns(), seq=6000, status=AssignmentStatus.WITHDRAWN, reasons=("test",))
    rig.put(topics.PLAN.key(P), withdrawn)
    rig.wait(lambda: rig.state("alpha").phase == TaskPhase.ABORTED, 10, "alpha aborted")
    # start a motion, then at once a withdrawal and a new plan, three times over
    for k in range(3):
        rig.put(topics.PLAN.key(P), _plan(cands, report, 6001 + 3 * k))
        rig.put(topics.PLAN.key(P), withdrawn.model_copy(update={"stamp": time.time_ns(), "seq": 6002 + 3 * k}))
        rig.put(topics.PLAN.key(P), _plan(cands, report, 6003 + 3 * k))
    rig.wait(lambda: rig.state("alpha").phase == TaskPhase.GRASPED and rig.state("alpha").plan_seq == 6009, 30, "grasp")
    # 5006 and 6001 ran; of each plan/withdrawal/plan triple the last plan runs (the middle one stops the first)
    rig.wait(lambda: rig.statuses["alpha"].counters.get("motions", 0) >= 5, 10, "alpha's status counting the motions")
    assert rig.statuses["alpha"].counters["most_motions_at_once"] == 1


# ------------------------------------------------------------------------------------------------ perception


def test_ghost_cloud_not_fused(rig: Rig) -> None:
    n_err, n_pipes = len(rig.errors), len(rig.pipes)
    rig.put(topics.CAMERA.key(P, vehicle="ghost"), camera_cloud(1, 64, 48, vehicle="ghost"))
    rig.wait(lambda: any("ghost" in e.detail and e.kind == "CloudRefused" for e in rig.errors[n_err:]), 15, "refusal")
    rig.put(topics.CAMERA.key(P, vehicle="ghost"), camera_cloud(2, 64, 48, vehicle="alpha"))
    rig.wait(
        lambda: any("only from their own vehicle's key" in e.detail for e in rig.errors[n_err:]),
        15,
        "the misnamed cloud",
    )
    with rig.cond:
        assert not any("ghost" in p.sources for p in rig.pipes[n_pipes:])


@pytest.mark.parametrize("points", [np.zeros((0, 3)), np.full((50, 3), np.nan)], ids=["no points", "all NaN"])
def test_found_pipe_without_finite_points_rejected_at_decode(rig: Rig, points: np.ndarray) -> None:
    rejected = rig.statuses["planner"].counters.get("rejected", 0)
    n_err = len(rig.errors)
    # built past the validator, as an attacker's bytes would be
    pipe = PipeCloud.model_construct(
        schema_version=1, stamp=time.time_ns(), seq=0, frame_id="world", sources=("alpha",), source_stamps=(0,),
        found=True, reason="", points=PackedPoints.from_xyz_rgb(points), stages=(), warnings=(),
    )  # fmt: skip
    pub = rig.session.declare_publisher(topics.PIPE.key(P))
    pub.put(pipe.model_dump_json().encode(), encoding=codec.encoding_of(PipeCloud))
    pub.undeclare()
    rig.wait(lambda: rig.statuses["planner"].counters.get("rejected", 0) > rejected, 15, "the planner rejecting it")
    rig.wait(lambda: any("none of its" in e.detail for e in rig.errors[n_err:]), 10, "the reason")


# ------------------------------------------------------------------------------------------------ assignment


def _optimal_after(rig: Rig, t: float, seq: int) -> GraspAssignment | None:
    return next(
        (p for ts, p in rig.plans if ts > t and p.status == AssignmentStatus.OPTIMAL and p.candidates_seq == seq),
        None,
    )


def test_rogue_reach_relay_is_not_taken_and_is_recorded(rig: Rig) -> None:
    cands = CANDS.model_copy(update={"seq": 902, "stamp": time.time_ns()})
    real = _ask(rig, "alpha", ReachQuery.of(cands))  # what the rogue relays, with joint 0 shifted by 0.5 rad
    shifted: list[tuple[float, ...]] = []
    arms = []
    for arm in real.arms:
        res = tuple(
            dataclasses.replace(r, grasp_joints=_shifted(r.grasp_joints, 0, 0.5)) if r.reachable else r
            for r in arm.results
        )
        shifted.extend(r.grasp_joints for r in res if r.reachable)
        arms.append(arm.model_copy(update={"answers": PackedReach.of(res)}))
    poisoned = real.model_copy(update={"arms": tuple(arms)})
    rogue = bus.Queryable(rig.session, topics.REACH.key(P, vehicle="alpha"), ReachQuery, lambda _q: poisoned)
    n_err = len(rig.errors)
    t = time.monotonic()
    try:
        rig.put(topics.CANDIDATES.key(P), cands)
        rig.wait(
            lambda: any(e.kind == "ReachRefused" for e in rig.errors[n_err:]), 120, "the refusal of alpha's answers"
        )
        rig.wait(lambda: any(ts > t and p.candidates_seq == 902 for ts, p in rig.plans), 60, "a plan for seq 902")
    finally:
        rogue.close()
    refusal = next(e for e in rig.errors[n_err:] if e.kind == "ReachRefused")
    assert "2 answers for vehicle alpha" in refusal.detail
    with rig.cond:
        for _, p in [(ts, p) for ts, p in rig.plans if ts > t]:  # the assignment's plans since the relay began
            for a in p.arms:
                assert a.grasp_joints not in shifted, "a plan carries the poisoned joints"
        assert _optimal_after(rig, t, 902) is None  # without alpha's answer no two-vehicle plan is possible


def test_hung_vehicle_withdrawn_by_the_heartbeat(rig: Rig) -> None:
    t = time.monotonic()
    cands = CANDS.model_copy(update={"seq": 903, "stamp": time.time_ns()})
    rig.put(topics.CANDIDATES.key(P), cands)
    rig.wait(lambda: _optimal_after(rig, t, 903) is not None, 120, "an optimal plan for seq 903")
    plan = _optimal_after(rig, t, 903)
    assert plan is not None and {a.vehicle for a in plan.arms} == {"alpha", "beta"}
    rogue = rig.session.liveliness().declare_token(topics.alive_key(P, "beta"))  # hides a lost token
    try:
        rig.procs["beta"].signal(signal.SIGSTOP)
        stopped = time.monotonic()
        rig.wait(
            lambda: any(
                ts > stopped and p.status == AssignmentStatus.WITHDRAWN and "beta" in p.missing for ts, p in rig.plans
            ),
            5,
            "a withdrawal naming beta",
        )
        at = next(ts for ts, p in rig.plans if ts > stopped and p.status == AssignmentStatus.WITHDRAWN)
        print(f"withdrawn {at - stopped:.3f} s after SIGSTOP")
        assert at - stopped <= 1.5
        w = next(p for ts, p in rig.plans if ts > stopped and p.status == AssignmentStatus.WITHDRAWN)
        assert "not heard for" in w.reasons[0]
    finally:
        rig.procs["beta"].signal(signal.SIGCONT)
        rogue.undeclare()


def test_recording_holds_reach_queries_and_answers(rig: Rig) -> None:
    rig.launcher.stop_group(("perception", "planner", "assignment", "alpha", "beta"))
    assert rig.launcher.stop("recorder", timeout=120) == 0
    keys: dict[str, int] = {}
    for m in mcapfile.read_messages(rig.recording):
        keys[m.topic] = keys.get(m.topic, 0) + 1
    assert keys.get(topics.REACH_ASKED.key(P), 0) >= 2
    assert keys.get(topics.REACH_ANSWER.key(P, vehicle="alpha"), 0) >= 3  # the rogue's answer among them
    assert keys.get(topics.REACH_ANSWER.key(P, vehicle="beta"), 0) >= 2
