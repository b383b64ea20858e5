"""A vehicle's answer to "which of these grasp candidates can your arms reach?" (the ``<vehicle>/reach`` reply).

For each arm and candidate: prune with the reach map (grasp and pre-grasp), solve IK for the grasp (seeded from
the map, then from the solutions of the nearest solved candidates, then canned and random seeds), solve the
pre-grasp seeded from the grasp solution, reject solutions whose links (other than the two mounted ones) come
closer than ``self_margin`` to the vehicle's own hulls, and return joints, manipulability and the link capsules
in the world frame.

``ArmReach.shoulder`` is the centre of the circle the shoulder joint moves on about the base-yaw axis (the
shoulder itself sits 0.046 m off that axis and turns with the yaw), and ``ArmReach.reach`` is the largest
distance from that centre to the tool point (largest shoulder-to-tool distance 0.791 m plus the 0.046 m
offset), so a sphere test with them never rejects a reachable pose.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from agents.body import (
    LINKS,
    MOUNTED_LINKS,
    hull_capsules,
    hull_segments,
    link_capsules,
    link_segments,
    segment_distances,
    transform_points,
)
from agents.ik import IKOptions, IKResult, max_reach, solve_ik_batch
from agents.kinematics import Bravo7Kinematics, from_reported, to_reported
from agents.reachmap import ReachMap, ReachMapSpec, load_or_build
from agents.vehicle import ArmConfig, VehicleConfig, VehicleModelError
from schemas.geometry import Pose, Vector3
from schemas.messages import ArmAssignment, ArmReach, CandidateReach, GraspCandidates, ReachReport, TaskPhase

REACH_IK = IKOptions(random_seeds=4, max_iterations=50)


class ReachError(VehicleModelError):
    """A reach request that cannot be answered."""


class UnsupportedFrameError(ReachError):
    """The candidates are in a frame the vehicle cannot place."""


def reach_maps_for(
    vehicle: VehicleConfig, spec: ReachMapSpec | None = None, cache_dir: Path | None = None
) -> dict[str, ReachMap]:
    """Load (or build and cache) the reach map of each arm, by arm name."""
    spec = spec or ReachMapSpec()
    return {arm.name: load_or_build(arm.kinematics(), spec, cache_dir) for arm in vehicle.arms}


@dataclass(frozen=True)
class _ArmFrames:
    kin: Bravo7Kinematics
    T_world_base: np.ndarray  # (4, 4)
    T_base_world: np.ndarray  # (4, 4)


def _arm_frames(arm: ArmConfig, T_world_vehicle: np.ndarray) -> _ArmFrames:
    T_world_base = T_world_vehicle @ arm.mount.matrix()
    return _ArmFrames(arm.kinematics(), T_world_base, np.linalg.inv(T_world_base))


def _poses(poses: list[Pose]) -> np.ndarray:
    return np.array([p.to_matrix() for p in poses]).reshape(-1, 4, 4)


def _neighbour_seeds(p: np.ndarray, p_all: np.ndarray, solved: np.ndarray, q: np.ndarray, k: int = 3) -> np.ndarray:
    """For each point p (N, 3), the joints (N, k, 6) of the k solved rows of p_all (M, 3) nearest to it."""
    src = np.flatnonzero(solved)
    if src.size == 0:
        return np.empty((p.shape[0], 0, 6))
    d = np.linalg.norm(p[:, None] - p_all[None, src], axis=2)
    order = np.argsort(d, axis=1)[:, : min(k, src.size)]
    return q[src[order]]


def solve_arm(
    kin: Bravo7Kinematics,
    T_base_tool: np.ndarray,
    rmap: ReachMap | None,
    home: np.ndarray,
    opt: IKOptions = REACH_IK,
    hint: np.ndarray | None = None,
    skip: np.ndarray | None = None,
) -> tuple[list[IKResult | None], np.ndarray]:
    """IK for (N, 4, 4) grasp poses: map prune, map seed, neighbour seeds, fallback. None where pruned.

    ``hint`` (N, 6), NaN rows for none: a first seed per pose, e.g. last answer's joints for the same candidate.
    ``skip`` (N,) bool: poses not to solve (their answer is known); they come back None.
    """
    n = T_base_tool.shape[0]
    keep = np.ones(n, dtype=bool) if rmap is None else rmap.query(T_base_tool)
    if skip is not None:
        keep &= ~skip
    out: list[IKResult | None] = [None] * n
    idx = np.flatnonzero(keep)
    if idx.size == 0:
        return out, keep
    seed0 = rmap.seed(T_base_tool[idx]) if rmap is not None else np.full((idx.size, 6), np.nan)
    seed0 = np.where(np.isnan(seed0), home, seed0)
    if hint is not None:
        h = hint[idx]
        seed0 = np.where(np.isnan(h), seed0, h)
    first = solve_ik_batch(kin, T_base_tool[idx], np.stack([seed0, np.broadcast_to(home, seed0.shape)], 1),
                           replace(opt, random_seeds=0, canned=False))  # fmt: skip
    ok = np.array([r.success for r in first])
    q = np.array([r.best_joints for r in first])
    todo = np.flatnonzero(~ok)
    if todo.size:
        nb = _neighbour_seeds(T_base_tool[idx[todo], :3, 3], T_base_tool[idx, :3, 3], ok, q)
        seeds = np.concatenate([seed0[todo, None], nb], axis=1)
        for t, r in zip(todo, solve_ik_batch(kin, T_base_tool[idx[todo]], seeds, opt), strict=True):
            first[t] = r
    for i, r in zip(idx, first, strict=True):
        out[i] = r
    return out, keep


def _self_collision(
    vehicle: VehicleConfig, arm: ArmConfig, T_vehicle_base: np.ndarray, frames: np.ndarray, margin: float
) -> list[str]:
    """Frames (N, 8, 4, 4) -> per configuration '' or the worst link-hull penetration, with numbers."""
    hull, r_hull = hull_segments(vehicle.hull)
    seg = transform_points(T_vehicle_base, link_segments(frames))  # (N, L, 2, 3) body frame
    check = [k for k, (name, _, _) in enumerate(LINKS) if name not in MOUNTED_LINKS]
    s = seg[:, check]
    d = segment_distances(s[:, :, None, 0], s[:, :, None, 1], hull[None, None, :, 0], hull[None, None, :, 1])
    d = d - r_hull - arm.link_radius  # (N, L', K) surface distances
    out = []
    for row in d:
        i, j = np.unravel_index(np.argmin(row), row.shape)
        if row[i, j] < margin:
            out.append(
                f"link {LINKS[check[i]][0]} {row[i, j]:.3f} m from {vehicle.hull.names[j]} (needs >= {margin:.3f} m)"
            )
        else:
            out.append("")
    return out


@dataclass
class _Remembered:
    T_grasp: np.ndarray  # (4, 4) arm base frame
    T_pregrasp: np.ndarray  # (4, 4) arm base frame
    result: CandidateReach
    q_grasp: np.ndarray | None  # URDF joints of a reachable answer


@dataclass
class ReachMemory:
    """Last answers per arm and candidate id, to warm-start the next query.

    Between two camera frames the same candidate id moves by the fit's noise only. An unreachable answer is
    reused when both poses moved less than ``same_m`` / ``same_rad``; a reachable one seeds IK, which then
    converges in a few iterations. Every returned joint solution is still solved for the pose asked.
    """

    same_m: float = 0.001
    same_rad: float = float(np.deg2rad(0.5))
    arms: dict[str, dict[int, _Remembered]] = field(default_factory=dict)
    reused: int = 0
    seeded: int = 0


def _close(A: np.ndarray, B: np.ndarray, same_m: float, same_rad: float) -> bool:
    if float(np.linalg.norm(A[:3, 3] - B[:3, 3])) > same_m:
        return False
    c = (float(np.trace(A[:3, :3].T @ B[:3, :3])) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0))) <= same_rad


def arm_reach(
    vehicle: VehicleConfig,
    arm: ArmConfig,
    candidates: GraspCandidates,
    T_world_vehicle: np.ndarray,
    rmap: ReachMap | None,
    opt: IKOptions = REACH_IK,
    self_margin: float = 0.0,
    memory: ReachMemory | None = None,
) -> ArmReach:
    """One arm's answers for every candidate (warm-started from ``memory`` when given)."""
    af = _arm_frames(arm, T_world_vehicle)
    kin = af.kin
    home = kin.clip(np.array(arm.home))
    cands = candidates.candidates
    T_g = af.T_base_world @ _poses([c.T_frame_grasp for c in cands])
    T_p = af.T_base_world @ _poses([c.T_frame_pregrasp for c in cands])
    centre, _ = kin.yaw_axis()
    centre = centre.copy()
    centre[2] = kin.shoulder()[2]
    reach = max_reach(kin) + float(np.linalg.norm(kin.shoulder()[:2] - centre[:2]))
    shoulder = Vector3.of(transform_points(af.T_world_base, centre))
    if not cands:
        return ArmReach(arm=arm.name, shoulder=shoulder, reach=reach, results=())
    known: dict[int, CandidateReach] = {}
    hint = np.full((len(cands), 6), np.nan)
    past = memory.arms.get(arm.name, {}) if memory is not None else {}
    for i, c in enumerate(cands):
        m = past.get(c.id)
        if m is None:
            continue
        if m.q_grasp is not None:
            hint[i] = m.q_grasp
        elif (
            memory is not None
            and _close(m.T_grasp, T_g[i], memory.same_m, memory.same_rad)
            and _close(m.T_pregrasp, T_p[i], memory.same_m, memory.same_rad)
        ):
            known[i] = m.result
    skip = np.zeros(len(cands), dtype=bool)
    skip[list(known)] = True
    grasp, _ = solve_arm(kin, T_g, rmap, home, opt, hint=hint, skip=skip)
    pre_ok = np.ones(len(cands), dtype=bool) if rmap is None else rmap.query(T_p)
    solved = np.array([r is not None and r.success for r in grasp])
    want_pre = np.flatnonzero(solved & pre_ok)
    pre: dict[int, IKResult] = {}
    if want_pre.size:
        qg = np.array([grasp[i].joints for i in want_pre])  # type: ignore[union-attr]
        map_seed = rmap.seed(T_p[want_pre]) if rmap is not None else np.full_like(qg, np.nan)
        seeds = np.stack([qg, np.where(np.isnan(map_seed), qg, map_seed)], axis=1)
        pre = dict(zip(want_pre.tolist(), solve_ik_batch(kin, T_p[want_pre], seeds, opt), strict=True))
    T_vb = arm.mount.matrix()
    prefix = f"{vehicle.name}/{arm.name}/"
    results = []
    for i, c in enumerate(cands):
        if i in known:
            results.append(known[i])
            continue
        g = grasp[i]
        if g is None:
            results.append(CandidateReach(candidate_id=c.id, reachable=False, reason=_pruned("grasp")))
            continue
        if not g.success:
            results.append(_fail(c.id, g, f"grasp: {g.reason}"))
            continue
        if not pre_ok[i]:
            results.append(_fail(c.id, g, _pruned("pre-grasp")))
            continue
        p = pre[i]
        if not p.success:
            results.append(_fail(c.id, g, f"pre-grasp: {p.reason}"))
            continue
        F = kin.frames_batch(np.stack([g.joints, p.joints]))  # type: ignore[list-item]
        hits = _self_collision(vehicle, arm, T_vb, F, self_margin)
        if any(hits):
            where = "grasp" if hits[0] else "pre-grasp"
            results.append(_fail(c.id, g, f"{where}: self-collision, {hits[0] or hits[1]}"))
            continue
        results.append(
            CandidateReach(
                candidate_id=c.id,
                reachable=True,
                grasp_joints=tuple(to_reported(g.joints, arm.zero_offsets).tolist()),  # type: ignore[arg-type]
                pregrasp_joints=tuple(to_reported(p.joints, arm.zero_offsets).tolist()),  # type: ignore[arg-type]
                manipulability=g.manipulability,
                position_error=g.position_error,
                capsules=link_capsules(F[0], af.T_world_base, arm.link_radius, prefix),
                pregrasp_capsules=link_capsules(F[1], af.T_world_base, arm.link_radius, prefix),
            )
        )
    if memory is not None:
        memory.reused += len(known)
        memory.seeded += int(np.isfinite(hint[:, 0]).sum())
        memory.arms[arm.name] = {
            c.id: _Remembered(
                T_g[i],
                T_p[i],
                r,
                np.asarray(grasp[i].joints) if r.reachable and grasp[i] is not None else None,  # type: ignore[union-attr]
            )
            for i, (c, r) in enumerate(zip(cands, results, strict=True))
        }
    return ArmReach(arm=arm.name, shoulder=shoulder, reach=reach, results=tuple(results))


