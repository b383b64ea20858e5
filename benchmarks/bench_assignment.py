"""Benchmark of the assignment solver: end-to-end ``solve`` time on synthetic instances.

    python benchmarks/bench_assignment.py [--quick]

For each size and arm count, fresh synthetic instances (one seed each) are solved once after a warm-up;
'total' is the wall time of ``solve`` (tables, presolve, every MILP round incl. cvxpy compile, the answer),
'cpu' the process CPU time of the same call (less sensitive to a shared machine), 'milp' the summed
cvxpy+HiGHS wall time inside it. 'presolve off' rows solve the same instances with the pure MILP.
Prints medians and p95 in milliseconds; writes nothing.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from services.assignment.config import AssignmentConfig
from services.assignment.solver import solve
from services.testing.assignment_instances import make_instance

CASES = {
    2: ((1, 1), 3.0, 1.0),
    4: ((2, 2), 4.5, 0.5),
}  # k: (arms per vehicle, pipe length [m], separation [m])


def run_case(n: int, k: int, instances: int, presolve: bool) -> tuple[list[float], list[float], list[float], int]:
    layout, length, sep = CASES[k]
    cfg = AssignmentConfig(min_grasp_separation=sep, presolve=presolve)
    totals, cpus, milps, optimal = [], [], [], 0
    for seed in range(instances):
        cands, reports = make_instance(1000 + seed, n, layout, length=length, spacing=2.2)
        t0, c0 = time.perf_counter(), time.process_time()
        plan = solve(cands, reports, cfg)
        totals.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        milps.append(plan.solve_seconds)
        optimal += plan.status == "optimal"
    return totals, cpus, milps, optimal


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, few instances (a few seconds)")
    args = ap.parse_args(argv)
    sizes = (50, 200) if args.quick else (50, 200, 1000)
    instances = 3 if args.quick else 15
    warm_c, warm_r = make_instance(0, 30, (1, 1))
    solve(warm_c, warm_r, AssignmentConfig())  # imports cvxpy/HiGHS outside the timings
    print(f"assignment solve, synthetic instances, {instances} per row, times in ms (load: {os.getloadavg()[0]:.2f})")
    print(
        f"{'N':>5} {'k':>2} {'presolve':>8} {'optimal':>7} {'total med':>10} {'total p95':>10} {'cpu med':>8} "
        f"{'milp med':>9}"
    )
    for n in sizes:
        for k in (2, 4):
            for presolve in (True, False):
                if not presolve and (args.quick or n > 200):
                    continue  # the pure MILP takes ~0.3-0.5 s per instance at N = 1000
                totals, cpus, milps, ok = run_case(n, k, instances if presolve else max(3, instances // 3), presolve)
                t = np.array(totals) * 1e3
                print(
                    f"{n:>5} {k:>2} {'on' if presolve else 'off':>8} {ok:>4}/{len(t):<2} "
                    f"{np.median(t):>10.1f} {np.percentile(t, 95):>10.1f} {np.median(cpus) * 1e3:>8.1f} "
                    f"{np.median(milps) * 1e3:>9.1f}"
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
