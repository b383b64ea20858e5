"""Vehicle-model benchmark: FK/IK timings and accuracy, reach-map build/query and false prunes, reach_report.

    python benchmarks/bench_vehicles.py [--quick]

Prints a table of medians and 95th percentiles; writes nothing (the reach map goes to a temporary directory).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from helpers_candidates import moved_candidates, pipe_candidates  # noqa: E402
from timing import Table  # noqa: E402

from agents.ik import R_FLIP, pose_errors, solve_ik, solve_ik_batch  # noqa: E402
from agents.kinematics import Bravo7Kinematics  # noqa: E402
from agents.reach import ReachMemory, reach_report  # noqa: E402
from agents.reachmap import ReachMapSpec, build_reach_map  # noqa: E402
from agents.vehicle import default_vehicles  # noqa: E402

TABLE = Table()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="small sizes, a few seconds")
    quick = ap.parse_args().quick
    reps = 5 if quick else 30
    kin = Bravo7Kinematics()
    rng = np.random.default_rng(0)

    q1 = kin.random_joints(rng, 1)[0]
    TABLE.timed("fk single", lambda: kin.fk(q1), reps * 10)
    qb = kin.random_joints(rng, 1000)
    TABLE.timed("fk batch 1000 (per pose)", lambda: kin.frames_batch(qb), reps, scale=1e6 / 1000)
    TABLE.timed("jacobian single", lambda: kin.jacobian(q1), reps * 10)

    # IK accuracy and speed on poses reachable by construction
    n_ik = 10 if quick else 200
    q_true = kin.random_joints(np.random.default_rng(1), n_ik)
    T = kin.fk_batch(q_true)
    times, res = [], []
    for Ti in T:
        t = time.perf_counter()
        res.append(solve_ik(kin, Ti))
        times.append(time.perf_counter() - t)
    TABLE.times("ik single, no seed", np.array(times) * 1e3, "ms")
    ok = np.array([r.success for r in res])
    targets = np.array([Ti @ R_FLIP if r.flipped else Ti for Ti, r in zip(T, res, strict=True)])
    pe, oe = pose_errors(targets[ok], kin.fk_batch(np.array([r.joints for r in res if r.success])))
    TABLE.value("ik round-trip success", 100 * ok.mean(), f"% of {n_ik}")
    TABLE.value("ik round-trip max position error", pe.max() * 1e3, "mm (tol 1)")
    TABLE.value("ik round-trip max orientation error", np.rad2deg(oe.max()), "deg (tol 0.5)")
    near = q_true + np.random.default_rng(5).normal(0.0, 0.1, size=q_true.shape)
    times = []
    for Ti, si in zip(T, near, strict=True):
        t = time.perf_counter()
        solve_ik(kin, Ti, seeds=si[None])
        times.append(time.perf_counter() - t)
    TABLE.times("ik single, seed 0.1 rad off", np.array(times) * 1e3, "ms")
    TABLE.timed("ik batch (per pose)", lambda: solve_ik_batch(kin, T), max(2, reps // 5), scale=1e3 / n_ik, unit="ms")

    # reach map
    spec = ReachMapSpec(log2_samples=16) if quick else ReachMapSpec()
    t = time.perf_counter()
    rmap = build_reach_map(kin, spec)
    TABLE.value(f"reach map build (2^{spec.log2_samples} samples)", time.perf_counter() - t, "s")
    TABLE.value("reach map occupancy", 100 * rmap.occupancy, "% of cells")
    Tq = kin.fk_batch(kin.random_joints(np.random.default_rng(2), 20000 if not quick else 2000))
    T400 = Tq[:400]
    TABLE.timed("reach map query 400 poses (per pose)", lambda: rmap.query(T400), reps * 4, scale=1e6 / 400)
    TABLE.value("reach map false prunes, FK poses", 100 * (1 - rmap.query(Tq).mean()), f"% of {len(Tq)}")
    n_rand = 30 if quick else 1500
    p = kin.shoulder() + np.random.default_rng(3).uniform(-0.8, 0.8, size=(3 * n_rand, 3))
    p = p[np.linalg.norm(p - kin.shoulder(), axis=1) < 0.8][:n_rand]
    Tr = np.tile(np.eye(4), (len(p), 1, 1))
    Tr[:, :3, :3] = Rotation.random(len(p), random_state=4).as_matrix()
    Tr[:, :3, 3] = p
    ik_ok = np.array([r.success for r in solve_ik_batch(kin, Tr)])
    kept = rmap.query(Tr)
    TABLE.value(
        "reach map false prunes vs IK, random poses", int((ik_ok & ~kept).sum()), f"of {int(ik_ok.sum())} IK-solved"
    )
    TABLE.value("reach map kept but IK fails", int((kept & ~ik_ok).sum()), f"of {len(Tr)} random poses")

    # reach_report on the default scene, 200 candidates
    cands = pipe_candidates(n_axial=40)
    alpha = default_vehicles()[0]
    maps = {"bravo": rmap}
    n_ok = sum(r.reachable for r in reach_report(alpha, cands, maps).arms[0].results)
    TABLE.timed("reach_report 200 candidates, map", lambda: reach_report(alpha, cands, maps), reps, 1e3, "ms")
    TABLE.timed(
        "reach_report 200 candidates, no map", lambda: reach_report(alpha, cands, {}), 1 if quick else 10, 1e3, "ms"
    )
    TABLE.value("reach_report reachable", n_ok, f"of {len(cands.candidates)} (alpha, default scene)")
    # warm: the same candidate ids, moved 0.3 mm each time (as the clean tank's fits move between frames)
    sets = [cands, moved_candidates(cands, 0.0003)]
    memory = ReachMemory()
    reach_report(alpha, sets[1], maps, memory=memory)
    turn = iter(range(10**9))
    TABLE.timed(
        "reach_report 200 candidates, warm (moved 0.3 mm)",
        lambda: reach_report(alpha, sets[next(turn) % 2], maps, memory=memory),
        reps,
        1e3,
        "ms",
    )
    TABLE.value("  reachable answers kept after the FK check", memory.verified, f"of {memory.verified + memory.seeded}")

    TABLE.print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