def _pruned(what: str) -> str:
    return f"{what} outside the arm's reach map (no sampled pose within 1 cell / 1 direction bin)"


def _fail(cid: int, g: IKResult, reason: str) -> CandidateReach:
    return CandidateReach(candidate_id=cid, reachable=False, position_error=g.position_error, reason=reason)


def reach_report(
    vehicle: VehicleConfig,
    candidates: GraspCandidates,
    reach_maps: dict[str, ReachMap] | None = None,
    *,
    T_world_vehicle: np.ndarray | None = None,
    stamp: int = 0,
    seq: int = 0,
    opt: IKOptions = REACH_IK,
    self_margin: float = 0.0,
    memory: ReachMemory | None = None,
) -> ReachReport:
    """Answer a reach query. ``T_world_vehicle`` defaults to the configured station; maps are built if missing."""
    t0 = time.perf_counter()
    if candidates.frame_id != "world":
        raise UnsupportedFrameError(
            f"vehicle {vehicle.name!r} places candidates in 'world' only, got frame_id {candidates.frame_id!r}"
        )
    T_wv = vehicle.T_world_vehicle if T_world_vehicle is None else np.asarray(T_world_vehicle, dtype=float)
    if reach_maps is None:
        reach_maps = reach_maps_for(vehicle)
    arms = tuple(
        arm_reach(vehicle, arm, candidates, T_wv, reach_maps.get(arm.name), opt, self_margin, memory)
        for arm in vehicle.arms
    )
    return ReachReport(
        stamp=stamp,
        seq=seq,
        vehicle=vehicle.name,
        candidates_seq=candidates.seq,
        T_world_vehicle=Pose.of_matrix(T_wv),
        hull=hull_capsules(vehicle.hull, T_wv, f"{vehicle.name}/"),
        arms=arms,
        seconds=time.perf_counter() - t0,
    )


