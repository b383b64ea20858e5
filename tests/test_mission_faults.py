"""Service level, real processes: a whole mission on one router, then faults injected into it.

Order matters (one mission per module): the mission reaches a plan and both vehicles grasp; malformed messages
on every topic and queryable leave every service serving; the planner killed with -9 and restarted, the mission
goes on; a vehicle vanishes, the plan is withdrawn naming it within 2 s, and it is planned again when the vehicle
returns; finally the recording holds every message the test saw on the bus, the malformed ones included.
"""

from __future__ import annotations

import contextlib
import hashlib
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
from factories import camera_cloud
from procs import wait_alive

from schemas import codec, topics
from schemas.arrays import PackedPoints
from schemas.messages import (
    AgentState,
    AssignmentStatus,
    CameraCloud,
    GraspAssignment,
    GraspCandidates,
    PlanRequest,
    ServiceStatus,
    SolveRequest,
    TaskPhase,
)
from services import bus, mcapfile
from services.app.mission_procs import SERVICES, MissionLayout, MissionProcesses
from services.settings import BusSettings
from services.testing.scans import half_visible_pipe

pytestmark = [pytest.mark.service, pytest.mark.slow]

PREFIX = "faults"


class Mission:
    """The processes of one mission and what the test session sees of it."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        layout = MissionLayout(
            prefix=PREFIX, vehicles=("alpha", "beta"), agent_args=["--scenario", "clean", "--camera-rate", "1"]
        )
        self.procs = MissionProcesses(layout, tmp)
        try:
            self.procs.start_router()
            self.endpoint = self.procs.endpoint
            self.session = bus.open_session(BusSettings(connect=(self.endpoint,), prefix=PREFIX))
            self.seen: Counter[tuple[str, str]] = Counter()  # (key, sha256 of payload) -> count
            self.plans: list[tuple[float, GraspAssignment]] = []
            self.statuses: dict[str, ServiceStatus] = {}
            self.states: dict[str, object] = {}
            self.candidates: dict[int, GraspCandidates] = {}
            self.payloads: dict[str, bytes] = {}  # digest -> the start of the payload, for failure messages
            self.cond = threading.Condition()
            self.raw = bus.Subscription(self.session, f"{PREFIX}/**", self._on_raw, raw=True)
            self.alive = bus.Liveliness(self.session, PREFIX)
            self.recording = tmp / "mission.mcap"
            self.procs.start_recorder(self.recording)
            self.procs.wait_ready(self.alive, ["recorder"], 30)
            self.procs.start_services_and_agents()
        except BaseException:
            self.procs.stop_all()
            raise

    def _on_raw(self, key: str, s: bus.RawSample) -> None:
        with self.cond:
            digest = hashlib.sha256(s.payload).hexdigest()
            self.seen[(key, digest)] += 1
            self.payloads[digest] = s.payload[:300]
            with contextlib.suppress(codec.DecodeError):  # the test's own malformed messages
                self._note(codec.decode(s.payload, s.encoding))
            self.cond.notify_all()

    def _note(self, m: object) -> None:
        if isinstance(m, GraspAssignment):
            self.plans.append((time.monotonic(), m))
        elif isinstance(m, GraspCandidates):
            self.candidates[m.seq] = m
        elif isinstance(m, ServiceStatus):
            self.statuses[m.service] = m
        elif isinstance(m, AgentState):
            self.states[m.vehicle] = m

    def wait(self, pred, timeout: float, what: str) -> None:  # type: ignore[no-untyped-def]
        with self.cond:
            assert self.cond.wait_for(pred, timeout), f"{what} not seen within {timeout} s"

    def close(self) -> None:
        try:
            self.raw.close()
            self.alive.close()
            self.session.close()
        finally:
            self.procs.stop_all()


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory):
    m = Mission(tmp_path_factory.mktemp("mission"))
    try:
        yield m
    finally:
        m.close()


def _optimal_after(m: Mission, t: float) -> bool:
    return any(ts > t and p.status == AssignmentStatus.OPTIMAL for ts, p in m.plans)


def test_mission_plans_and_both_vehicles_grasp(mission: Mission):
    mission.wait(lambda: _optimal_after(mission, 0.0), 180, "an optimal plan")
    plan = next(p for _, p in mission.plans if p.status == AssignmentStatus.OPTIMAL)
    assert {a.vehicle for a in plan.arms} == {"alpha", "beta"}
    sep = abs(plan.arms[0].axial - plan.arms[1].axial)
    assert sep >= 1.0 - 1e-6
    mission.wait(
        lambda: all(getattr(mission.states.get(v), "phase", None) == TaskPhase.GRASPED for v in ("alpha", "beta")),
        60,
        "both vehicles grasped",
    )


GARBAGE = b"\x00not json{"


def test_malformed_messages_on_every_topic_leave_services_serving(mission: Mission):
    s = mission.session
    targets = {  # key -> the service that subscribes to it
        # a camera key of its own: alpha's real frames would replace a malformed one in the keep-newest slot
        topics.CAMERA.key(PREFIX, vehicle="intruder"): "perception",
        topics.PIPE.key(PREFIX): "planner",
        topics.CANDIDATES.key(PREFIX): "assignment",
        topics.PLAN.key(PREFIX): "alpha",
    }
    wrong_schema = codec.encode(PlanRequest(points=PackedPoints.from_xyz_rgb([[0.0, 0.0, 0.0]])))
    cloud = codec.pack(camera_cloud(1, 8, 6, vehicle="intruder"))
    packed_bad = [  # the camera clouds travel packed: a cut one and one of the wrong magic, named as packed
        (cloud[:-5], codec.packed_encoding_of(CameraCloud)),
        (b"\x89TGX" + cloud[4:], codec.packed_encoding_of(CameraCloud)),
    ]
    mission.wait(lambda: all(sv in mission.statuses for sv in targets.values()), 30, "a status from every target")
    for key, service in targets.items():
        # garbage with zenoh's default encoding, and a message of another schema with its own encoding: both are
        # refused on arrival, before a keep-newest slot could let the next real message replace them unread
        pub = s.declare_publisher(key)
        bad = [(GARBAGE, None), (wrong_schema, codec.encoding_of(PlanRequest))]
        for payload, encoding in bad + (packed_bad if service == "perception" else []):
            n = mission.statuses[service].counters.get("rejected", 0)
            pub.put(payload, encoding=encoding)
            mission.wait(
                lambda sv=service, n0=n: mission.statuses[sv].counters.get("rejected", 0) > n0,
                15,
                f"{service} counting a malformed message on {key}",
            )
        pub.undeclare()
    # the queryables answer bad requests with a clear error, and keep answering good ones
    for key in (
        topics.PLAN_QUERY.key(PREFIX),
        topics.SOLVE_QUERY.key(PREFIX),
        topics.REACH.key(PREFIX, vehicle="beta"),
    ):
        replies = s.get(key, payload=GARBAGE, timeout=10)
        errs = [r.err.payload.to_bytes().decode() for r in replies if r.err is not None]
        assert errs and "NotJson" in errs[0], (key, errs)
    before = targets.values()
    for n in before:
        st = mission.statuses[n]
        assert st.last_error, n
        assert any(k in st.last_error for k in ("NotJson", "ValidationFailed", "UnknownSchema", "BadMagic"))
    # still serving: a fresh plan arrives, and the queryables answer good requests
    t = time.monotonic()
    mission.wait(lambda: _optimal_after(mission, t), 120, "an optimal plan after the malformed messages")
    plan = next(p for ts, p in reversed(mission.plans) if p.status == AssignmentStatus.OPTIMAL)
    cands = mission.candidates[plan.candidates_seq]  # candidates that did give an optimal plan
    reply = bus.request(s, topics.SOLVE_QUERY.key(PREFIX), SolveRequest(candidates=cands), GraspAssignment, timeout=60)
    assert reply.status == AssignmentStatus.OPTIMAL, reply.reasons
    scan = half_visible_pipe(0.0375, 2.0, n_points=5000, seed=3)
    planned = bus.request(
        s,
        topics.PLAN_QUERY.key(PREFIX),
        PlanRequest(points=PackedPoints.from_xyz_rgb(scan.points)),
        GraspCandidates,
        timeout=30,
    )
    assert planned.candidates and abs(planned.pipe.radius - 0.0375) < 0.002


def test_planner_killed_and_restarted_mission_goes_on(mission: Mission):
    mission.procs.kill("planner")
    assert mission.alive.wait_for({"planner"}, 10, present=False)
    mission.procs.restart("planner")
    t = time.monotonic()
    wait_alive(mission.session, PREFIX, "planner", timeout=60)
    mission.wait(lambda: _optimal_after(mission, t), 120, "an optimal plan from the restarted planner")


def test_vehicle_vanishes_plan_withdrawn_then_replanned(mission: Mission):
    t = time.monotonic()
    mission.wait(lambda: _optimal_after(mission, t - 60), 120, "a current optimal plan")
    killed = time.monotonic()
    mission.procs.kill("beta")
    mission.wait(
        lambda: any(
            ts > killed and p.status == AssignmentStatus.WITHDRAWN and "beta" in p.missing for ts, p in mission.plans
        ),
        5,
        "a withdrawn plan naming beta",
    )
    withdrawn_at = next(ts for ts, p in mission.plans if ts > killed and p.status == AssignmentStatus.WITHDRAWN)
    assert withdrawn_at - killed <= 2.0
    mission.wait(lambda: "beta" in mission.statuses["assignment"].detail, 3, "assignment status naming beta")
    # no optimal plan while beta is gone
    time_gone = time.monotonic()
    mission.procs.restart("beta")
    wait_alive(mission.session, PREFIX, "beta", timeout=60)
    mission.wait(lambda: _optimal_after(mission, time_gone), 120, "an optimal plan once beta is back")
    back = next(p for ts, p in mission.plans if ts > time_gone and p.status == AssignmentStatus.OPTIMAL)
    assert {a.vehicle for a in back.arms} == {"alpha", "beta"}
    between = [p for ts, p in mission.plans if withdrawn_at < ts < time_gone]
    assert all(p.status != AssignmentStatus.OPTIMAL for p in between)


def test_recording_keeps_every_message_seen_on_the_bus(mission: Mission):
    codes = mission.procs.stop_group([*SERVICES, "alpha", "beta"])
    failed = {name: code for name, code in codes.items() if code != 0}
    assert not failed, {name: (code, mission.procs.procs[name].tail()) for name, code in failed.items()}
    with mission.cond:
        seen = Counter(mission.seen)
    assert mission.procs.stop("recorder", timeout=120) == 0
    recorded: Counter[tuple[str, str]] = Counter(
        (m.topic, hashlib.sha256(m.data).hexdigest()) for m in mcapfile.read_messages(mission.recording)
    )
    missing = {k: n for k, n in seen.items() if recorded[k] < n and not k[0].endswith("recorder/status")}
    # A camera frame may be shed by the recorder's stated policy (issue 15): then a marker on the key's
    # twingrasp.shed channel stands for it. Everything else must be there.
    shed = Counter(m.topic for m in mcapfile.read_messages(mission.recording, include_shed=True) if m.shed)
    unaccounted: Counter[str] = Counter()
    for (topic, digest), n in missing.items():
        unaccounted[topic] += n - recorded[(topic, digest)]
    missing = {
        k: n for k, n in missing.items() if not (k[0].endswith("/camera/points") and unaccounted[k[0]] <= shed[k[0]])
    }
    assert not missing, f"not in the recording: {[(k, mission.payloads[d]) for k, d in missing]}"
    rejected = [m for m in mcapfile.read_messages(mission.recording) if m.rejected]
    assert sum(1 for m in rejected if m.data == GARBAGE) >= 4  # one per topic, each kept, flagged
    assert len(seen) > 100
    cams = [c for c in mcapfile.info(mission.recording)["channels"] if c["topic"].endswith("/camera/points")]
    good = {c["message_encoding"] for c in cams if not (c["rejected"] or c["shed"])}
    assert good == {"twingrasp-packed"}, cams  # the vehicles' clouds went packed, and were planned from
