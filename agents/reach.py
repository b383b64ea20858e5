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
    link_segments,
    segment_distances,
    transform_points,
)
from agents.ik import R_FLIP, IKOptions, IKResult, max_reach, pose_errors, solve_ik_batch
from agents.kinematics import Bravo7Kinematics, from_reported, to_reported
from agents.reachmap import ReachMap, ReachMapSpec, load_or_build
from agents.vehicle import ArmConfig, VehicleConfig, VehicleModelError
from schemas.arrays import PackedPoints
from schemas.geometry import Pose, Vector3
from schemas.messages import (
    GRASP,
    PREGRASP,
    ArmAssignment,
    ArmReach,
    CandidateReach,
    GraspCandidates,
    ReachQuery,
    ReachReport,
    TaskPhase,
    pack_links,
)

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
    map_seed = rmap.seed(T_base_tool[idx]) if rmap is not None else np.full((idx.size, 6), np.nan)
    seed0 = np.where(np.isnan(map_seed), home, map_seed)
    h = np.full((idx.size, 6), np.nan) if hint is None else hint[idx]
    seed0 = np.where(np.isnan(h), seed0, h)
    in_turn = np.stack([h, map_seed, np.broadcast_to(home, seed0.shape)], axis=1)
    first = solve_in_turn(kin, T_base_tool[idx], in_turn, opt, fallback=False)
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


def solve_in_turn(
    kin: Bravo7Kinematics, T: np.ndarray, seeds: np.ndarray, opt: IKOptions, fallback: bool = True
) -> list[IKResult]:
    """IK for (N, 4, 4) poses trying seeds (N, S, 6) one at a time, each only where the ones before failed
    (NaN seed rows are skipped); then, with ``fallback``, ``opt``'s canned and random seeds for what is left.
    The first success wins; a pose nothing solves keeps its closest attempt.

    A good first seed (last frame's answer, the grasp joints for its pre-grasp) converges in a few iterations,
    so the other seeds run only for the poses it missed.
    """
    n = T.shape[0]
    out: list[IKResult | None] = [None] * n
    quick = replace(opt, random_seeds=0, canned=False)

    def attempt(rows: list[int], seed: np.ndarray, o: IKOptions) -> None:
        for i, r in zip(rows, solve_ik_batch(kin, T[rows], seed[:, None], o), strict=True):
            old = out[i]
            if old is None or r.success or r.position_error < old.position_error:
                out[i] = r

    def unsolved() -> list[int]:
        return [i for i in range(n) if out[i] is None or not out[i].success]  # type: ignore[union-attr]

    for s in range(seeds.shape[1]):
        rows = [i for i in unsolved() if np.isfinite(seeds[i, s, 0])]
        if rows:
            attempt(rows, seeds[rows, s], quick)
    if any(r is None for r in out):
        raise ValueError("every pose needs at least one finite seed")
    rows = unsolved()
    if fallback and rows and (opt.random_seeds or opt.canned):
        first = np.array([seeds[i, np.flatnonzero(np.isfinite(seeds[i, :, 0]))[0]] for i in rows])
        attempt(rows, first, opt)
    return out  # type: ignore[return-value]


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
    q_pregrasp: np.ndarray | None
    T_world_base: np.ndarray  # (4, 4) where the arm base was (the capsules are in the world frame)
    segments: np.ndarray | None  # (2, L, 2, 3) link cores at grasp and pre-grasp, world, of a reachable answer


@dataclass
class ReachMemory:
    """Recent answers per arm and candidate id, to warm-start the next query.

    Between two camera frames the same candidate id moves by the fit's noise only (0.05-0.35 mm in the clean
    tank: the planner's stations sit on a fixed lattice along the axis). For a reachable answer the remembered
    joints are checked by forward kinematics against the poses asked now: when they solve grasp and pre-grasp
    within ``keep_fraction`` of IK's success tolerances (0.5 mm and 0.25 deg by default) they are kept, with
    the residual measured now; otherwise they seed IK (which stops at a fifth of the tolerance). An unreachable
    answer is reused when both poses moved less than ``same_m`` / ``same_rad``. Every returned joint solution
    solves the pose asked, within tolerance.
    """

    keep_fraction: float = 0.5
    same_m: float = 0.001
    same_rad: float = float(np.deg2rad(0.5))
    arms: dict[str, dict[int, _Remembered]] = field(default_factory=dict)
    reused: int = 0  # unreachable answers reused
    verified: int = 0  # reachable answers kept after the FK check
    seeded: int = 0  # reachable answers that seeded IK
    capacity: int = 4096  # answers kept per arm: those of the last few candidate sets, newest last

    def remember(self, arm_name: str, answers: dict[int, _Remembered]) -> None:
        """Keep ``answers`` as the newest, on top of earlier sets' answers for other ids (a half of the pipe
        seen alone, then the other half, then both: each set's ids come back warm), at most ``capacity``."""
        kept = self.arms.setdefault(arm_name, {})
        for cid in answers:
            kept.pop(cid, None)
        kept.update(answers)
        for cid in list(kept)[: max(0, len(kept) - self.capacity)]:
            del kept[cid]


