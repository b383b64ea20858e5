"""Accuracy end to end, from rendered frames: render -> segment (perception) -> fit and plan (planner).

    python benchmarks/bench_accuracy.py [--quick] [--seeds 10] [--ranges 1 2 2.5 3 4]
                                        [--resolutions 640x480 1280x720] [--cameras fast stereo] [--json F]
                                        [--jobs J] [--jsonl F]
    python benchmarks/bench_accuracy.py --table-from F [F ...]   # the tables of rows saved by --json/--jsonl

For every scenario with a pipe x seed x camera model x range x resolution, one frame from the scenario's
camera moved along its line of sight so that the pipe's centre is at that range ("single"), and the same
frame fused with a second vehicle's camera looking at the pipe from the west at the same range ("fused"),
go through the product's own pure cores, exactly as the services run them: ``perceive_clouds`` on
CameraCloud messages, then ``plan`` on the PipeCloud with its ray origins. Measured against the scene's
ground truth:

- axis angle [deg] and axis offset [mm] (the true axis' distance from the fitted axis point),
- radius error [mm] (fitted - true),
- ends [mm]: each fitted end's distance to the true end it belongs to, when that end is in view,
- jaw contact [mm]: for the best candidate, how far its two jaw contacts (the axis point it aims at +- closing x fitted
  radius) lie from the true surface, on average,
- whether a plan came out (a cylinder with candidates).

Prints one row per (camera, resolution, range, single/fused) with medians and the plan rate, and the
targets: up to 2.5 m radius <= 2 mm, axis <= 0.5 deg, offset <= 3 mm (median), a plan in >= 99 % of frames;
at 4 m a plan with radius <= 5 mm. The stereo camera model is used when ``agents.camera.render`` offers it.
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents import camera as cam
from agents.scene import SCENARIOS, Scenario, build_tank, camera_pose
from services.perception.pipeline import perceive_clouds
from services.planner.candidates import grasp_depth
from services.planner.config import PlannerConfig
from services.planner.planning import plan

PIPE_SCENARIOS = ("clean", "turbid", "marine_snow", "occluded", "clutter")


@dataclass(frozen=True)
class Row:
    scenario: str
    seed: int
    camera: str
    resolution: str
    range_m: float
    fused: bool
    found: bool  # perception found a pipe
    planned: bool  # a cylinder with candidates
    angle_deg: float
    offset_mm: float
    radius_mm: float
    ends_mm: float
    contact_mm: float
    seconds: float


def camera_models() -> list[str]:
    params = inspect.signature(cam.render).parameters
    return ["fast", "stereo"] if "camera" in params else ["fast"]


def _pose_at_range(sc: Scenario, r: float, yaw: float | None = None, pitch: float | None = None) -> np.ndarray:
    """T_world_camera looking at the pipe centre from range ``r`` along the scenario's (or given) heading."""
    assert sc.pipe is not None
    yaw = sc.camera_yaw if yaw is None else yaw
    pitch = sc.camera_pitch if pitch is None else pitch
    T = camera_pose((0.0, 0.0, 0.0), yaw, pitch)
    forward = T[:3, 2]
    c = np.asarray(sc.pipe.center, dtype=float)
    return camera_pose(tuple(c - r * forward), yaw, pitch)


def _render(tank, sc: Scenario, T: np.ndarray, resolution: str, seed: int, model: str) -> cam.Frame:
    intr = cam.intrinsics_for(resolution)
    if model == "fast":
        return cam.render(tank, T, intr, sc.water, seed)
    return cam.render(tank, T, intr, sc.water, seed, camera=model)  # type: ignore[call-arg]


def _truth(sc: Scenario) -> tuple[np.ndarray, np.ndarray, float, float]:
    assert sc.pipe is not None
    d = np.asarray(sc.pipe.axis, dtype=float)
    return np.asarray(sc.pipe.center, dtype=float), d / np.linalg.norm(d), sc.pipe.outer_diameter / 2, sc.pipe.length


