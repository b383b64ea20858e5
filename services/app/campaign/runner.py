"""One campaign mission in-process: the same pure cores, in the same order, as the services on the bus.

The vehicles' two camera clouds go in one at a time, as the bus harness publishes them (``busrun.py``):
perception fuses each new cloud with the other vehicle's that is fresh (within its 1 s window), the planner fits
and proposes candidates, every vehicle answers reach from its own body (keeping its warm-start memory), the
assignment solves, and each vehicle carries out the first optimal plan for it that passes its own checks
(``agents.plan_check``, all but the plan's age on arrival, which is the bus's timing), as an agent ignores later
plans while it is busy. The plan carried out is then judged
at the true geometry (``judge.py``) and the truth's own feasibility decided by the exhaustive oracle
(``truth.py``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.missions import MissionBase
from agents.plan_check import AnsweredSets, PlanRefused, check_plan
from agents.process import SimCamera
from agents.reach import ReachMemory, reach_maps_for, reach_report
from schemas.messages import (
    ArmAssignment,
    AssignmentStatus,
    CameraCloud,
    GraspAssignment,
    GraspCandidates,
    PipeCloud,
    ReachQuery,
)
from services.app.campaign.judge import judge
from services.app.campaign.truth import Truth, TruthVerdict, truth_feasible, truth_of
from services.assignment.config import AssignmentConfig
from services.assignment.solver import solve
from services.perception.config import PerceptionConfig
from services.perception.pipeline import SelectionMemo, perceive_clouds
from services.planner.config import PlannerConfig
from services.planner.planning import plan as plan_pipe

FRESH_NS = 1_000_000_000  # perception's --fresh default
CLOUD_GAP_NS = 50_000_000  # the second vehicle's cloud is stamped this much after the first


@dataclass(frozen=True)
class Configs:
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    assignment: AssignmentConfig = field(default_factory=AssignmentConfig)


@dataclass
class Steps:
    """What the product did with the mission's clouds."""

    pipes: list[PipeCloud] = field(default_factory=list)
    candidates: list[GraspCandidates] = field(default_factory=list)
    plans: list[GraspAssignment] = field(default_factory=list)
    executed: dict[str, tuple[GraspAssignment, list[ArmAssignment]]] = field(default_factory=dict)  # per vehicle
    refused: dict[str, str] = field(default_factory=dict)


@dataclass
class MissionRun:
    index: int
    seed: int
    mission: MissionBase
    params: dict[str, Any]
    truth: Truth
    verdict: TruthVerdict
    steps: Steps
    outcome: str  # grasped, infeasible, failed
    reason: str
    kinds: list[str]
    cause: str  # "", perception, fit, reach, assignment, execution
    seconds: dict[str, float]
    accuracy: dict[str, float]
    arms: list[dict[str, Any]]
    judged: Any = None  # judge.Verdict when a plan was carried out
    clouds: list[CameraCloud] = field(default_factory=list)


def render_clouds(mission: MissionBase, truth: Truth, base_stamp: int) -> list[CameraCloud]:
    """Each vehicle's camera cloud, from where it hovers, in vehicle-name order."""
    camera = SimCamera(mission.tank_scenario(), mission.resolution, mission.seed, mission.camera)
    return [
        camera.frame(v.T_world_vehicle, v.name, base_stamp + i * CLOUD_GAP_NS, 0)
        for i, v in enumerate(sorted(truth.believed, key=lambda v: v.name))
    ]


