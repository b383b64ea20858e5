"""Why an assignment is infeasible, per constraint, with the numbers that decide it.

``precheck`` runs before the MILP on facts that need no optimisation (missing arms, no candidates, a pipe too
short for the separation, an arm that can take no candidate, hulls too close). ``why_infeasible`` runs after
the MILP found no plan: it relaxes constraints one family at a time to find the one that breaks it.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from schemas.messages import ShapeKind
from services.assignment.problem import TOL, Problem

if TYPE_CHECKING:
    from services.assignment.milp import MilpData


def precheck(p: Problem) -> list[str]:
    cfg = p.config
    d = cfg.planned_separation
    if p.k == 0:
        return ["no vehicle reported an arm: nothing to assign"]
    if p.k < cfg.min_arms:
        have = ", ".join(a.label for a in p.arms)
        return [f"only {p.k} arm ({have}) reported; a cooperative plan needs at least {cfg.min_arms} arms"]
    if p.n == 0:
        pipe = p.candidates.pipe
        why = f"no grasp candidates (pipe shape {pipe.shape.value!r}"
        why += f", {p.candidates.note})" if p.candidates.note else ")"
        return [why]
    out: list[str] = []
    need = (p.k - 1) * d
    if p.k > 1 and p.length < need - TOL:
        if p.k == 2:
            out.append(f"pipe visible length {p.length:.2f} m is shorter than {cfg.separation_text()}")
        else:
            out.append(
                f"pipe visible length {p.length:.2f} m is shorter than ({p.k} - 1) x ({cfg.separation_text()}) "
                f"= {need:.2f} m needed for {p.k} arms"
            )
    elif p.k > 1 and float(np.ptp(p.axial)) < need - TOL:
        out.append(
            f"candidates span only {float(np.ptp(p.axial)):.2f} m along the pipe; {p.k} arms need "
            f"{need:.2f} m at {cfg.separation_text()}"
        )
    if p.candidates.pipe.shape != ShapeKind.CYLINDER:
        out.append(f"pipe shape is {p.candidates.pipe.shape.value!r}, not a cylinder: {p.candidates.pipe.note}")
    nv = len(p.vehicles)
    for v in range(nv):
        for w in range(v + 1, nv):
            if p.hull_hull[v, w] < cfg.min_clearance - TOL:
                out.append(
                    f"clearance: hulls of {p.vehicles[v]} and {p.vehicles[w]} are {p.hull_hull[v, w]:.2f} m apart "
                    f"< {cfg.min_clearance:.2f} m"
                )
    for i in range(p.k):
        if not p.feasible[i].any():
            out.append(_no_candidate(p, i))
    return out


def _no_candidate(p: Problem, i: int) -> str:
    """Why arm i can take no candidate."""
    cfg = p.config
    arm = p.arms[i]
    who = f"vehicle {arm.vehicle} arm {arm.arm}"
    dist = np.linalg.norm(p.grasp_xyz - arm.shoulder[None, :], axis=1)
    if not p.reachable[i].any():
        j = int(dist.argmin())
        res = p.answer(i, j)
        note = f" ({res.reason})" if res is not None and res.reason else ""
        return (
            f"{who} reaches no candidate: nearest is {dist[j]:.2f} m from its shoulder, reach {arm.reach:.2f} m{note}"
        )
    reach = p.reachable[i]
    if not (reach & p.residual_ok[i]).any():
        best = float(p.position_error[i][reach].min())
        return (
            f"{who}: all {int(reach.sum())} reachable candidates have IK residual > {cfg.max_position_error:.3f} m "
            f"(best {best:.3f} m)"
        )
    ok = reach & p.residual_ok[i]
    clear = p.unary[i][:, ok].min(axis=0)  # (n_ok,) nearest other hull at each
    w = int(np.argmin(p.unary[i][:, ok][:, int(clear.argmax())]))
    return (
        f"clearance: at each of its {int(ok.sum())} reachable grasps the links of {arm.label} come closer than "
        f"{cfg.min_clearance:.2f} m to another vehicle's hull: best {float(clear.max()):.2f} m "
        f"< {cfg.min_clearance:.2f} m (to {p.vehicles[w]})"
    )


def why_infeasible(p: Problem, data: MilpData) -> list[str]:
    """Reasons after the full MILP was infeasible, found by relaxing one constraint family at a time."""
    from services.assignment.milp import solve_milp

    cfg = p.config
    d = cfg.planned_separation
    feas = p.feasible
    out = []
    for i in range(p.k):
        for j in range(i + 1, p.k):
            si, sj = p.axial[feas[i]], p.axial[feas[j]]
            best = max(float(sj.max() - si.min()), float(si.max() - sj.min()))
            if best < d - TOL:
                out.append(
                    f"no pair of reachable grasps of {p.arms[i].label} and {p.arms[j].label} is >= {d:.2f} m apart "
                    f"({cfg.separation_text()}): "
                    f"best {best:.2f} m"
                )
    if out:
        return out
    free = solve_milp(replace(data, com_between=False), [], cfg.mip_rel_gap, cfg.highs_options)
    if not free.feasible:
        return [
            f"no {p.k} reachable grasps are pairwise >= {d:.2f} m apart along the pipe "
            f"({cfg.separation_text()}) "
            f"(each pair of arms alone can be; arms {', '.join(a.label for a in p.arms)})"
        ]
    if data.com_between:
        with_com = solve_milp(data, [], cfg.mip_rel_gap, cfg.highs_options)
        if not with_com.feasible:
            s = p.axial[feas.any(axis=0)]
            return [
                f"centre of mass at {p.com_axial:.2f} m along the pipe cannot lie between the grasps: reachable "
                f"grasps lie in [{float(s.min()):.2f}, {float(s.max()):.2f}] m and at least one on each side of "
                f"it is not possible at separation {d:.2f} m"
            ]
    return _clearance_reasons(p)


def _clearance_reasons(p: Problem) -> list[str]:
    """Best clearance achievable per vehicle pair over separated feasible grasp pairs of their arms."""
    cfg = p.config
    d = cfg.planned_separation
    feas = p.feasible
    out = []
    nv = len(p.vehicles)
    for v in range(nv):
        for w in range(v + 1, nv):
            best = -np.inf
            for i in (a for a in range(p.k) if p.arms[a].vehicle_index == v):
                for j in (b for b in range(p.k) if p.arms[b].vehicle_index == w):
                    cols = np.nonzero(feas[j])[0]
                    for c in np.nonzero(feas[i])[0]:
                        sep_ok = np.abs(p.axial[cols] - p.axial[c]) >= d - TOL
                        sep_ok &= cols != c
                        if not sep_ok.any():
                            continue
                        cl = np.minimum(p.link_row(i, int(c), j)[cols], p.unary[j, v, cols])
                        cl = np.minimum(cl, p.unary[i, w, c])
                        best = max(best, float(cl[sep_ok].max()))
            best = min(best, float(p.hull_hull[v, w]))
            if best < cfg.min_clearance - TOL:
                out.append(
                    f"clearance: best achievable {best:.2f} m < {cfg.min_clearance:.2f} m between "
                    f"{p.vehicles[v]} and {p.vehicles[w]}"
                )
    if not out:
        out.append(
            f"clearance: every vehicle pair alone can keep {cfg.min_clearance:.2f} m with grasps "
            f">= {d:.2f} m apart, but no plan keeps all pairs apart at once"
        )
    return out