def measure(sc: Scenario, seed: int, model: str, resolution: str, r: float, fused: bool, tank,
            alpha: cam.Frame | None = None) -> Row:  # fmt: skip
    """One row; ``alpha`` is the first vehicle's frame when it was rendered already (the single row's)."""
    c_true, d_true, r_true, length = _truth(sc)
    T_a = _pose_at_range(sc, r)
    frames = [("alpha", alpha if alpha is not None else _render(tank, sc, T_a, resolution, seed, model), T_a)]
    if fused:
        T_b = _pose_at_range(sc, r, yaw=float(np.arctan2(d_true[1], d_true[0])), pitch=np.deg2rad(20.0))
        frames.append(("beta", _render(tank, sc, T_b, resolution, seed + 1000, model), T_b))
    clouds = [cam.camera_cloud_message(f, v, T, f.intrinsics, stamp=i + 1, seq=0) for i, (v, f, T) in enumerate(frames)]
    t0 = time.perf_counter()
    pc = perceive_clouds(clouds)
    nan = float("nan")
    if not pc.found:
        return Row(sc.name, seed, model, resolution, r, fused, False, False, nan, nan, nan, nan, nan,
                   time.perf_counter() - t0)  # fmt: skip
    res = plan(pc.points.xyz(), PlannerConfig(), origins=pc.ray_origins(), baselines=pc.ray_baselines())
    seconds = time.perf_counter() - t0
    p = res.pipe
    a, d = p.axis_point.to_numpy(), p.axis_direction.to_numpy()
    angle = float(np.degrees(np.arccos(min(1.0, abs(float(d @ d_true))))))
    q = a - c_true
    offset = float(np.linalg.norm(q - (q @ d_true) * d_true))
    true_ends = [c_true - 0.5 * length * d_true, c_true + 0.5 * length * d_true]
    end_err = []
    for e in (x.to_numpy() for x in p.ends):
        nearest = min(true_ends, key=lambda t: float(np.linalg.norm(t - e)))
        if np.linalg.norm(nearest - e) < 0.1:  # that end is in view (otherwise the extent ends in the image)
            end_err.append(float(np.linalg.norm(nearest - e)))
    contact = nan
    if res.candidates:
        a = res.arrays()
        best = int(np.argmax(a.total))
        k = a.closing()[best]
        g = a.grasp_xyz[best] + grasp_depth(p, PlannerConfig()) * a.approach()[best]  # the axis point aimed at
        errs = []
        for s in (1.0, -1.0):
            x = g + s * p.radius * k / max(np.linalg.norm(k), 1e-12) - c_true
            errs.append(abs(float(np.linalg.norm(x - (x @ d_true) * d_true)) - r_true))
        contact = 1000 * float(np.mean(errs))
    planned = p.shape.value == "cylinder" and bool(res.candidates)
    ends = 1000 * float(np.mean(end_err)) if end_err else nan
    return Row(sc.name, seed, model, resolution, r, fused, True, planned, angle, 1000 * offset,
               1000 * (p.radius - r_true), ends, contact, seconds)  # fmt: skip


def run_one(name: str, seed: int, models, resolutions, ranges, fusions) -> list[Row]:
    """Every row of one scenario and seed; the first vehicle's frame is rendered once for its single and fused rows."""
    sc = SCENARIOS[name]
    tank = build_tank(sc)
    rows = []
    for model in models:
        for res in resolutions:
            for r in ranges:
                alpha = _render(tank, sc, _pose_at_range(sc, r), res, seed, model)
                rows.extend(measure(sc, seed, model, res, r, fused, tank, alpha) for fused in fusions)
    return rows


def _run_task(task: tuple) -> list[Row]:  # type: ignore[type-arg]
    return run_one(*task)


def run(scenarios, seeds, models, resolutions, ranges, fusions, jobs: int = 1, sink: Path | None = None) -> list[Row]:
    """All rows, (scenario, seed) tasks on ``jobs`` processes; each task's rows are appended to ``sink`` (JSON lines)
    as it finishes, so a long run can be read, or its table printed, before it ends."""
    # seed by seed, every scenario each time: a run stopped early still covers every scenario
    tasks = [(name, seed, models, resolutions, ranges, fusions) for seed in seeds for name in scenarios]
    rows: list[Row] = []

    def keep(got: list[Row]) -> None:
        rows.extend(got)
        if sink is not None:
            with sink.open("a") as f:
                f.writelines(json.dumps(asdict(r)) + "\n" for r in got)
        print(f"  {got[0].scenario} seed {got[0].seed}: {sum(r.planned for r in got)}/{len(got)} planned",
              file=sys.stderr, flush=True)  # fmt: skip

    if jobs <= 1:
        for t in tasks:
            keep(_run_task(t))
        return rows
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(jobs) as pool:
        for got in pool.imap_unordered(_run_task, tasks):
            keep(got)
    return rows