def run_product(mission: MissionBase, truth: Truth, clouds: list[CameraCloud], cfg: Configs,
                seconds: dict[str, float]) -> Steps:  # fmt: skip
    """The services' pure cores on the clouds, one cloud at a time (see the module doc)."""
    steps = Steps()
    memo = SelectionMemo()
    latest: dict[str, CameraCloud] = {}
    vehicles = sorted(truth.believed, key=lambda v: v.name)
    maps = {v.name: reach_maps_for(v) for v in vehicles}
    memory = {v.name: ReachMemory() for v in vehicles}
    answered = {v.name: AnsweredSets() for v in vehicles}
    for k in ("perception", "planner", "reach", "assignment"):
        seconds.setdefault(k, 0.0)
    for cloud in clouds:
        latest[cloud.vehicle] = cloud
        fresh = [c for c in latest.values() if abs(cloud.stamp - c.stamp) <= FRESH_NS]
        t0 = time.perf_counter()
        pipe = perceive_clouds(sorted(fresh, key=lambda c: c.vehicle), cfg.perception, memo)
        seconds["perception"] += time.perf_counter() - t0
        steps.pipes.append(pipe)
        if not pipe.found:
            continue
        t0 = time.perf_counter()
        cands = plan_pipe(pipe.points.xyz(), cfg.planner, "fit", frame_id=pipe.frame_id, stamp=time.time_ns(),
                          seq=len(steps.candidates), pipe_stamp=pipe.stamp, origins=pipe.ray_origins(),
                          baselines=pipe.ray_baselines())  # fmt: skip
        seconds["planner"] += time.perf_counter() - t0
        steps.candidates.append(cands)
        t0 = time.perf_counter()
        query = ReachQuery.of(cands, stamp=time.time_ns())
        reports = [
            reach_report(v, query, maps[v.name], stamp=time.time_ns(), seq=cands.seq, memory=memory[v.name])
            for v in vehicles
        ]
        for v, r in zip(vehicles, reports, strict=True):
            answered[v.name].note(query.candidates_seq, query.candidates_stamp, r)
        seconds["reach"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        result = solve(cands, reports, cfg.assignment, seq=len(steps.plans), stamp=time.time_ns())
        seconds["assignment"] += time.perf_counter() - t0
        steps.plans.append(result)
        if result.status != AssignmentStatus.OPTIMAL:
            continue
        for v in vehicles:
            if v.name in steps.executed or not any(a.vehicle == v.name for a in result.arms):
                continue
            try:  # checked as of the plan's stamp: its age on arrival is the bus's timing, not the plan's
                mine = check_plan(v, result, answered[v.name], result.stamp)
            except PlanRefused as exc:
                steps.refused[v.name] = str(exc)
                continue
            steps.executed[v.name] = (result, mine)
            steps.refused.pop(v.name, None)
    return steps


def executed_arms(steps: Steps) -> list[ArmAssignment]:
    return [a for _, (_, mine) in sorted(steps.executed.items()) for a in mine]


def _angle_deg(u: np.ndarray, v: np.ndarray) -> float:
    c = abs(float(u @ v)) / float(np.linalg.norm(u) * np.linalg.norm(v))
    return float(np.degrees(np.arccos(min(1.0, c))))


def _axis_error(model: Any, truth: Truth) -> tuple[float, float]:
    """(distance of the fitted axis point from the true axis [m], angle between the axes [deg])."""
    assert truth.pipe is not None
    p = model.axis_point.to_numpy() - truth.pipe.centre
    offset = float(np.linalg.norm(p - (p @ truth.pipe.axis) * truth.pipe.axis))
    return offset, _angle_deg(model.axis_direction.to_numpy(), truth.pipe.axis)


def accuracy(truth: Truth, steps: Steps, judged: Any) -> dict[str, float]:
    """The fitted pipe (the last candidates planned on) and the grasps against the truth."""
    out: dict[str, float] = {}
    if truth.pipe is None:
        return out
    fits = [c for c in steps.candidates if c.pipe.shape.value == "cylinder"]
    if fits:
        m = fits[-1].pipe
        offset, angle = _axis_error(m, truth)
        out["radius_error_mm"] = (m.radius - truth.pipe.radius) * 1e3
        out["radius_doubt_mm"] = m.radius_doubt * 1e3
        out["axis_angle_deg"] = angle
        out["axis_offset_mm"] = offset * 1e3
        out["visible_length_m"] = m.length
    if judged is not None and judged.arms:
        out["grasp_axis_offset_mm_max"] = max(a.axis_offset for a in judged.arms) * 1e3
        out["grasp_approach_deg_max"] = max(a.approach_deg for a in judged.arms)
    return out


def _off_truth(model: Any, truth: Truth) -> str:
    """Why a fitted pipe is another object than the true pipe ("" when it is the pipe)."""
    if truth.pipe is None:
        return ""
    off, ang = _axis_error(model, truth)
    if off > 0.1 or ang > 10.0:
        return f"the fitted object is {off * 1e3:.0f} mm and {ang:.1f} deg off the true pipe's axis"
    return ""


def _why_no_plan(steps: Steps, truth: Truth) -> tuple[str, str, str]:
    """(cause, kind, reason) when no plan was carried out."""
    true_length = truth.pipe.length if truth.pipe is not None else None
    if not steps.pipes or not any(p.found for p in steps.pipes):
        why = steps.pipes[-1].reason if steps.pipes else "no clouds"
        return "perception", "no_pipe_found", f"perception found no pipe: {why}"
    if not steps.candidates or not any(c.candidates for c in steps.candidates):
        note = steps.candidates[-1].note if steps.candidates else "no plan request"
        other = _off_truth(steps.candidates[-1].pipe, truth) if steps.candidates else ""
        if other:
            return "perception", "wrong_object", f"perception took another object: {other}; no grasp candidates: {note}"
        return "fit", "no_candidates", f"no grasp candidates: {note}"
    if not steps.plans:
        return "assignment", "no_plan", "candidates but no plan"
    last = steps.plans[-1]
    if last.status == AssignmentStatus.OPTIMAL:
        refused = "; ".join(f"{v}: {w}" for v, w in steps.refused.items())
        return "execution", "plan_refused", f"the vehicles refused the plan: {refused}"
    text = f"plan {last.status.value}: {'; '.join(last.reasons)}"
    cands = next((c for c in reversed(steps.candidates) if c.seq == last.candidates_seq), steps.candidates[-1])
    pipe = next((p for p in reversed(steps.pipes) if p.found and p.stamp == cands.pipe_stamp), None)
    if pipe is not None and cands.pipe.shape.value == "cylinder":
        t = (pipe.points.xyz().astype(float) - cands.pipe.axis_point.to_numpy()) @ cands.pipe.axis_direction.to_numpy()
        seen = float(t.max() - t.min()) if t.size else 0.0
        if cands.pipe.length < 0.9 * seen:
            return (
                "fit",
                "fit_kept_a_piece",
                (
                    f"the fit kept {cands.pipe.length:.2f} m of the {seen:.2f} m of pipe perception found "
                    f"(planner extent_gap splits what perception merged); {text}"
                ),
            )
        if true_length is not None and seen < 0.6 * true_length and "reaches no candidate" in text:
            return (
                "perception",
                "saw_part_of_the_pipe",
                f"perception found {seen:.2f} m of the {true_length:.2f} m pipe, out of one arm's reach; {text}",
            )
    cause = "reach" if "reach" in text.lower() else "assignment"
    return cause, f"no_plan_{cause}", text


def _fit_cause(acc: dict[str, float]) -> bool:
    return (
        acc.get("axis_offset_mm", 0.0) > 10.0
        or abs(acc.get("radius_error_mm", 0.0)) > 5.0
        or (acc.get("axis_angle_deg", 0.0) > 3.0)
    )


def decide(truth: Truth, verdict: TruthVerdict, steps: Steps, cfg: Configs) -> tuple[str, str, list[str], str, Any]:
    """(outcome, reason, kinds, cause, judge verdict) of a mission from what the product did."""
    arms = executed_arms(steps)
    attempted = bool(arms)
    if not verdict.feasible:
        if attempted:
            return "failed", f"a grasp was attempted although the truth is infeasible: {verdict.reason}", \
                ["attempted_on_infeasible"], "assignment", None  # fmt: skip
        product = _why_no_plan(steps, truth)[2]
        return "infeasible", f"{verdict.reason} (product: {product})", [], "", None
    expected = {v.name for v in truth.believed}
    if not attempted:
        cause, kind, why = _why_no_plan(steps, truth)
        return "failed", why, [kind], cause, None
    plan = steps.executed[sorted(steps.executed)[0]][0]
    combined = plan.model_copy(update={"arms": tuple(arms)})
    j = judge(combined, truth, cfg.planner.jaw_max_opening, cfg.planner.jaw_clearance, cfg.planner.finger_width,
              cfg.assignment.min_grasp_separation)  # fmt: skip
    missing = expected - set(steps.executed)
    reasons = list(j.reasons) + [f"vehicle {v} carried out no plan ({steps.refused.get(v, 'none for it')})"
                                 for v in sorted(missing)]  # fmt: skip
    kinds = list(j.kinds) + (["partial_execution"] if missing else [])
    if not reasons:
        return "grasped", "", [], "", j
    acc = accuracy(truth, steps, j)
    if any(k in ("hits_bar", "hits_post") for k in kinds):
        cause = "assignment"  # the plan knows no obstacle but the pipe
    elif _fit_cause(acc):
        cause = "fit"
    else:
        cause = "execution"
    return "failed", "; ".join(reasons), kinds, cause, j


def arm_records(truth: Truth, arms: list[ArmAssignment]) -> list[dict[str, Any]]:
    """campaign.json's ``arms``: per arm the true pose of the vehicle and the mount, joints and the plan's poses."""
    from schemas.geometry import Pose

    out = []
    for a in arms:
        v = next(x for x in truth.true if x.name == a.vehicle)
        arm = next(x for x in v.arms if x.name == a.arm)
        out.append({
            "vehicle": a.vehicle,
            "arm": a.arm,
            "T_world_vehicle": Pose.of_matrix(v.T_world_vehicle).model_dump(mode="json"),
            "T_vehicle_armbase": Pose.of_matrix(arm.mount.matrix()).model_dump(mode="json"),
            "grasp_joints": list(a.grasp_joints),
            "pregrasp_joints": list(a.pregrasp_joints),
            "T_world_grasp": a.T_world_grasp.model_dump(mode="json"),
            "T_world_pregrasp": a.T_world_pregrasp.model_dump(mode="json"),
        })  # fmt: skip
    return out


def run_mission(index: int, seed: int, mission: MissionBase, params: dict[str, Any], cfg: Configs | None = None,
                keep_clouds: bool = False) -> MissionRun:  # fmt: skip
    """Run one mission in-process and judge it."""
    cfg = cfg or Configs()
    t_all = time.perf_counter()
    seconds: dict[str, float] = {}
    truth = truth_of(mission)
    t0 = time.perf_counter()
    clouds = render_clouds(mission, truth, time.time_ns())
    seconds["render"] = time.perf_counter() - t0
    steps = run_product(mission, truth, clouds, cfg, seconds)
    t0 = time.perf_counter()
    verdict = truth_feasible(truth, cfg.planner, cfg.assignment)
    seconds["truth"] = time.perf_counter() - t0
    return finish(index, seed, mission, params, truth, verdict, steps, cfg, seconds, t_all,
                  clouds if keep_clouds else [])  # fmt: skip


def finish(index: int, seed: int, mission: MissionBase, params: dict[str, Any], truth: Truth, verdict: TruthVerdict,
           steps: Steps, cfg: Configs, seconds: dict[str, float], t_all: float,
           clouds: list[CameraCloud]) -> MissionRun:  # fmt: skip
    t0 = time.perf_counter()
    outcome, reason, kinds, cause, judged = decide(truth, verdict, steps, cfg)
    seconds["judge"] = time.perf_counter() - t0
    seconds["total"] = time.perf_counter() - t_all
    return MissionRun(
        index=index, seed=seed, mission=mission, params=params, truth=truth, verdict=verdict, steps=steps,
        outcome=outcome, reason=reason, kinds=kinds, cause=cause, seconds=seconds,
        accuracy=accuracy(truth, steps, judged), arms=arm_records(truth, executed_arms(steps)), judged=judged,
        clouds=clouds,
    )  # fmt: skip
