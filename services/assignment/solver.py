"""``solve``: the cooperative grasp assignment, from GraspCandidates and ReachReports to a GraspAssignment.

What is optimised (maximised), per chosen grasp c_i of arm i, with d_i = axial(c_i) - axial(CoM), L the
visible pipe length and p_1..p_k the ideal support positions of ``loads.ideal_support_fractions(k)``:

    w_quality * score(c_i) + w_manip * manip_i(c_i) / max_c manip_i(c) - w_bending * min_j |axial(c_i) - p_j| / L
    summed over the arms, minus  w_load * |sum_i d_i| / L.

|sum_i d_i| is the moment of equal shares about the CoM: zero exactly when the rigid-pipe shares are equal
(``loads.py``), and for k = 2 |F1 - F2| / W = |d_1 + d_2| / (x2 - x1). The bending term pulls each grasp to
the nearest position of the k-support layout with the least peak moment (0.207 L from each end for k = 2).
Both are linear in the binary choice, so the problem is a MILP (``milp.py``). Clearance rows are generated
lazily: solve, check the plan's link-to-link clearances from the capsules, add the rows for the offending
grasps, solve again; the final plan satisfies every row, so it is optimal for the full problem. Before the
MILP, ``presolve.py`` drops variables that provably belong to no optimal plan (bound against a feasible plan).
The reported ``load_share`` is the spring-model share of ``loads.load_shares``; for k > 2 a negative share
(a grip that would have to pull down) is reported as 0 and the others renormalised to sum to 1.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from schemas.messages import (
    ArmAssignment,
    AssignmentStatus,
    GraspAssignment,
    GraspCandidates,
    Margin,
    ReachReport,
)
from services.assignment import AssignmentError, InputError
from services.assignment.config import AssignmentConfig
from services.assignment.explain import precheck, why_infeasible
from services.assignment.loads import load_shares
from services.assignment.milp import SOLVER_NAME, MilpData, MilpResult, solve_milp
from services.assignment.presolve import reduce
from services.assignment.problem import TOL, Problem, build_problem


def solve(
    candidates: GraspCandidates,
    reports: Sequence[ReachReport],
    config: AssignmentConfig,
    *,
    seq: int = 0,
    stamp: int = 0,
) -> GraspAssignment:
    """The optimal assignment, or an infeasible/error status whose ``reasons`` say why, with numbers."""
    t0 = time.perf_counter()
    head = {
        "seq": seq,
        "stamp": stamp,
        "candidates_seq": candidates.seq,
        "candidates_stamp": candidates.stamp,
        "solver": SOLVER_NAME,
    }
    used, missing = select_reports(reports, config)
    head["vehicles"] = tuple(r.vehicle for r in used)
    head["missing"] = missing
    stale = [r for r in used if r.candidates_seq != candidates.seq]
    if stale:
        why = tuple(
            f"reach report of {r.vehicle} answers candidates seq {r.candidates_seq}, not {candidates.seq}"
            for r in stale
        )
        return _done(t0, head, AssignmentStatus.ERROR, why)
    try:
        problem = build_problem(candidates, used, config)
    except InputError as exc:
        return _done(t0, head, AssignmentStatus.ERROR, (str(exc),))
    reasons = [f"expected vehicle {v} sent no reach report" for v in missing]
    reasons += precheck(problem)
    if reasons:
        return _done(t0, head, AssignmentStatus.INFEASIBLE, tuple(reasons))
    try:
        result, seconds = solve_problem(problem)
    except AssignmentError as exc:
        return _done(t0, head, AssignmentStatus.ERROR, (str(exc),))
    if not result.feasible:
        found = why_infeasible(problem, milp_data(problem))
        return _done(t0, head, AssignmentStatus.INFEASIBLE, tuple(found), solve_seconds=seconds)
    return GraspAssignment(
        status=AssignmentStatus.OPTIMAL,
        arms=_arm_assignments(problem, result.choice),
        margins=margins(problem, result.choice),
        objective=problem.terms(result.choice),
        solve_seconds=seconds,
        total_seconds=time.perf_counter() - t0,
        **head,
    )


def select_reports(
    reports: Sequence[ReachReport], config: AssignmentConfig
) -> tuple[list[ReachReport], tuple[str, ...]]:
    """The reports taking part (the expected vehicles' when configured, in that order) and the missing names."""
    if not config.expected_vehicles:
        return list(reports), ()
    by_name = {r.vehicle: r for r in reports}
    used = [by_name[v] for v in config.expected_vehicles if v in by_name]
    missing = tuple(v for v in config.expected_vehicles if v not in by_name)
    return used, missing


def milp_data(problem: Problem, com_between: bool | None = None) -> MilpData:
    feas = problem.feasible
    var_arm, var_cand = np.nonzero(feas)
    utility = problem.utility()[var_arm, var_cand]
    cfg = problem.config
    return MilpData(
        var_arm=var_arm,
        var_cand=var_cand,
        utility=utility,
        offset=problem.offset[var_cand],
        axial=problem.axial,
        k=problem.k,
        length=problem.length,
        separation=cfg.planned_separation,
        load_weight=cfg.weights.load_sharing,
        com_between=cfg.require_com_between_supports if com_between is None else com_between,
    )


def solve_problem(problem: Problem) -> tuple[MilpResult, float]:
    """Presolve (optional), then the MILP with lazy clearance rows; returns the result and the MILP time [s]."""
    data = milp_data(problem)
    if problem.config.presolve:
        data = data.subset(reduce(problem, data))
    return solve_lazy(problem, data)


def solve_lazy(problem: Problem, data: MilpData) -> tuple[MilpResult, float]:
    """The MILP with lazily generated clearance rows; returns the result and the summed MILP time [s]."""
    cfg = problem.config
    var_of = {(int(a), int(c)): v for v, (a, c) in enumerate(zip(data.var_arm, data.var_cand, strict=True))}
    rows: dict[tuple[int, int, int], tuple[int, np.ndarray]] = {}

    def add_row(i: int, c: int, j: int) -> None:
        if (i, c, j) in rows:
            return
        bad = np.nonzero(problem.link_row(i, c, j) < cfg.min_clearance - TOL)[0]
        others = np.array([var_of[(j, int(b))] for b in bad if (j, int(b)) in var_of], dtype=int)
        rows[(i, c, j)] = (var_of[(i, c)], others)

    seconds = 0.0
    for _ in range(cfg.max_clearance_rounds):
        result = solve_milp(data, list(rows.values()), cfg.mip_rel_gap, cfg.highs_options)
        seconds += result.seconds
        if not result.feasible:
            return result, seconds
        violated = clearance_violations(problem, result.choice)
        if not violated:
            return result, seconds
        for i, c, j in violated:
            add_row(i, c, j)
    # Too many rounds: add every row at once (exact, but costs a full clearance table).
    for i, c in var_of:
        for j in range(problem.k):
            if problem.arms[j].vehicle_index != problem.arms[i].vehicle_index:
                add_row(i, c, j)
    result = solve_milp(data, list(rows.values()), cfg.mip_rel_gap, cfg.highs_options)
    seconds += result.seconds
    if result.feasible and clearance_violations(problem, result.choice):
        raise AssignmentError("internal: plan violates clearance after all rows were added")
    return result, seconds


def clearance_violations(problem: Problem, choice: dict[int, int]) -> list[tuple[int, int, int]]:
    """(i, c, j) rows to add: arm i at c and arm j at its grasp are closer than min_clearance."""
    out = []
    limit = problem.config.min_clearance - TOL
    for i, c in choice.items():
        for j, b in choice.items():
            different = i < j and problem.arms[i].vehicle_index != problem.arms[j].vehicle_index
            if different and problem.link_pairs(i, np.array([c]), j, np.array([b]))[0] < limit:
                out += [(i, c, j), (j, b, i)]
    return out


def margins(problem: Problem, choice: dict[int, int]) -> tuple[Margin, ...]:
    cfg = problem.config
    arms = sorted(choice)
    out = []
    for x, i in enumerate(arms):
        for j in arms[x + 1 :]:
            gap = abs(float(problem.axial[choice[i]] - problem.axial[choice[j]]))
            name = f"separation {problem.arms[i].label}-{problem.arms[j].label}"
            out.append(Margin(constraint=name, value=gap, limit=cfg.planned_separation))
    nv = len(problem.vehicles)
    for v in range(nv):
        for w in range(v + 1, nv):
            d = problem.vehicle_clearance(v, w, choice)
            name = f"clearance {problem.vehicles[v]}-{problem.vehicles[w]}"
            out.append(Margin(constraint=name, value=d if np.isfinite(d) else 1e9, limit=cfg.min_clearance))
    for i in arms:
        c = choice[i]
        arm = problem.arms[i]
        far = max(
            np.linalg.norm(problem.grasp_xyz[c] - arm.shoulder),
            np.linalg.norm(problem.pregrasp_xyz[c] - arm.shoulder),
        )
        out.append(Margin(constraint=f"reach {arm.label}", value=arm.reach - float(far), limit=0.0))
        resid = float(problem.position_error[i, c])
        out.append(Margin(constraint=f"ik residual {arm.label}", value=cfg.max_position_error - resid, limit=0.0))
    if cfg.require_com_between_supports and len(arms) > 1:
        s = problem.axial[[choice[i] for i in arms]]
        inside = min(problem.com_axial - float(s.min()), float(s.max()) - problem.com_axial)
        out.append(Margin(constraint="centre of mass between grasps", value=inside, limit=0.0))
    return tuple(out)


def _arm_assignments(problem: Problem, choice: dict[int, int]) -> tuple[ArmAssignment, ...]:
    arms = sorted(choice)
    cands = [choice[i] for i in arms]
    raw = load_shares(problem.offset[cands])
    shares = np.clip(raw, 0.0, None)
    shares = shares / shares.sum() if shares.sum() > 0 else np.full(len(arms), 1.0 / len(arms))
    out = []
    table = problem.candidates.arrays()
    for i, c, share in zip(arms, cands, shares, strict=True):
        cand = table.at(c)
        res = problem.answer(i, c)
        assert res is not None
        out.append(
            ArmAssignment(
                vehicle=problem.arms[i].vehicle,
                arm=problem.arms[i].arm,
                candidate_id=cand.id,
                T_world_grasp=cand.T_frame_grasp,
                T_world_pregrasp=cand.T_frame_pregrasp,
                grasp_joints=res.grasp_joints,
                pregrasp_joints=res.pregrasp_joints,
                axial=cand.axial,
                load_share=float(np.clip(share, 0.0, 1.0)),
                manipulability=res.manipulability,
                score=cand.total,
            )
        )
    return tuple(out)


def _done(
    t0: float,
    head: dict,
    status: AssignmentStatus,
    reasons: tuple[str, ...],
    solve_seconds: float = 0.0,
) -> GraspAssignment:
    return GraspAssignment(
        status=status,
        reasons=reasons,
        solve_seconds=solve_seconds,
        total_seconds=time.perf_counter() - t0,
        **head,
    )
