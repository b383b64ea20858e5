"""Planner benchmark: accuracy against ground truth (fit vs the thesis' PCA baseline) and speed.

    python benchmarks/bench_planner.py [--quick]

Simulated half-visible pipes (depth noise sigma 3 mm, 5% outliers, radii 0.03-0.06 m, lengths 1-3 m), a
simulated organised table scan through the perception stages, and the time of fit + candidates on a 20k-point
pipe cloud. Prints tables only; writes nothing.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.planner import PlannerConfig, fit_pipe, plan
from services.planner.candidates import candidate_set, contact_points, grasp_depth
from services.planner.fit import fit_detailed
from services.testing.scans import half_visible_pipe, table_scan


def _errors(pipe, truth) -> tuple[float, float, float, float]:
    """axis angle [deg], axis offset [mm], |radius error| [mm], worst end error [mm]."""
    d, c = pipe.axis_direction.to_numpy(), pipe.axis_point.to_numpy()
    w = c - truth.axis_point
    off = np.linalg.norm(w - (w @ truth.axis_direction) * truth.axis_direction)
    ends = np.array([e.to_numpy() for e in pipe.ends])
    if (ends[1] - ends[0]) @ truth.axis_direction < 0:
        ends = ends[::-1]
    ang = np.degrees(np.arccos(min(1.0, abs(float(d @ truth.axis_direction)))))
    end_err = float(np.linalg.norm(ends - truth.ends, axis=1).max())
    return float(ang), 1000 * float(off), 1000 * abs(pipe.radius - truth.radius), 1000 * end_err


def accuracy(seeds: int) -> None:
    wide = PlannerConfig(jaw_max_opening=0.2)  # so that every radius gets candidates to check
    rows: dict[str, list[list[float]]] = {"fit": [], "pca": []}
    surf: dict[str, list[float]] = {"fit": [], "pca": []}
    for radius in (0.03, 0.04, 0.05, 0.06):
        for length in (1.0, 2.0, 3.0):
            for seed in range(seeds):
                truth = half_visible_pipe(radius, length, noise_sigma=0.003, outlier_share=0.05, seed=seed)
                for method in ("fit", "pca"):
                    res = plan(truth.points, wide, method=method, viewpoint=truth.camera)  # type: ignore[arg-type]
                    rows[method].append(list(_errors(res.pipe, truth)))
                    if res.candidates:
                        depth = grasp_depth(res.pipe, wide)
                        cp = contact_points(res.arrays(), res.pipe.radius, depth).reshape(-1, 3)
                        surf[method].append(1000 * float(truth.surface_distance(cp).max()))
    n = len(rows["fit"])
    print(f"accuracy on {n} simulated pipes (R 0.03-0.06 m, L 1-3 m, sigma 3 mm, 5% outliers): median / p95 / max")
    print(f"{'method':6} {'axis angle deg':>22} {'axis offset mm':>22} {'radius err mm':>22} {'end err mm':>22}"
          f" {'contact-surface mm':>22}")  # fmt: skip
    for method in ("fit", "pca"):
        a = np.array(rows[method])
        cells = [a[:, k] for k in range(4)] + [np.array(surf[method])]
        text = " ".join(f"{np.median(x):7.3f}/{np.percentile(x, 95):6.3f}/{x.max():6.2f}" for x in cells)
        print(f"{method:6} {text}")
    print("  targets for fit: angle <= 0.5 deg, offset <= 3 mm, radius <= 2 mm, ends <= 20 mm, contacts <= 5 mm")


def scan() -> None:
    from services.perception.pipeline import segment

    s = table_scan(seed=0)
    t0 = time.perf_counter()
    seg = segment(s.xyz.reshape(-1, 3), None)
    t_segment = time.perf_counter() - t0
    plan(seg.points, PlannerConfig(), viewpoint=np.zeros(3))  # warm-up
    t1 = time.perf_counter()
    res = plan(seg.points, PlannerConfig(), viewpoint=np.zeros(3))
    t_plan = time.perf_counter() - t1

    d, c = res.pipe.axis_direction.to_numpy(), res.pipe.axis_point.to_numpy()
    w = c - s.axis_point
    off = np.linalg.norm(w - (w @ s.axis_direction) * s.axis_direction)
    ang = np.degrees(np.arccos(min(1.0, abs(float(d @ s.axis_direction)))))
    top = max(float((e.to_numpy() - s.ends[1]) @ s.axis_direction) for e in res.pipe.ends)
    print(
        f"SIMULATED organised table scan 640x480, no colour: segment {1000 * t_segment:.0f} ms "
        f"({seg.points.shape[0]} pipe points), plan {1000 * t_plan:.1f} ms; {res.pipe.shape.value}, "
        f"axis {ang:.2f} deg / {1000 * off:.1f} mm, radius err {1000 * abs(res.pipe.radius - s.radius):.1f} mm, "
        f"top end {1000 * top:+.0f} mm, {len(res.candidates)} candidates"
    )


def speed(runs: int) -> None:
    cfg = PlannerConfig()
    print(f"speed, 20k-point pipe clouds (R 0.04 m), {runs} runs each: median / p95 / min [ms] wall clock")
    for length in (1.2, 2.0):
        truth = half_visible_pipe(0.04, length, n_points=20000, seed=11)
        for _ in range(3):
            plan(truth.points, cfg, viewpoint=truth.camera)
        wall: dict[str, list[float]] = {"fit_pipe": [], "candidates": [], "plan (fit + candidates)": []}
        counts = []
        for _ in range(runs):
            w0 = time.perf_counter()
            pipe, detail = fit_detailed(truth.points, cfg)
            w1 = time.perf_counter()
            candidate_set(detail.points, pipe, cfg, truth.camera, detail)  # type: ignore[union-attr]
            w2 = time.perf_counter()
            res = plan(truth.points, cfg, viewpoint=truth.camera)
            w3 = time.perf_counter()
            for key, (a, b) in zip(wall, ((w0, w1), (w1, w2), (w2, w3)), strict=True):
                wall[key].append(b - a)
            counts.append(len(res.candidates))
        print(f"  L {length} m, {counts[0]} candidates per plan:")
        for name, ts in wall.items():
            ms = 1000 * np.array(ts)
            print(f"    {name:24} {np.median(ms):7.2f} / {np.percentile(ms, 95):7.2f} / {ms.min():7.2f}")
    truth = half_visible_pipe(0.04, 2.0, n_points=20000, seed=11)
    pca = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fit_pipe(truth.points, cfg, method="pca")
        pca.append(1000 * (time.perf_counter() - t0))
    print(
        f"  {'fit_pipe method=pca, L 2 m':26} {np.median(pca):7.2f} / {np.percentile(pca, 95):7.2f} / {min(pca):7.2f}"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one seed per case and few timing runs")
    args = parser.parse_args()
    accuracy(seeds=1 if args.quick else 5)
    scan()
    speed(runs=5 if args.quick else 100)
    return 0


if __name__ == "__main__":
    sys.exit(main())
