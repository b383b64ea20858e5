"""Exhaustive search over assignments: the test oracle of the MILP, and the campaign's judge of whether the
simulator's truth admits a plan at all (``services/app/campaign/truth.py``).

Enumerates every choice of one candidate per arm (depth first, pruning a branch at the first broken
constraint) and keeps the best objective. It shares with the solver only the tables of ``problem.py`` that
come straight from the messages (reachability, IK residual, axial positions, the capsules) and the objective
definition ``Problem.terms``; clearance is recomputed here from the capsules with ``clearance.min_distance``.
Cost grows as N^k: for small instances only.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np

from services.assignment import AssignmentError
from services.assignment.clearance import CapsuleArray, min_distance
from services.assignment.problem import TOL, Problem


@dataclass(frozen=True)
class OracleResult:
    feasible: bool
    objective: float
    choice: dict[int, int]  # arm index -> candidate index
    plans_checked: int


class _Found(AssignmentError):
    """Raised to stop the search at the first feasible assignment (``exhaustive(first=True)``)."""


def exhaustive(p: Problem, first: bool = False) -> OracleResult:
    """The best assignment by enumeration; with ``first``, the first feasible one found (feasibility only)."""
    cfg = p.config
    d = cfg.planned_separation
    c_min = cfg.min_clearance - TOL
    nv = len(p.vehicles)
    if p.k == 0 or any(p.hull_hull[v, w] < c_min for v in range(nv) for w in range(v + 1, nv)):
        return OracleResult(False, float("-inf"), {}, 0)
    options = [np.nonzero(p.reachable[i] & p.residual_ok[i])[0].tolist() for i in range(p.k)]
    caps: dict[tuple[int, int], CapsuleArray] = {}

    def links(i: int, c: int) -> CapsuleArray:
        if (i, c) not in caps:
            caps[(i, c)] = p.links[i].at(c)
        return caps[(i, c)]

    def hull_ok(i: int, c: int) -> bool:
        own = p.arms[i].vehicle_index
        return all(min_distance(links(i, c), p.hulls[w]) >= c_min for w in range(nv) if w != own)

    best = OracleResult(False, float("-inf"), {}, 0)
    count = 0
    chosen: list[int] = []

    def dfs(i: int) -> None:
        nonlocal best, count
        if i == p.k:
            count += 1
            choice = dict(enumerate(chosen))
            if cfg.require_com_between_supports and p.k > 1:
                off = p.offset[chosen]
                if off.min() > 1e-9 or off.max() < -1e-9:
                    return
            total = p.terms(choice).total
            if total > best.objective:
                best = OracleResult(True, total, choice, 0)
            if first:
                raise _Found
            return
        for c in options[i]:
            if c in chosen or any(abs(p.axial[c] - p.axial[b]) < d - TOL for b in chosen):
                continue
            if not hull_ok(i, c):
                continue
            vi = p.arms[i].vehicle_index
            if any(
                p.arms[j].vehicle_index != vi and min_distance(links(i, c), links(j, b)) < c_min
                for j, b in enumerate(chosen)
            ):
                continue
            chosen.append(c)
            dfs(i + 1)
            chosen.pop()

    with contextlib.suppress(_Found):
        dfs(0)
    return OracleResult(best.feasible, best.objective, best.choice, count)
