"""Vehicle-model benchmark: FK/IK timings and accuracy, reach-map build/query and false prunes, reach_report.

    python benchmarks/bench_vehicles.py [--quick]

Prints a table of medians and 95th percentiles; writes nothing (the reach map goes to a temporary directory).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from helpers_candidates import pipe_candidates  # noqa: E402

from agents.ik import R_FLIP, pose_errors, solve_ik, solve_ik_batch  # noqa: E402
from agents.kinematics import Bravo7Kinematics  # noqa: E402
from agents.reach import reach_report  # noqa: E402
from agents.reachmap import ReachMapSpec, build_reach_map  # noqa: E402
from agents.vehicle import default_vehicles  # noqa: E402

ROWS: list[tuple[str, str, str, str]] = []


def timed(name: str, fn: Callable[[], object], reps: int, scale: float = 1e6, unit: str = "us") -> list[float]:
    fn()  # warm-up
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    a = np.array(ts) * scale
    ROWS.append((name, f"{np.median(a):.3g}", f"{np.percentile(a, 95):.3g}", f"{unit} (n={reps})"))
    return ts


def value(name: str, v: float, unit: str) -> None:
    ROWS.append((name, f"{v:.4g}", "", unit))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="small sizes, a few seconds")
    quick = ap.parse_args().quick
    reps = 5 if quick else 30
    kin = Bravo7Kinematics()
    rng = np.random.default_rng(0)

    q1 = kin.random_joints(rng, 1)[0]
    timed("fk single", lambda: kin.fk(q1), reps * 10)
    qb = kin.random_joints(rng, 1000)
    timed("fk batch 1000 (per pose)", lambda: kin.frames_batch(qb), reps, scale=1e6 / 1000)
    timed("jacobian single", lambda: kin.jacobian(q1), reps * 10)

    # IK accuracy and speed on poses reachable by construction
    n_ik = 10 if quick else 200
    q_true = kin.random_joints(np.random.default_rng(1), n_ik)
    T = kin.fk_batch(q_true)
    times, res = [], []
    for Ti in T:
        t = time.perf_counter()
        res.append(solve_ik(kin, Ti))
        times.append(time.perf_counter() - t)
    a = np.array(times) * 1e3
    ROWS.append(("ik single, no seed", f"{np.median(a):.3g}", f"{np.percentile(a, 95):.3g}", f"ms (n={n_ik})"))
    ok = np.array([r.success for r in res])
    targets = np.array([Ti @ R_FLIP if r.flipped else Ti for Ti, r in zip(T, res, strict=True)])
    pe, oe = pose_errors(targets[ok], kin.fk_batch(np.array([r.joints for r in res if r.success])))
    value("ik round-trip success", 100 * ok.mean(), f"% of {n_ik}")
    value("ik round-trip max position error", pe.max() * 1e3, "mm (tol 1)")
    value("ik round-trip max orientation error", np.rad2deg(oe.max()), "deg (tol 0.5)")
    near = q_true + np.random.default_rng(5).normal(0.0, 0.1, size=q_true.shape)
    times = []
    for Ti, si in zip(T, near, strict=True):
        t = time.perf_counter()
        solve_ik(kin, Ti, seeds=si[None])
        times.append(time.perf_counter() - t)
    a = np.array(times) * 1e3
    ROWS.append(("ik single, seed 0.1 rad off", f"{np.median(a):.3g}", f"{np.percentile(a, 95):.3g}", f"ms (n={n_ik})"))
    timed("ik batch (per pose)", lambda: solve_ik_batch(kin, T), max(2, reps // 5), scale=1e3 / n_ik, unit="ms")

    # reach map
    spec = ReachMapSpec(log2_samples=16) if quick else ReachMapSpec()
    t = time.perf_counter()
    rmap = build_reach_map(kin, spec)
    value(f"reach map build (2^{spec.log2_samples} samples)", time.perf_counter() - t, "s")
    value("reach map occupancy", 100 * rmap.occupancy, "% of cells")
    Tq = kin.fk_batch(kin.random_joints(np.random.default_rng(2), 20000 if not quick else 2000))
    T400 = Tq[:400]
    timed("reach map query 400 poses (per pose)", lambda: rmap.query(T400), reps * 4, scale=1e6 / 400)
    value("reach map false prunes, FK poses", 100 * (1 - rmap.query(Tq).mean()), f"% of {len(Tq)}")
    n_rand = 30 if quick else 1500
    p = kin.shoulder() + np.random.default_rng(3).uniform(-0.8, 0.8, size=(3 * n_rand, 3))
    p = p[np.linalg.norm(p - kin.shoulder(), axis=1) < 0.8][:n_rand]
    Tr = np.tile(np.eye(4), (len(p), 1, 1))
    Tr[:, :3, :3] = Rotation.random(len(p), random_state=4).as_matrix()
    Tr[:, :3, 3] = p
    ik_ok = np.array([r.success for r in solve_ik_batch(kin, Tr)])
    kept = rmap.query(Tr)
    value("reach map false prunes vs IK, random poses", int((ik_ok & ~kept).sum()), f"of {int(ik_ok.sum())} IK-solved")
    value("reach map kept but IK fails", int((kept & ~ik_ok).sum()), f"of {len(Tr)} random poses")

    # reach_report on the default scene, 200 candidates
    cands = pipe_candidates(n_axial=40)
    alpha = default_vehicles()[0]
    maps = {"bravo": rmap}
    n_ok = sum(r.reachable for r in reach_report(alpha, cands, maps).arms[0].results)
    timed("reach_report 200 candidates, map", lambda: reach_report(alpha, cands, maps), reps, 1e3, "ms")
    timed("reach_report 200 candidates, no map", lambda: reach_report(alpha, cands, {}), 1 if quick else 10, 1e3, "ms")
    value("reach_report reachable", n_ok, f"of {len(cands.candidates)} (alpha, default scene)")

    w = max(len(r[0]) for r in ROWS)
    print(f"{'benchmark':<{w}}  {'median':>10}  {'p95':>10}  unit")
    for name, med, p95, unit in ROWS:
        print(f"{name:<{w}}  {med:>10}  {p95:>10}  {unit}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