# ------------------------------------------------------------------------------------- simulated execution


class UnknownArmError(ReachError):
    """An assignment names an arm the vehicle does not have."""


@dataclass(frozen=True)
class ExecutionStep:
    """One commanded arm configuration of a simulated grasp execution."""

    phase: TaskPhase  # approaching (to the pre-grasp), grasping (to the grasp), then grasped or failed
    joints: tuple[float, ...]  # reported convention [rad]
    done: bool = False
    success: bool | None = None  # set on the last step
    position_error: float = 0.0  # tool point vs assigned grasp on the last step [m]
    detail: str = ""


def _interpolate(kin: Bravo7Kinematics, q0: np.ndarray, q1: np.ndarray, steps: int) -> np.ndarray:
    """(steps, 6) joint vectors from q0 (excluded) to q1 (included); continuous joints take the short way."""
    d = q1 - q0
    d[kin.continuous] = (d[kin.continuous] + np.pi) % (2 * np.pi) - np.pi
    s = np.linspace(0.0, 1.0, steps + 1)[1:, None]
    return q0 + s * d


def execute_plan_steps(
    vehicle: VehicleConfig,
    assignment: ArmAssignment,
    start_joints: Sequence[float],
    *,
    T_world_vehicle: np.ndarray | None = None,
    steps: int = 20,
    tolerance: float = 0.01,
) -> Iterator[ExecutionStep]:
    """Interpolate from ``start_joints`` (reported) to the pre-grasp, then to the grasp solution; the last step
    says whether FK there puts the tool point within ``tolerance`` [m] of the assigned grasp."""
    arm = next((a for a in vehicle.arms if a.name == assignment.arm), None)
    if arm is None:
        raise UnknownArmError(
            f"vehicle {vehicle.name!r} has no arm {assignment.arm!r} (arms: {[a.name for a in vehicle.arms]})"
        )
    kin = arm.kinematics()
    T_wv = vehicle.T_world_vehicle if T_world_vehicle is None else np.asarray(T_world_vehicle, dtype=float)
    q = from_reported(np.asarray(start_joints, dtype=float), arm.zero_offsets, kin)
    q_pre = from_reported(np.asarray(assignment.pregrasp_joints, dtype=float), arm.zero_offsets, kin)
    q_grasp = from_reported(np.asarray(assignment.grasp_joints, dtype=float), arm.zero_offsets, kin)
    for phase, target in ((TaskPhase.APPROACHING, q_pre), (TaskPhase.GRASPING, q_grasp)):
        for qi in _interpolate(kin, q, target, steps):
            yield ExecutionStep(phase=phase, joints=tuple(to_reported(qi, arm.zero_offsets).tolist()))
        q = target
    T_world_tool = T_wv @ arm.mount.matrix() @ kin.fk(q)
    err = float(np.linalg.norm(T_world_tool[:3, 3] - assignment.T_world_grasp.position.to_numpy()))
    ok = err <= tolerance and bool(kin.within_limits(q)[0])
    yield ExecutionStep(
        phase=TaskPhase.GRASPED if ok else TaskPhase.FAILED,
        joints=tuple(to_reported(q, arm.zero_offsets).tolist()),
        done=True,
        success=ok,
        position_error=err,
        detail=f"tool point {err * 1e3:.1f} mm from the assigned grasp (tolerance {tolerance * 1e3:.0f} mm)",
    )
