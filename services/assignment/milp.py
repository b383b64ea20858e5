"""The assignment MILP in cvxpy, solved by HiGHS.

Variables, stacked in one cvxpy vector [x | z | t] (two constraint objects compile fastest): x[v] in {0, 1}
for every feasible (arm, candidate) pair v (infeasible pairs get no variable); z[u], the running count of
chosen grasps over the used candidates sorted by axial position; t >= 0.

    maximise    sum_v utility[v] x[v] - w_load t
    subject to  sum_{v of arm i} x[v] = 1                       every arm takes exactly one grasp
                z[u] - z[u-1] = sum_{v on candidate u} x[v]     prefix counts along the pipe
                z[e(u)] - z[u-1] <= 1                           at most one grasp in [s_u, s_u + d)
                t >= +-(sum_v offset[v] x[v]) / L               t = |moment of the chosen offsets| / L
                sum_{offset[v] <= 0} x[v] >= 1,  sum_{offset[v] >= 0} x[v] >= 1   CoM between the grasps
                x[i, a] + sum_{b in N_j(i, a)} x[j, b] <= 1     clearance conflicts (lazily added rows)

The window rows say: any two grasps closer than d along the pipe share the window of the left one, and no
window holds two grasps at d or more apart, so they are exactly the pairwise separation constraints, in O(N)
non-zeros instead of O(N^2) pairs. They also make two arms on one candidate impossible (its own window).
Only windows not contained in their left neighbour are kept. A conflict row is valid and tight because arm j
takes exactly one grasp: it forbids (i, a) together with any grasp of j in N_j(i, a), one row per (i, a, j).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
import scipy.sparse as sp

from services.assignment import HighsError

SOLVER_NAME = "HIGHS"


@dataclass(frozen=True)
class MilpData:
    """The numbers of one MILP. Variables v = 0..n-1 are (arm, candidate) pairs."""

    var_arm: np.ndarray  # (n,) int arm index
    var_cand: np.ndarray  # (n,) int candidate index
    utility: np.ndarray  # (n,) objective coefficient of x
    offset: np.ndarray  # (n,) axial offset from the CoM [m]
    axial: np.ndarray  # (N,) axial position of every candidate [m]
    k: int
    length: float
    separation: float
    load_weight: float
    com_between: bool

    def subset(self, keep: np.ndarray) -> MilpData:
        """The same problem on the variables where ``keep`` (n,) bool is true."""
        return replace(
            self,
            var_arm=self.var_arm[keep],
            var_cand=self.var_cand[keep],
            utility=self.utility[keep],
            offset=self.offset[keep],
        )


@dataclass(frozen=True)
class MilpResult:
    feasible: bool
    choice: dict[int, int]  # arm index -> candidate index
    objective: float
    seconds: float  # wall time of build + solve
    status: str


@lru_cache(maxsize=1)
def _silence_highs_banner() -> None:
    """HiGHS prints a two-line banner on stdout (C level) when its first instance is made; make that one here
    with fd 1 pointed at /dev/null, so ``twingrasp assign --json`` prints JSON only."""
    import highspy

    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def solve_milp(
    data: MilpData,
    conflicts: list[tuple[int, np.ndarray]],
    rel_gap: float,
    options: Mapping[str, bool | int | float | str] | None = None,
) -> MilpResult:
    """Solve with clearance ``conflicts``: (variable v, variables it excludes) pairs."""
    import cvxpy as cp

    _silence_highs_banner()

    t0 = time.perf_counter()
    n = data.var_arm.shape[0]
    if n == 0 or any(not (data.var_arm == i).any() for i in range(data.k)):
        return MilpResult(False, {}, float("-inf"), time.perf_counter() - t0, "infeasible")
    eq, ub = _rows(data, conflicts)
    width = eq[0].shape[1]
    # one stacked variable [x (n, boolean) | z (prefix counts) | t]: two constraint objects compile fastest
    v = cp.Variable(width, boolean=(np.arange(n),))
    c = np.zeros(width)
    c[:n] = data.utility
    c[-1] = -data.load_weight
    prob = cp.Problem(cp.Maximize(c @ v), [eq[0] @ v == eq[1], ub[0] @ v <= ub[1]])
    try:
        prob.solve(solver=cp.HIGHS, mip_rel_gap=rel_gap, mip_abs_gap=1e-12, output_flag=False, **dict(options or {}))
    except (cp.error.SolverError, ValueError) as exc:  # ValueError: an option HiGHS does not know
        raise HighsError(f"HiGHS failed: {exc}") from None
    seconds = time.perf_counter() - t0
    if prob.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        return MilpResult(False, {}, float("-inf"), seconds, str(prob.status))
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or v.value is None:
        raise HighsError(f"HiGHS returned status {prob.status!r}")
    chosen = np.nonzero(v.value[:n] > 0.5)[0]
    choice = {int(data.var_arm[j]): int(data.var_cand[j]) for j in chosen}
    return MilpResult(True, choice, float(prob.value), seconds, str(prob.status))


Rows = tuple[sp.csr_matrix, np.ndarray]


def _rows(data: MilpData, conflicts: list[tuple[int, np.ndarray]]) -> tuple[Rows, Rows]:
    """Equality rows (A, b) and <= rows (G, h) over the stacked variable [x | z | t]."""
    n = data.var_arm.shape[0]
    cols = np.arange(n)
    # Prefix counts over the used candidates sorted by axial position.
    used, inv = np.unique(data.var_cand, return_inverse=True)
    order = np.argsort(data.axial[used], kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.shape[0])
    m = used.shape[0] if data.k > 1 else 0
    width = n + m + 1
    tcol = n + m
    eq_blocks = [sp.csr_matrix((np.ones(n), (data.var_arm, cols)), shape=(data.k, width))]
    eq_rhs = [np.ones(data.k)]
    ub_blocks: list[sp.csr_matrix] = []
    ub_rhs: list[np.ndarray] = []
    if m:
        s = data.axial[used][order]
        end = np.searchsorted(s, s + data.separation - 1e-9, side="left") - 1  # last u' with s[u'] < s[u] + d
        end = np.maximum(end, np.arange(m))  # a window always holds its own candidate: distinct candidates
        keep = np.ones(m, dtype=bool)
        keep[1:] = end[1:] > end[:-1]
        # z[u] - z[u-1] - sum_{v on u} x[v] = 0
        r = np.arange(m)
        prev = r[1:]
        eq_blocks.append(
            sp.csr_matrix(
                (
                    np.concatenate([np.ones(m), -np.ones(m - 1), -np.ones(n)]),
                    (np.concatenate([r, prev, rank[inv]]), np.concatenate([n + r, n + prev - 1, cols])),
                ),
                shape=(m, width),
            )
        )
        eq_rhs.append(np.zeros(m))
        # z[e(u)] - z[u-1] <= 1
        starts = np.nonzero(keep)[0]
        w = np.arange(starts.shape[0])
        has_prev = starts > 0
        ub_blocks.append(
            sp.csr_matrix(
                (
                    np.concatenate([np.ones(w.shape[0]), -np.ones(int(has_prev.sum()))]),
                    (
                        np.concatenate([w, w[has_prev]]),
                        np.concatenate([n + end[starts], n + starts[has_prev] - 1]),
                    ),
                ),
                shape=(w.shape[0], width),
            )
        )
        ub_rhs.append(np.ones(w.shape[0]))
    if conflicts:
        r_idx, c_idx = [], []
        for row, (v, others) in enumerate(conflicts):
            r_idx.extend([row] * (1 + len(others)))
            c_idx.append(v)
            c_idx.extend(int(o) for o in others)
        ub_blocks.append(sp.csr_matrix((np.ones(len(c_idx)), (r_idx, c_idx)), shape=(len(conflicts), width)))
        ub_rhs.append(np.ones(len(conflicts)))
    # +-(offset . x) / L - t <= 0, and -t <= 0
    moment = data.offset / max(data.length, 1e-9)
    load = sp.lil_matrix((3, width))
    load[0, :n] = moment
    load[1, :n] = -moment
    load[0, tcol] = load[1, tcol] = load[2, tcol] = -1.0
    ub_blocks.append(load.tocsr())
    ub_rhs.append(np.zeros(3))
    if data.com_between and data.k > 1:
        # at least one grasp on each side of the CoM: -sum x <= -1
        side = sp.lil_matrix((2, width))
        side[0, :n] = -(data.offset <= 1e-9).astype(float)
        side[1, :n] = -(data.offset >= -1e-9).astype(float)
        ub_blocks.append(side.tocsr())
        ub_rhs.append(-np.ones(2))
    eq = (sp.vstack(eq_blocks, format="csr"), np.concatenate(eq_rhs))
    ub = (sp.vstack(ub_blocks, format="csr"), np.concatenate(ub_rhs))
    return eq, ub
