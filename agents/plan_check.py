"""What a vehicle checks of a plan before any of its arms moves (pure: models and numpy, no bus).

A plan reaches the vehicle over the bus, so anyone who can publish on the plan key could send one. The vehicle
therefore trusts nothing in it that it can check itself:

- well formed: at most one entry per arm of this vehicle, each naming an arm it has, joint vectors of the arm's
  length, every value finite;
- fresh: stamped no more than ``max_age_s`` ago (and not from the future by more than that);
- answered: the plan's candidate set (seq and stamp) is one this vehicle answered a reach query for, each
  entry's candidate is one it said its arm reaches, and the joints are the ones it answered;
- within limits: every joint vector inside the arm's limits;
- on target: the vehicle's own forward kinematics at the grasp and pre-grasp joints puts the tool within
  ``position_m`` / ``angle_rad`` of the plan's grasp and pre-grasp poses (either jaw orientation).

A refusal names the first failed check with its numbers; nothing moves.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from agents.ik import R_FLIP, pose_errors
from agents.kinematics import from_reported
from agents.vehicle import ArmConfig, VehicleConfig, VehicleModelError
from schemas.messages import ArmAssignment, GraspAssignment, ReachReport


class PlanRefused(VehicleModelError):
    """A plan the vehicle will not carry out; the message says which check failed, with numbers."""


@dataclass(frozen=True)
class PlanLimits:
    """How strict the checks are."""

    max_age_s: float = 10.0  # a plan stamped longer ago than this is stale [s]
    position_m: float = 0.005  # FK tool point vs the plan's pose [m]
    angle_rad: float = float(np.deg2rad(2.0))  # FK tool orientation vs the plan's pose [rad]
    joints_rad: float = 1e-6  # plan joints vs the joints this vehicle answered [rad]


Answer = tuple[tuple[float, ...], tuple[float, ...]]  # (grasp joints, pre-grasp joints), reported [rad]


@dataclass
class AnsweredSets:
    """The reachable answers this vehicle gave, per candidate set (seq, stamp), newest ``keep`` sets."""

    keep: int = 16
    sets: OrderedDict[tuple[int, int], dict[tuple[str, int], Answer]] = field(default_factory=OrderedDict)

    def note(self, candidates_seq: int, candidates_stamp: int, report: ReachReport) -> None:
        answers: dict[tuple[str, int], Answer] = {}
        for arm in report.arms:
            a = arm.answers.arrays()
            for r in np.flatnonzero(a.reachable):
                answers[(arm.arm, int(a.candidate_id[r]))] = (
                    tuple(a.grasp_joints[r].tolist()),
                    tuple(a.pregrasp_joints[r].tolist()),
                )
        key = (candidates_seq, candidates_stamp)
        self.sets[key] = answers
        self.sets.move_to_end(key)
        while len(self.sets) > self.keep:
            self.sets.popitem(last=False)

    def get(self, candidates_seq: int, candidates_stamp: int) -> dict[tuple[str, int], Answer] | None:
        return self.sets.get((candidates_seq, candidates_stamp))


def _arm(vehicle: VehicleConfig, name: str) -> ArmConfig:
    for arm in vehicle.arms:
        if arm.name == name:
            return arm
    raise PlanRefused(f"the plan names arm {name!r}; vehicle {vehicle.name!r} has {[a.name for a in vehicle.arms]}")


def _well_formed(vehicle: VehicleConfig, mine: list[ArmAssignment]) -> None:
    arms = [a.arm for a in mine]
    dup = sorted({a for a in arms if arms.count(a) > 1})
    if dup:
        raise PlanRefused(f"the plan gives arm(s) {dup} of {vehicle.name!r} more than one grasp")
    for a in mine:
        n = len(_arm(vehicle, a.arm).joint_names)
        for what, q in (("grasp", a.grasp_joints), ("pre-grasp", a.pregrasp_joints)):
            if len(q) != n:
                raise PlanRefused(f"arm {a.arm!r}: {what} joints have {len(q)} values, the arm has {n} joints")
            if not np.all(np.isfinite(q)):
                raise PlanRefused(f"arm {a.arm!r}: {what} joints are not all finite: {list(q)}")


def _fresh(plan: GraspAssignment, now_ns: int, limits: PlanLimits) -> None:
    age = (now_ns - plan.stamp) / 1e9
    if age > limits.max_age_s:
        raise PlanRefused(f"plan {plan.seq} is {age:.1f} s old (limit {limits.max_age_s:.1f} s)")
    if age < -limits.max_age_s:
        raise PlanRefused(f"plan {plan.seq} is stamped {-age:.1f} s in the future (limit {limits.max_age_s:.1f} s)")


def _answered(plan: GraspAssignment, mine: list[ArmAssignment], answered: AnsweredSets, limits: PlanLimits) -> None:
    got = answered.get(plan.candidates_seq, plan.candidates_stamp)
    if got is None:
        raise PlanRefused(
            f"plan {plan.seq} is for candidate set seq {plan.candidates_seq} stamp {plan.candidates_stamp}, "
            f"which this vehicle was not asked about (it answered {len(answered.sets)} recent sets)"
        )
    for a in mine:
        ans = got.get((a.arm, a.candidate_id))
        if ans is None:
            raise PlanRefused(f"arm {a.arm!r}: candidate {a.candidate_id} was not answered as reachable by this arm")
        for what, q, q_ans in (("grasp", a.grasp_joints, ans[0]), ("pre-grasp", a.pregrasp_joints, ans[1])):
            d = np.abs(np.asarray(q, dtype=float) - np.asarray(q_ans, dtype=float))
            d = np.minimum(d, 2 * np.pi - d)  # reported joints wrap at 2 pi
            if float(d.max()) > limits.joints_rad:
                k = int(np.argmax(d))
                raise PlanRefused(
                    f"arm {a.arm!r}: {what} joint {k} is {q[k]:.4f} rad, this vehicle answered {q_ans[k]:.4f} rad "
                    f"for candidate {a.candidate_id} (off by {d[k]:.4f} rad)"
                )


def _limits_and_target(vehicle: VehicleConfig, a: ArmAssignment, limits: PlanLimits) -> None:
    arm = _arm(vehicle, a.arm)
    kin = arm.kinematics()
    T_world_base = vehicle.T_world_vehicle @ arm.mount.matrix()
    for what, q_rep, pose in (
        ("pre-grasp", a.pregrasp_joints, a.T_world_pregrasp),
        ("grasp", a.grasp_joints, a.T_world_grasp),
    ):
        q = from_reported(np.asarray(q_rep, dtype=float), arm.zero_offsets, kin)
        if not bool(kin.within_limits(q)[0]):
            lo, hi = kin.lower, kin.upper
            k = int(np.flatnonzero((q < lo - 1e-9) | (q > hi + 1e-9))[0])
            raise PlanRefused(
                f"arm {a.arm!r}: {what} joint {k} = {q_rep[k]:.3f} rad (reported) is outside its limits "
                f"[{lo[k]:.3f}, {hi[k]:.3f}] rad"
            )
        T_tool = (T_world_base @ kin.fk(q))[None]
        T_goal = pose.to_matrix()[None]
        pe, oe = pose_errors(T_goal, T_tool)
        pe_f, oe_f = pose_errors(T_goal @ R_FLIP, T_tool)
        if pe_f[0] + oe_f[0] < pe[0] + oe[0]:
            pe, oe = pe_f, oe_f
        if pe[0] > limits.position_m or oe[0] > limits.angle_rad:
            raise PlanRefused(
                f"arm {a.arm!r}: at the plan's {what} joints the tool is {pe[0] * 1e3:.1f} mm and "
                f"{np.rad2deg(oe[0]):.2f} deg from the plan's {what} pose (tolerance {limits.position_m * 1e3:.1f} mm, "
                f"{np.rad2deg(limits.angle_rad):.2f} deg)"
            )


def check_plan(
    vehicle: VehicleConfig,
    plan: GraspAssignment,
    answered: AnsweredSets,
    now_ns: int,
    limits: PlanLimits = PlanLimits(),
) -> list[ArmAssignment]:
    """This vehicle's entries of an optimal plan once every check passed; PlanRefused naming the first failure."""
    mine = [a for a in plan.arms if a.vehicle == vehicle.name]
    _well_formed(vehicle, mine)
    _fresh(plan, now_ns, limits)
    for a in mine:
        _limits_and_target(vehicle, a, limits)
    _answered(plan, mine, answered, limits)
    return mine