def _moved_less(A: np.ndarray, B: np.ndarray, same_m: float, same_rad: float) -> np.ndarray:
    """(N, 4, 4) x (N, 4, 4) -> (N,) bool: within same_m and same_rad of each other."""
    dp, ang = pose_errors(A, B)
    return (dp <= same_m) & (ang <= same_rad)


def _fk_errors(kin: Bravo7Kinematics, q: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """FK of (N, 6) joints against (N, 4, 4) targets, either jaw orientation -> position, orientation errors."""
    F = kin.fk_batch(q)
    pe, oe = pose_errors(T, F)
    pe_f, oe_f = pose_errors(T @ R_FLIP, F)
    flip = pe_f + oe_f < pe + oe
    return np.where(flip, pe_f, pe), np.where(flip, oe_f, oe)


def _still_solves(
    kin: Bravo7Kinematics,
    q_g: np.ndarray,
    q_p: np.ndarray,
    T_g: np.ndarray,
    T_p: np.ndarray,
    opt: IKOptions,
    fraction: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Remembered joints (N, 6) x2 against the poses asked: (N,) bool within ``fraction`` of IK's success
    tolerances at both, and the grasp position errors (N,) [m]."""
    pe_g, oe_g = _fk_errors(kin, q_g, T_g)
    pe_p, oe_p = _fk_errors(kin, q_p, T_p)
    tp, to = fraction * opt.position_tolerance, fraction * opt.orientation_tolerance
    return (pe_g < tp) & (oe_g < to) & (pe_p < tp) & (oe_p < to), pe_g


@dataclass
class _Solved:
    """A reachable answer before its capsules: grasp and pre-grasp joints (URDF) and figures at the grasp."""

    q_grasp: np.ndarray
    q_pregrasp: np.ndarray
    manipulability: float
    position_error: float
    segments: np.ndarray | None = None  # (2, L, 2, 3) link cores at grasp and pre-grasp, world; kept when unmoved


def _recall(
    memory: ReachMemory | None,
    arm_name: str,
    ids: list[int],
    T_g: np.ndarray,
    T_p: np.ndarray,
    af: _ArmFrames,
    opt: IKOptions,
) -> tuple[dict[int, CandidateReach], dict[int, _Solved], np.ndarray]:
    """From the last answers: unreachable ones still true (by row), reachable ones whose joints still solve the
    poses (FK-checked), and IK hints (N, 6; NaN rows for none) for the rest."""
    n = len(ids)
    known: dict[int, CandidateReach] = {}
    solved: dict[int, _Solved] = {}
    hint = np.full((n, 6), np.nan)
    past = memory.arms.get(arm_name, {}) if memory is not None else {}
    have = [(i, m) for i, cid in enumerate(ids) if (m := past.get(cid)) is not None]
    if memory is None or not have:
        return known, solved, hint
    rows = np.array([i for i, _ in have])
    moved_less = _moved_less(np.array([m.T_grasp for _, m in have]), T_g[rows], memory.same_m, memory.same_rad)
    moved_less &= _moved_less(np.array([m.T_pregrasp for _, m in have]), T_p[rows], memory.same_m, memory.same_rad)
    for k, (i, m) in enumerate(have):
        if m.q_grasp is None and moved_less[k]:
            known[i] = m.result
    ok_rows = [(i, m) for i, m in have if m.q_grasp is not None and m.q_pregrasp is not None]
    if ok_rows:
        q_g = np.array([m.q_grasp for _, m in ok_rows])
        q_p = np.array([m.q_pregrasp for _, m in ok_rows])
        idx = np.array([i for i, _ in ok_rows])
        still, pe = _still_solves(af.kin, q_g, q_p, T_g[idx], T_p[idx], opt, memory.keep_fraction)
        for j, (i, m) in enumerate(ok_rows):
            if still[j]:
                unmoved = np.array_equal(m.T_world_base, af.T_world_base)
                segments = m.segments if unmoved else None
                solved[i] = _Solved(q_g[j], q_p[j], m.result.manipulability, float(pe[j]), segments)
            else:
                hint[i] = q_g[j]
    memory.reused += len(known)
    memory.verified += len(solved)
    memory.seeded += int(np.isfinite(hint[:, 0]).sum())
    return known, solved, hint


def arm_reach(
    vehicle: VehicleConfig,
    arm: ArmConfig,
    query: ReachQuery,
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
    ids = query.ids().tolist()
    centre, _ = kin.yaw_axis()
    centre = centre.copy()
    centre[2] = kin.shoulder()[2]
    reach = max_reach(kin) + float(np.linalg.norm(kin.shoulder()[:2] - centre[:2]))
    shoulder = Vector3.of(transform_points(af.T_world_base, centre))
    if not ids:
        return ArmReach.of(arm=arm.name, shoulder=shoulder, reach=reach, results=(), joints=len(arm.zero_offsets))
    n = len(ids)
    T_g = af.T_base_world @ query.matrices("grasp")
    T_p = af.T_base_world @ query.matrices("pregrasp")

    # ---- what the last answer tells: kept unreachable answers, FK-checked reachable ones, IK hints
    known, solved, hint = _recall(memory, arm.name, ids, T_g, T_p, af, opt)

    # ---- IK for the rest: grasp, then pre-grasp seeded from the grasp
    skip = np.zeros(n, dtype=bool)
    skip[list(known) + list(solved)] = True
    grasp, _ = solve_arm(kin, T_g, rmap, home, opt, hint=hint, skip=skip)
    pre_ok = np.ones(n, dtype=bool) if rmap is None else rmap.query(T_p)
    fresh = np.array([r is not None and r.success for r in grasp])
    want_pre = np.flatnonzero(fresh & pre_ok)
    pre: dict[int, IKResult] = {}
    if want_pre.size:
        qg = np.array([grasp[i].joints for i in want_pre])  # type: ignore[union-attr]
        map_seed = rmap.seed(T_p[want_pre]) if rmap is not None else np.full_like(qg, np.nan)
        seeds = np.stack([qg, map_seed], axis=1)  # the grasp joints first: the pre-grasp is a short way back
        pre = dict(zip(want_pre.tolist(), solve_in_turn(kin, T_p[want_pre], seeds, opt), strict=True))
    failed: dict[int, CandidateReach] = {}
    for i, cid in enumerate(ids):
        g = grasp[i]
        if i in known or i in solved:
            continue
        if g is None:
            failed[i] = CandidateReach(candidate_id=cid, reachable=False, reason=_pruned("grasp"))
        elif not g.success:
            failed[i] = _fail(cid, g, f"grasp: {g.reason}")
        elif not pre_ok[i]:
            failed[i] = _fail(cid, g, _pruned("pre-grasp"))
        elif not pre[i].success:
            failed[i] = _fail(cid, g, f"pre-grasp: {pre[i].reason}")
        else:
            solved[i] = _Solved(g.joints, pre[i].joints, g.manipulability, g.position_error)  # type: ignore[arg-type]

    # ---- the arm's body at every solution, in one batch: own-hull clearance and link capsules
    order = sorted(solved)
    if order:
        q_all = np.concatenate([[solved[i].q_grasp for i in order], [solved[i].q_pregrasp for i in order]])
        F = kin.frames_batch(q_all)
        hits = _self_collision(vehicle, arm, arm.mount.matrix(), F, self_margin)
        world = transform_points(af.T_world_base, link_segments(F))  # (2M, L, 2, 3)
        half = len(order)
        for k, i in enumerate(order):
            hit_g, hit_p = hits[k], hits[half + k]
            if hit_g or hit_p:
                where = "grasp" if hit_g else "pre-grasp"
                g_res = grasp[i]
                reason = f"{where}: self-collision, {hit_g or hit_p}"
                failed[i] = (
                    _fail(ids[i], g_res, reason)
                    if g_res is not None
                    else CandidateReach(candidate_id=ids[i], reachable=False, reason=reason)
                )
                del solved[i]
                continue
            if solved[i].segments is None:
                solved[i].segments = np.stack([world[k], world[half + k]])
    results = []
    for i, cid in enumerate(ids):
        if i in known:
            results.append(known[i])
        elif i in failed:
            results.append(failed[i])
        else:
            s_i = solved[i]
            results.append(
                CandidateReach(
                    candidate_id=cid,
                    reachable=True,
                    grasp_joints=tuple(to_reported(s_i.q_grasp, arm.zero_offsets).tolist()),  # type: ignore[arg-type]
                    pregrasp_joints=tuple(to_reported(s_i.q_pregrasp, arm.zero_offsets).tolist()),  # type: ignore[arg-type]
                    manipulability=s_i.manipulability,
                    position_error=s_i.position_error,
                )
            )
    if memory is not None:
        answers = {
            cid: _Remembered(
                T_g[i],
                T_p[i],
                r,
                np.asarray(solved[i].q_grasp) if r.reachable else None,
                np.asarray(solved[i].q_pregrasp) if r.reachable else None,
                af.T_world_base,
                solved[i].segments if r.reachable else None,
            )
            for i, (cid, r) in enumerate(zip(ids, results, strict=True))
        }
        memory.remember(arm.name, answers)
    reachable = [i for i, r in enumerate(results) if r.reachable]
    return ArmReach.of(
        arm=arm.name,
        shoulder=shoulder,
        reach=reach,
        results=results,
        joints=len(arm.zero_offsets),
        link_names=tuple(f"{vehicle.name}/{arm.name}/{name}" for name, _, _ in LINKS),
        links=_links_of([ids[i] for i in reachable], [solved[i].segments for i in reachable], arm.link_radius),
    )


def _links_of(ids: list[int], segments: list[np.ndarray | None], radius: float) -> PackedPoints:
    """ArmReach.links from each reachable answer's (2, L, 2, 3) link cores."""
    if not ids:
        z = np.zeros(0)
        return pack_links(z, z, z, np.zeros((0, 3)), np.zeros((0, 3)), z)
    seg = np.stack([s for s in segments if s is not None])  # (M, 2, L, 2, 3)
    m, _, n_links = seg.shape[:3]
    cid = np.repeat(np.asarray(ids), 2 * n_links)
    phase = np.tile(np.repeat([GRASP, PREGRASP], n_links), m)
    link = np.tile(np.arange(n_links), 2 * m)
    flat = seg.reshape(-1, 2, 3)
    return pack_links(cid, phase, link, flat[:, 0], flat[:, 1], np.full(flat.shape[0], radius))


def _pruned(what: str) -> str:
    return f"{what} outside the arm's reach map (no sampled pose within 1 cell / 1 direction bin)"


def _fail(cid: int, g: IKResult, reason: str) -> CandidateReach:
    return CandidateReach(candidate_id=cid, reachable=False, position_error=g.position_error, reason=reason)


def reach_report(
    vehicle: VehicleConfig,
    candidates: ReachQuery | GraspCandidates,
    reach_maps: dict[str, ReachMap] | None = None,
    *,
    T_world_vehicle: np.ndarray | None = None,
    stamp: int = 0,
    seq: int = 0,
    opt: IKOptions = REACH_IK,
    self_margin: float = 0.0,
    memory: ReachMemory | None = None,
) -> ReachReport:
    """Answer a reach query (or a candidate set, asked as one). ``T_world_vehicle`` defaults to the configured
    station; maps are built if missing."""
    t0 = time.perf_counter()
    query = candidates if isinstance(candidates, ReachQuery) else ReachQuery.of(candidates)
    if query.frame_id != "world":
        raise UnsupportedFrameError(
            f"vehicle {vehicle.name!r} places candidates in 'world' only, got frame_id {query.frame_id!r}"
        )
    T_wv = vehicle.T_world_vehicle if T_world_vehicle is None else np.asarray(T_world_vehicle, dtype=float)
    if reach_maps is None:
        reach_maps = reach_maps_for(vehicle)
    arms = tuple(
        arm_reach(vehicle, arm, query, T_wv, reach_maps.get(arm.name), opt, self_margin, memory) for arm in vehicle.arms
    )
    return ReachReport(
        stamp=stamp,
        seq=seq,
        vehicle=vehicle.name,
        candidates_seq=query.candidates_seq,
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


def joint_path(kin: Bravo7Kinematics, q0: np.ndarray, q1: np.ndarray, steps: int) -> np.ndarray:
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
        for qi in joint_path(kin, q, target, steps):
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
