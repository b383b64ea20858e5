"""What a vehicle refuses before its arm moves (agents.plan_check), on real reach answers of the default alpha.

Each case is one of issue 12's: an injected plan with joints beyond the limits, a malformed one (two joint
values), a stale one, one for a candidate set the vehicle was never asked about, a poisoned one (joint 0 of the
answer shifted by 0.5 rad, as a rogue relay did), one whose joints do not put the tool on the grasp pose.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from helpers_candidates import candidate, pipe_candidates

from agents.plan_check import AnsweredSets, PlanLimits, PlanRefused, check_plan
from agents.reach import reach_report
from agents.vehicle import default_vehicles
from schemas.messages import ArmAssignment, AssignmentStatus, GraspAssignment, ReachQuery

ALPHA = default_vehicles()[0]


@pytest.fixture(scope="module")
def answered_plan() -> tuple[AnsweredSets, GraspAssignment]:
    cands = pipe_candidates(n_axial=5, end_margin=0.5175, angles=(0.0, 0.5, -0.5))
    cands = cands.model_copy(update={"seq": 7, "stamp": 123})
    report = reach_report(ALPHA, ReachQuery.of(cands))
    answered = AnsweredSets()
    answered.note(cands.seq, cands.stamp, report)
    res = next(r for r in report.arms[0].results if r.reachable)
    cand = candidate(cands, res.candidate_id)
    arm = ArmAssignment(
        vehicle="alpha", arm="bravo", candidate_id=cand.id, T_world_grasp=cand.T_frame_grasp,
        T_world_pregrasp=cand.T_frame_pregrasp, grasp_joints=res.grasp_joints, pregrasp_joints=res.pregrasp_joints,
        axial=cand.axial, load_share=0.5, manipulability=res.manipulability, score=0.5,
    )  # fmt: skip
    plan = GraspAssignment(
        stamp=time.time_ns(), seq=3, status=AssignmentStatus.OPTIMAL, arms=(arm,), candidates_seq=7,
        candidates_stamp=123,
    )  # fmt: skip
    return answered, plan


def _with_arm(plan: GraspAssignment, **update: object) -> GraspAssignment:
    return plan.model_copy(update={"arms": (plan.arms[0].model_copy(update=update),), "stamp": time.time_ns()})


def _refusal(answered: AnsweredSets, plan: GraspAssignment, limits: PlanLimits | None = None) -> str:
    with pytest.raises(PlanRefused) as info:
        check_plan(ALPHA, plan, answered, time.time_ns(), limits or PlanLimits())
    return str(info.value)


def test_the_answered_plan_passes(answered_plan) -> None:
    answered, plan = answered_plan
    plan = plan.model_copy(update={"stamp": time.time_ns()})
    assert [a.arm for a in check_plan(ALPHA, plan, answered, time.time_ns())] == ["bravo"]


def test_joints_beyond_limits_refused(answered_plan) -> None:
    answered, plan = answered_plan
    why = _refusal(answered, _with_arm(plan, grasp_joints=(1.0, 4.28, 5.0, 2.72, 4.5, 0.0)))
    assert "outside its limits" in why and "joint 1 = 4.280 rad" in why


def test_two_joint_values_refused(answered_plan) -> None:
    answered, plan = answered_plan
    why = _refusal(answered, _with_arm(plan, grasp_joints=(1.0, 2.0)))
    assert "grasp joints have 2 values, the arm has 6 joints" in why


def test_stale_plan_refused(answered_plan) -> None:
    answered, plan = answered_plan
    old = plan.model_copy(update={"stamp": time.time_ns() - int(30e9)})
    why = _refusal(answered, old, PlanLimits(max_age_s=10.0))
    assert "30." in why and "s old (limit 10.0 s)" in why


def test_other_candidate_set_refused(answered_plan) -> None:
    answered, plan = answered_plan
    other = plan.model_copy(update={"candidates_seq": 8, "stamp": time.time_ns()})
    assert "not asked about" in _refusal(answered, other)


def test_unanswered_candidate_refused(answered_plan) -> None:
    answered, plan = answered_plan
    assert "not answered as reachable" in _refusal(answered, _with_arm(plan, candidate_id=99999))


def test_poisoned_joints_refused(answered_plan) -> None:
    """A relay that shifts joint 0 by 0.5 rad: FK then misses the grasp pose, and the joints are not the answer."""
    answered, plan = answered_plan
    q = np.array(plan.arms[0].grasp_joints)
    q[0] = (q[0] + 0.5) % (2 * np.pi)
    why = _refusal(answered, _with_arm(plan, grasp_joints=tuple(q.tolist())))
    assert "mm and" in why and "from the plan's grasp pose" in why
    # with the FK check alone passing (a looser tolerance), the answered-joints check still refuses it
    why = _refusal(answered, _with_arm(plan, grasp_joints=tuple(q.tolist())), PlanLimits(position_m=10, angle_rad=4))
    assert "grasp joint 0" in why and "off by 0.5000 rad" in why


def test_grasp_pose_moved_refused(answered_plan) -> None:
    answered, plan = answered_plan
    T = plan.arms[0].T_world_grasp
    moved = T.model_copy(update={"position": T.position.model_copy(update={"z": T.position.z + 0.05})})
    why = _refusal(answered, _with_arm(plan, T_world_grasp=moved))
    assert "tool is 50." in why and "from the plan's grasp pose" in why


def test_two_entries_for_one_arm_refused(answered_plan) -> None:
    answered, plan = answered_plan
    twice = plan.model_copy(update={"arms": (plan.arms[0], plan.arms[0]), "stamp": time.time_ns()})
    assert "more than one grasp" in _refusal(answered, twice)


def test_unknown_arm_refused(answered_plan) -> None:
    answered, plan = answered_plan
    assert "has ['bravo']" in _refusal(answered, _with_arm(plan, arm="charlie"))