def read_rows(paths: list[Path]) -> list[Row]:
    """Rows written by ``--jsonl`` (one per line) or ``--json`` (one list)."""
    rows = []
    for path in paths:
        text = path.read_text()
        items = json.loads(text) if text.lstrip().startswith("[") else [json.loads(x) for x in text.splitlines() if x]
        rows.extend(Row(**d) for d in items)
    return rows


def _median(values: list[float]) -> float:
    v = np.asarray([x for x in values if np.isfinite(x)])
    return float(np.median(v)) if v.size else float("nan")


def table(rows: list[Row]) -> str:
    keys = sorted({(r.camera, r.resolution, r.range_m, r.fused) for r in rows})
    out = [
        "| camera | resolution | range m | clouds | frames | plan % | radius mm | abs radius mm | axis deg | "
        "offset mm | ends mm | jaw contact mm | s/frame |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for cam_name, res, rng, fused in keys:
        g = [r for r in rows if (r.camera, r.resolution, r.range_m, r.fused) == (cam_name, res, rng, fused)]
        rate = 100.0 * sum(r.planned for r in g) / len(g)
        out.append(
            f"| {cam_name} | {res} | {rng:g} | {'fused' if fused else 'single'} | {len(g)} | {rate:.0f} | "
            f"{_median([r.radius_mm for r in g]):+.2f} | {_median([abs(r.radius_mm) for r in g]):.2f} | "
            f"{_median([r.angle_deg for r in g]):.3f} | {_median([r.offset_mm for r in g]):.2f} | "
            f"{_median([r.ends_mm for r in g]):.1f} | {_median([r.contact_mm for r in g]):.2f} | "
            f"{_median([r.seconds for r in g]):.2f} |"
        )
    return "\n".join(out)


def scenario_table(rows: list[Row]) -> str:
    """Plan rate and median |radius error| per camera and scenario, up to 2.5 m and at 4 m (the targets' ranges)."""
    out = ["| camera | scenario | plan % <= 2.5 m | abs radius mm <= 2.5 m | plan % at 4 m | abs radius mm at 4 m |",
           "|---|---|---|---|---|---|"]  # fmt: skip
    for cam_name, name in sorted({(r.camera, r.scenario) for r in rows}):
        g = [r for r in rows if (r.camera, r.scenario) == (cam_name, name)]
        near, far = [r for r in g if r.range_m <= 2.5], [r for r in g if r.range_m >= 4.0]

        def rate(x: list[Row]) -> str:
            return f"{100.0 * sum(r.planned for r in x) / len(x):.0f} ({len(x)})" if x else "-"

        out.append(f"| {cam_name} | {name} | {rate(near)} | {_median([abs(r.radius_mm) for r in near]):.2f} | "
                   f"{rate(far)} | {_median([abs(r.radius_mm) for r in far]):.2f} |")  # fmt: skip
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="one scenario, one seed, 2.2 m: a smoke run")
    ap.add_argument("--scenarios", nargs="+", default=list(PIPE_SCENARIOS))
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--ranges", type=float, nargs="+", default=[1.0, 2.0, 2.5, 3.0, 4.0])
    ap.add_argument("--resolutions", nargs="+", default=["640x480", "1280x720"])
    ap.add_argument("--cameras", nargs="+", default=None, help="fast and/or stereo (default: all there are)")
    ap.add_argument("--single-only", action="store_true")
    ap.add_argument("--json", type=Path, help="write every row here")
    ap.add_argument("--jsonl", type=Path, help="append each (scenario, seed)'s rows here as they come")
    ap.add_argument("--jobs", type=int, default=1, help="processes, one (scenario, seed) each at a time")
    ap.add_argument("--table-from", type=Path, nargs="+", help="print the tables of rows written before; no run")
    args = ap.parse_args(argv)
    if args.table_from:
        rows = read_rows(args.table_from)
        print(table(rows) + "\n\n" + scenario_table(rows))
        return 0
    models = args.cameras or camera_models()
    if args.quick:
        scenarios, seeds, ranges, resolutions, fusions = ["clean"], [0], [2.2], ["640x480"], [False]
    else:
        scenarios, seeds, ranges = args.scenarios, list(range(args.seeds)), args.ranges
        resolutions, fusions = args.resolutions, [False] if args.single_only else [False, True]
    rows = run(scenarios, seeds, models, resolutions, ranges, fusions, args.jobs, args.jsonl)
    print(table(rows) + "\n\n" + scenario_table(rows))
    if args.json:
        args.json.write_text(json.dumps([asdict(r) for r in rows], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
