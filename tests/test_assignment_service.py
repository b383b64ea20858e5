"""Service level, in process on real Zenoh: the assignment's liveliness callback records a vehicle's loss and
returns; the presence worker publishes the withdrawal, numbered by the plan stream."""

from __future__ import annotations

import threading
import time

import pytest
from factories import agent_state

from schemas import topics
from schemas.geometry import Pose
from schemas.messages import ArmAssignment, AssignmentStatus, GraspAssignment
from services import bus
from services.assignment.config import AssignmentConfig
from services.assignment.service import AssignmentNode
from services.runtime import Service
from services.settings import BusSettings

pytestmark = [pytest.mark.service]


def _plan_with(vehicle: str, seq: int) -> GraspAssignment:
    arm = ArmAssignment(
        vehicle=vehicle, arm="bravo", candidate_id=3, T_world_grasp=Pose.identity(), T_world_pregrasp=Pose.identity(),
        grasp_joints=(0.0,) * 6, pregrasp_joints=(0.0,) * 6, axial=0.5, load_share=1.0, manipulability=0.1, score=0.5,
    )  # fmt: skip
    return GraspAssignment(
        stamp=time.time_ns(), seq=seq, status=AssignmentStatus.OPTIMAL, arms=(arm,), candidates_seq=7,
        candidates_stamp=11, vehicles=("alpha", vehicle),
    )  # fmt: skip


def _plan_listener(session, prefix: str):  # type: ignore[no-untyped-def]
    """(condition, the plans received, the subscription, the 'listener' liveliness token the node waits for)."""
    cond = threading.Condition()
    plans: list[GraspAssignment] = []

    def on_plan(_key: str, plan: GraspAssignment) -> None:
        with cond:
            plans.append(plan)
            cond.notify_all()

    sub = bus.Subscription(session, topics.PLAN.key(prefix), on_plan, model=GraspAssignment)
    token = session.liveliness().declare_token(topics.alive_key(prefix, "listener"))
    return cond, plans, sub, token


def _wait(pred, timeout: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"{what} not seen within {timeout} s"
        time.sleep(0.01)


def test_the_liveliness_callback_does_not_wait_for_a_plan_being_published(router, prefix, session) -> None:
    cond, plans, sub, token = _plan_listener(session, prefix)
    config = AssignmentConfig(expected_vehicles=("alpha", "beta"))
    with Service("assignment", BusSettings(connect=(router,), prefix=prefix)) as svc:
        node = AssignmentNode(svc, config, reach_timeout=1.0, heartbeat=30.0)
        svc.own(node)
        node.start()
        assert node.alive.wait_for({"listener"}, 10)  # the test's subscriber is declared before it
        node.on_token("beta", True)
        node.on_state(topics.STATE.key(prefix, vehicle="beta"), agent_state(0, vehicle="beta"))
        _wait(lambda: "beta" in node.present(), 10, "beta present")
        planned = _plan_with("beta", seq=41)
        with node._lock:  # the plan the solve worker published last
            node.last_optimal, node.planned_vehicles = planned, {"beta"}

        lost = threading.Thread(target=node.on_token, args=("beta", False))
        with node._lock:  # held as the solve worker holds it while it checks and publishes a plan
            lost.start()
            lost.join(5.0)
            returned = not lost.is_alive()
            with cond:
                early = list(plans)
        assert returned, "the liveliness callback waited for the plan being published"
        assert early == []  # the withdrawal waits for the plan in hand, not the callback
        with cond:
            assert cond.wait_for(lambda: plans, 10), "no withdrawal"
        withdrawn = plans[0]
        assert withdrawn.status == AssignmentStatus.WITHDRAWN and withdrawn.missing == ("beta",)
        assert withdrawn.reasons == ("vehicle beta lost its liveliness: plan 41 withdrawn",)
        assert withdrawn.seq == 0 and withdrawn.candidates_seq == 7  # numbered by the plan stream's publisher
        _wait(lambda: svc.health().counters["withdrawn"] == 1, 10, "the withdrawal counted")  # counted once sent
        assert "vehicle beta missing" in svc.health().degraded
    token.undeclare()
    sub.close()


def test_a_plan_is_withdrawn_when_its_vehicle_is_gone_even_if_no_tick_saw_it_come(router, prefix, session) -> None:
    """Withdrawal follows who is present now, not the arrivals and departures the presence worker happened to
    see: here beta comes and goes before the worker's first look."""
    cond, plans, sub, token = _plan_listener(session, prefix)
    with Service("assignment", BusSettings(connect=(router,), prefix=prefix)) as svc:
        node = AssignmentNode(svc, AssignmentConfig(expected_vehicles=("alpha", "beta")), 1.0, heartbeat=30.0)
        svc.own(node)
        assert node.alive.wait_for({"listener"}, 10)
        node.on_token("beta", True)
        node.on_state(topics.STATE.key(prefix, vehicle="beta"), agent_state(0, vehicle="beta"))
        assert "beta" in node.present()
        with node._lock:
            node.last_optimal, node.planned_vehicles = _plan_with("beta", seq=5), {"beta"}
        node.on_token("beta", False)
        node.start()  # the presence worker's first look: beta is not present, and never was to it
        with cond:
            assert cond.wait_for(lambda: plans, 10), "no withdrawal"
        assert plans[0].status == AssignmentStatus.WITHDRAWN and plans[0].missing == ("beta",)
    token.undeclare()
    sub.close()


def test_the_status_counts_the_vehicles_present(router, prefix, session) -> None:
    """A harness waits on this count before its first cloud: a vehicle not yet present to the assignment is not
    asked about reach, and its warm-started answers to the next sets then differ from a run that asked it."""
    with Service("assignment", BusSettings(connect=(router,), prefix=prefix)) as svc:
        node = AssignmentNode(svc, AssignmentConfig(), reach_timeout=1.0, heartbeat=30.0)
        svc.own(node)
        node.start()
        _wait(lambda: svc.health().counters.get("vehicles_present") == 0, 10, "no vehicle present counted")
        node.on_token("beta", True)
        _wait(lambda: svc.health().counters.get("vehicles_present") == 0, 10, "a token alone is not presence")
        node.on_state(topics.STATE.key(prefix, vehicle="beta"), agent_state(0, vehicle="beta"))
        _wait(lambda: svc.health().counters.get("vehicles_present") == 1, 10, "beta counted present")
        node.on_token("beta", False)
        _wait(lambda: svc.health().counters.get("vehicles_present") == 0, 10, "beta no longer counted")
