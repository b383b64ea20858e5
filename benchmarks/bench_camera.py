"""Camera benchmark: the simulator's fast noise model against its stereo camera (StereoSGBM), time and cloud.

    python benchmarks/bench_camera.py [--quick] [--seeds N]

1. Render time per frame (tank built once, one untimed warm-up), fast and stereo, 640x480 and 1280x720; for
   stereo also the SGBM matching alone on the rendered pair. Wall-clock median / p95 and the process's median
   CPU time (all threads), which a loaded machine inflates less than the wall clock.
2. Cloud statistics against the raycast ground truth (agents/camera_stats.py), per scenario at its own range
   and for the pipe moved to 1-4 m (``scenario_at_range``): valid share (1 - hole share), pipe coverage, median
   and p90 of the pipe's |z - z_true|, the disparity grid share and the sub-pixel [0.25, 0.75) share, and
   median / p90 of |z - z_true| per true-depth bin over all surfaces. Medians over ``--seeds`` seeds.
Prints tables; writes nothing.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.camera import intrinsics_for, render
from agents.camera_stats import RANGE_EDGES, cloud_stats, disparity_quantisation, pipe_depth_error, truth
from agents.scene import SCENARIOS, Label, Scenario, build_tank, pipe_range, scenario_at_range
from agents.stereo import StereoRig, match, render_stereo

RANGES = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0)


def timings(resolution: str, reps: int) -> list[tuple[str, list[float], list[float]]]:
    """(row name, wall seconds per rep, process CPU seconds per rep) for the fast render, the stereo render and
    SGBM alone. CPU time counts every thread of the process (open3d and OpenCV use both cores)."""
    sc = SCENARIOS["clean"]
    tank, intr, T = build_tank(sc), intrinsics_for(resolution), sc.T_world_camera()
    rig = StereoRig()
    pair = render_stereo(tank, T, intr, sc.water, 0, rig)  # warm-up: imports, noise tables
    render(tank, T, intr, sc.water, 0)
    jobs = {
        "fast": lambda i: render(tank, T, intr, sc.water, i),
        "stereo": lambda i: render_stereo(tank, T, intr, sc.water, i, rig),
        "  of which SGBM": lambda i: match(pair.left, pair.right, rig, intr.fx),
    }
    wall: dict[str, list[float]] = {k: [] for k in jobs}
    cpu: dict[str, list[float]] = {k: [] for k in jobs}
    for i in range(reps):
        for name, job in jobs.items():
            t, c = time.perf_counter(), time.process_time()
            job(i)
            wall[name].append(time.perf_counter() - t)
            cpu[name].append(time.process_time() - c)
    return [(f"{name} {resolution}", wall[name], cpu[name]) for name in jobs]


def statistics(sc: Scenario, resolution: str, seeds: int) -> dict[str, list[float]]:
    """Per camera model, the row of statistics (medians over seeds)."""
    tank, intr, T = build_tank(sc), intrinsics_for(resolution), sc.T_world_camera()
    gt = truth(tank, T, intr)
    fb = intr.fx * StereoRig().baseline
    rows: dict[str, list[list[float]]] = {"fast": [], "stereo": []}
    for seed in range(seeds):
        s = render_stereo(tank, T, intr, sc.water, seed)
        f = render(tank, T, intr, sc.water, seed)
        for name, frame, snow in (("fast", f, f.label == Label.SNOW), ("stereo", s.frame, s.label_true == Label.SNOW)):
            st = cloud_stats(frame, gt, snow)
            pm, p90 = pipe_depth_error(frame, gt)
            grid, mid = disparity_quantisation(frame, fb)
            row = [st.valid_share, st.pipe_coverage, pm, p90, grid, mid]
            for b in st.bins:
                row += [b.median, b.p90]
            rows[name].append(row)
    return {k: _nanmedian_columns(np.asarray(v, dtype=float)) for k, v in rows.items()}


def _nanmedian_columns(a: np.ndarray) -> list[float]:
    """Median of each column over the finite values (NaN for a column with none)."""
    return [float(np.median(c[np.isfinite(c)])) if np.isfinite(c).any() else float("nan") for c in a.T]


def _mm(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{x * 1e3:.0f}"


def _print_stats(label: str, resolution: str, row: dict[str, list[float]]) -> None:
    for cam, v in row.items():
        bins = " ".join(f"{_mm(v[6 + 2 * i]):>5}/{_mm(v[7 + 2 * i]):<5}" for i in range(len(RANGE_EDGES) - 1))
        pipe = "   -  " if not np.isfinite(v[1]) else f"{v[1]:6.3f}"
        print(
            f"{label:<16} {resolution:<9} {cam:<6} {v[0]:6.3f} {pipe} {_mm(v[2]):>6} {_mm(v[3]):>6} "
            f"{v[4]:5.2f} {v[5]:5.2f}  {bins}"
        )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="640x480, the clean scenario at 1 and 4 m, 2 repeats")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per statistics row [3, quick 1]")
    ap.add_argument("--reps", type=int, default=None, help="timed renders per row [7, quick 2]")
    args = ap.parse_args(argv)
    seeds = args.seeds or (1 if args.quick else 3)
    reps = args.reps or (2 if args.quick else 7)
    resolutions = ["640x480"] if args.quick else ["640x480", "1280x720"]

    print(f"render time per frame (clean scenario, {reps} repeats, after one warm-up)")
    print(f"{'camera':<24} {'median ms':>9} {'p95 ms':>7} {'cpu ms':>7}")
    for res in resolutions:
        for name, ts, cs in timings(res, reps):
            ms = np.asarray(ts) * 1e3
            print(f"{name:<24} {np.median(ms):>9.0f} {np.percentile(ms, 95):>7.0f} {np.median(cs) * 1e3:>7.0f}")

    bins = " ".join(f"{f'{lo:g}-{hi:g} m':^11}" for lo, hi in itertools.pairwise(RANGE_EDGES))
    print(f"\ncloud statistics against the raycast truth, median of {seeds} seed(s); depth errors in mm (median/p90)")
    print(
        f"{'scenario':<16} {'res':<9} {'camera':<6} {'valid':>6} {'pipe':>6} {'pipe':>6} {'pipe':>6} "
        f"{'grid':>5} {'mid':>5}  |z - z_true| by true depth"
    )
    print(f"{'':<16} {'':<9} {'':<6} {'share':>6} {'cover':>6} {'med':>6} {'p90':>6} {'':>5} {'':>5}  {bins}")
    names = ["clean"] if args.quick else list(SCENARIOS)
    for name in names:
        sc = SCENARIOS[name]
        label = name if sc.pipe is None else f"{name} {pipe_range(sc):.1f}m"
        _print_stats(label, "640x480", statistics(sc, "640x480", seeds))
    for res in resolutions:
        for name in ["clean"] if args.quick else ["clean", "turbid"]:
            for r in (1.0, 4.0) if args.quick else RANGES:
                _print_stats(f"{name}@{r:g}m", res, statistics(scenario_at_range(name, r), res, seeds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
