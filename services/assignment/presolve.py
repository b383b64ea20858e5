"""An optimality-preserving reduction of the MILP: drop (arm, candidate) variables that cannot be in any optimum.

For every variable v we compute an upper bound UB(v) on the objective of any plan that uses it, from a
relaxation (clearance dropped; for k > 2 also the load term and the constraints among the other arms), and
a lower bound LB from one feasible plan. A variable with UB(v) < LB is in no optimal plan, so removing it keeps
every optimum (ties at LB are kept). The reduced problem is then solved by the MILP as usual.

* k = 2: UB(v) is the best partner of v over all separated, distinct, CoM-bracketing grasps of the other arm,
  load term included (one vectorised n0 x n1 table). LB is the first pair of that table, in decreasing value,
  whose link capsules keep ``min_clearance`` (checked exactly, in batches).
* k > 2: UB(i, a) = u_i(a) + sum over the other arms j of their best grasp separated from a. LB is the best
  plan among the top m variables of each arm by UB (all m^k combinations checked exactly, vectorised).
"""

from __future__ import annotations

import numpy as np

from services.assignment.milp import MilpData
from services.assignment.problem import TOL, Problem


def upper_bounds(p: Problem, data: MilpData) -> tuple[np.ndarray, np.ndarray | None]:
    """(n,) UB per variable, and for k = 2 the (n0, n1) pair-value table (-inf where a pair is not allowed)."""
    d = p.config.planned_separation
    s = p.axial
    n = data.var_arm.shape[0]
    ub = np.full(n, -np.inf)
    if p.k == 2:
        v0 = np.nonzero(data.var_arm == 0)[0]
        v1 = np.nonzero(data.var_arm == 1)[0]
        a, b = data.var_cand[v0], data.var_cand[v1]
        allowed = np.abs(s[a][:, None] - s[b][None, :]) >= d - TOL
        allowed &= a[:, None] != b[None, :]
        off_a, off_b = data.offset[v0][:, None], data.offset[v1][None, :]
        if data.com_between:
            allowed &= (np.minimum(off_a, off_b) <= 1e-9) & (np.maximum(off_a, off_b) >= -1e-9)
        value = data.utility[v0][:, None] + data.utility[v1][None, :]
        value = value - data.load_weight * np.abs(off_a + off_b) / max(data.length, 1e-9)
        value = np.where(allowed, value, -np.inf)
        if value.size:
            ub[v0] = value.max(axis=1)
            ub[v1] = value.max(axis=0)
        return ub, value
    for i in range(p.k):
        vi = np.nonzero(data.var_arm == i)[0]
        ai = data.var_cand[vi]
        total = data.utility[vi].copy()
        for j in range(p.k):
            if j == i:
                continue
            vj = np.nonzero(data.var_arm == j)[0]
            bj = data.var_cand[vj]
            ok = (np.abs(s[ai][:, None] - s[bj][None, :]) >= d - TOL) & (ai[:, None] != bj[None, :])
            best = (
                np.where(ok, data.utility[vj][None, :], -np.inf).max(axis=1) if vj.size else np.full(vi.size, -np.inf)
            )
            total += best
        ub[vi] = total
    return ub, None


def pair_lower_bound(p: Problem, data: MilpData, value: np.ndarray, batch: int = 64, limit: int = 4096) -> float:
    """k = 2: value of the best pair of the table that keeps link clearance, or -inf if none in ``limit``."""
    v0 = np.nonzero(data.var_arm == 0)[0]
    v1 = np.nonzero(data.var_arm == 1)[0]
    flat = value.ravel()
    finite = int(np.isfinite(flat).sum())
    if finite == 0:
        return -np.inf
    same_vehicle = p.arms[0].vehicle_index == p.arms[1].vehicle_index
    top = min(limit, finite)
    order = np.argpartition(-flat, top - 1)[:top] if top < flat.size else np.arange(flat.size)
    order = order[np.argsort(-flat[order], kind="stable")]
    order = order[np.isfinite(flat[order])]
    if same_vehicle:
        return float(flat[order[0]])
    limit_m = p.config.min_clearance - TOL
    for start in range(0, order.size, batch):
        idx = order[start : start + batch]
        ra, rb = np.unravel_index(idx, value.shape)
        dist = p.link_pairs(0, data.var_cand[v0[ra]], 1, data.var_cand[v1[rb]])
        clear = dist >= limit_m
        if clear.any():
            return float(flat[idx[int(np.argmax(clear))]])
    return -np.inf


def restricted_lower_bound(p: Problem, data: MilpData, ub: np.ndarray, budget: int = 4096) -> float:
    """k > 2: the best plan among the top m variables of each arm by UB (m^k <= ``budget``), or -inf.

    Every combination is checked against every constraint (distinct, separation, link clearance between
    arms of different vehicles, CoM between the grasps) and scored with the full objective, vectorised.
    """
    k = p.k
    m = max(1, int(np.floor(budget ** (1.0 / k) + 1e-9)))
    tops = []
    for i in range(k):
        vi = np.nonzero((data.var_arm == i) & np.isfinite(ub))[0]
        if vi.size == 0:
            return -np.inf
        tops.append(vi[np.argsort(-ub[vi], kind="stable")[:m]])
    grids = np.meshgrid(*[np.arange(t.size) for t in tops], indexing="ij")
    pick = np.stack([g.ravel() for g in grids], axis=1)  # (P, k) index into tops
    var = np.stack([tops[i][pick[:, i]] for i in range(k)], axis=1)  # (P, k) variables
    cand = data.var_cand[var]
    ok = np.ones(var.shape[0], dtype=bool)
    d = p.config.planned_separation
    limit = p.config.min_clearance - TOL
    for i in range(k):
        for j in range(i + 1, k):
            ok &= cand[:, i] != cand[:, j]
            ok &= np.abs(p.axial[cand[:, i]] - p.axial[cand[:, j]]) >= d - TOL
            if p.arms[i].vehicle_index != p.arms[j].vehicle_index:
                ci, cj = data.var_cand[tops[i]], data.var_cand[tops[j]]
                table = p.link_table(i, ci, j, cj)  # (mi, mj)
                ok &= table[pick[:, i], pick[:, j]] >= limit
    off = data.offset[var]
    if data.com_between:
        ok &= (off.min(axis=1) <= 1e-9) & (off.max(axis=1) >= -1e-9)
    if not ok.any():
        return -np.inf
    value = data.utility[var].sum(axis=1) - data.load_weight * np.abs(off.sum(axis=1)) / max(data.length, 1e-9)
    return float(value[ok].max())


def reduce(p: Problem, data: MilpData) -> np.ndarray:
    """(n,) bool mask of the variables to keep: UB(v) >= LB (ties kept), or all with a finite UB."""
    ub, value = upper_bounds(p, data)
    lb = pair_lower_bound(p, data, value) if value is not None else restricted_lower_bound(p, data, ub)
    if not np.isfinite(lb):
        return np.isfinite(ub)
    return ub >= lb - 1e-9 * max(1.0, abs(lb))
