"""The simulator's ground truth of a mission: the true pipe, bars and vehicles, and whether the truth admits a plan.

The true vehicles are the believed ones (where the mission stations them; the vehicles know it) with each arm's
mount moved by the mission's ``mount_errors``, which the vehicles do not know. Feasibility of the truth is
decided by the exhaustive oracle (``services/assignment/oracle.py``) on the candidates the planner's
generator makes on the *true* cylinder (its whole surface sampled), the true vehicles' reach answers, and the
assignment's own tables; the solver's reasons on the same problem explain an infeasible truth in numbers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from agents.missions import MissionBase
from agents.process import placed
from agents.reach import ReachMemory, reach_maps_for, reach_report
from agents.vehicle import PoseRPY, VehicleConfig, default_vehicles
from schemas.candidates import PackedCandidates
from schemas.geometry import Vector3
from schemas.messages import AssignmentStatus, GraspCandidates, PipeModel, ShapeKind
from services.assignment.config import AssignmentConfig
from services.assignment.oracle import exhaustive
from services.assignment.problem import build_problem
from services.assignment.solver import solve
from services.planner.candidates import candidate_set
from services.planner.config import PlannerConfig

ROPE_RADIUS = 0.006  # agents/scene.py's ropes [m]


@dataclass(frozen=True)
class TruePipe:
    centre: np.ndarray  # (3,) world [m]
    axis: np.ndarray  # (3,) unit
    radius: float
    length: float

    @property
    def ends(self) -> tuple[np.ndarray, np.ndarray]:
        h = 0.5 * self.length * self.axis
        return self.centre - h, self.centre + h

    def as_json(self) -> dict[str, object]:
        return {
            "axis_point": [float(x) for x in self.centre],
            "axis_direction": [float(x) for x in self.axis],
            "radius": self.radius,
            "length": self.length,
        }


@dataclass(frozen=True)
class Truth:
    pipe: TruePipe | None
    obstacles: tuple[tuple[str, np.ndarray, np.ndarray, float], ...]  # (name, a, b, radius): bars, ropes, posts
    believed: tuple[VehicleConfig, ...]  # what the vehicles know of themselves
    true: tuple[VehicleConfig, ...]  # with the true arm mounts


def believed_vehicles(mission: MissionBase) -> tuple[VehicleConfig, ...]:
    """The mission's vehicles where they hover, as the agents place themselves (agents.process.placed)."""
    sc = mission.tank_scenario()
    centre = None if sc.pipe is None else np.asarray(sc.pipe.center, dtype=float)
    by_name = {v.name: v for v in default_vehicles()}
    return tuple(placed(by_name[n], mission, centre) for n in mission.vehicles)


def true_vehicle(vehicle: VehicleConfig, mission: MissionBase) -> VehicleConfig:
    arms = []
    for arm in vehicle.arms:
        err = mission.mount_errors.get(f"{vehicle.name}/{arm.name}")
        if err is None:
            arms.append(arm)
            continue
        arms.append(arm.model_copy(update={"mount": PoseRPY.of_matrix(arm.mount.matrix() @ err.pose_rpy().matrix())}))
    return vehicle.model_copy(update={"arms": tuple(arms)})


def truth_of(mission: MissionBase) -> Truth:
    sc = mission.tank_scenario()
    pipe = None
    if sc.pipe is not None:
        u = np.asarray(sc.pipe.axis, dtype=float)
        pipe = TruePipe(np.asarray(sc.pipe.center, dtype=float), u / np.linalg.norm(u),
                        sc.pipe.outer_diameter / 2, sc.pipe.length)  # fmt: skip
    obstacles = []
    for i, bar in enumerate(sc.bars):
        a, b = np.asarray(bar.a, dtype=float), np.asarray(bar.b, dtype=float)
        obstacles.append((f"bar{i}" if bar.ropes else f"post{i}", a, b, bar.radius))
        if bar.ropes:
            for j, end in enumerate((a, b)):
                obstacles.append((f"bar{i}/rope{j}", end * [1.0, 1.0, 0.0], end, ROPE_RADIUS))
    believed = believed_vehicles(mission)
    return Truth(pipe, tuple(obstacles), believed, tuple(true_vehicle(v, mission) for v in believed))


def true_pipe_model(pipe: TruePipe) -> PipeModel:
    e0, e1 = pipe.ends
    c = Vector3.of(pipe.centre)
    return PipeModel(
        shape=ShapeKind.CYLINDER, method="fit", axis_point=c, axis_direction=Vector3.of(pipe.axis),
        radius=pipe.radius, length=pipe.length, ends=(Vector3.of(e0), Vector3.of(e1)), center_of_mass=c,
        visible_arc=2 * np.pi, residual=0.0, inlier_ratio=1.0, point_count=0, note="ground truth",
    )  # fmt: skip


def surface_points(pipe: TruePipe, n_axial: int = 400, n_around: int = 48) -> np.ndarray:
    """(n_axial * n_around, 3) points on the true cylinder's side."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(pipe.axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(pipe.axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(pipe.axis, e1)
    s = np.linspace(-pipe.length / 2, pipe.length / 2, n_axial)
    t = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    ring = pipe.radius * (np.outer(np.cos(t), e1) + np.outer(np.sin(t), e2))
    return (pipe.centre + s[:, None, None] * pipe.axis + ring[None]).reshape(-1, 3)


@dataclass(frozen=True)
class TruthVerdict:
    feasible: bool
    reason: str  # why not, with numbers ("" when feasible)
    candidates: int
    plans_checked: int
    seconds: float


def truth_feasible(truth: Truth, planner: PlannerConfig, assignment: AssignmentConfig) -> TruthVerdict:
    """Whether the true pipe and the true vehicles admit a plan (exhaustive oracle), and why not."""
    t0 = time.perf_counter()
    assignment = assignment.model_copy(update={"separation_margin": 0.0})  # the truth has no fit or IK error
    if truth.pipe is None:
        return TruthVerdict(False, "the tank holds no pipe", 0, 0, time.perf_counter() - t0)
    model = true_pipe_model(truth.pipe)
    cands, note = candidate_set(surface_points(truth.pipe), model, planner)
    gc = GraspCandidates(frame_id="world", pipe=model, candidates=PackedCandidates.of(cands), note=note)
    if not cands:
        return TruthVerdict(False, f"the true pipe has no grasp candidates: {note}", 0, 0, time.perf_counter() - t0)
    reports = [reach_report(v, gc, reach_maps_for(v), memory=ReachMemory()) for v in truth.true]
    problem = build_problem(gc, reports, assignment)
    oracle = exhaustive(problem, first=True)
    reason = ""
    if not oracle.feasible:
        plan = solve(gc, reports, assignment)
        why = "; ".join(plan.reasons) if plan.status != AssignmentStatus.OPTIMAL else "the solver disagrees"
        reason = f"no feasible pair on the true pipe ({len(cands)} candidates, oracle): {why}"
    return TruthVerdict(oracle.feasible, reason, len(cands), oracle.plans_checked, time.perf_counter() - t0)
