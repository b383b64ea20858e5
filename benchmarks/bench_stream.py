"""Perception and planner on a two-vehicle stream, as the services see it, against another checkout in one run.

    python benchmarks/bench_stream.py [--quick] [--frames 60] [--baseline DIR]

The frames: pre-rendered 640x480 clean-tank clouds of both vehicles (the vehicles' stations of the mission),
encoded once as the bus carries them (JSON). Each step takes one vehicle's next frame (alternating, stamps
0.1 s apart), decodes it and fuses it with the other vehicle's last one through ``perceive_clouds`` with one
``SelectionMemo`` (as the perception service does), then plans on the pipe found (``plan``, with the ray
origins when the code takes them). Reported per step: decode, perception, planning (median, p90, max) and
how many steps were tracked.

``--baseline DIR`` runs the same steps on the code in DIR (a ``git worktree`` of an earlier commit, say) in a
subprocess right after, so both are measured on the same machine within a minute; the ratio of medians is
printed. The machine is shared and noisy: compare ratios, not absolute times across runs.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def render_frames(n: int) -> dict[str, list[bytes]]:
    sys.path.insert(0, str(ROOT))
    from agents.missions import load_tank
    from agents.process import SimCamera, station_in_tank
    from agents.vehicle import default_vehicles
    from schemas import codec

    cam = SimCamera(load_tank("clean"), "640x480", 0)
    out: dict[str, list[bytes]] = {}
    for v in default_vehicles():
        v = station_in_tank(v, cam.pipe_centre)
        out[v.name] = [codec.encode(cam.frame(v.T_world_vehicle, v.name, 0, i)) for i in range(n)]
    return out


def worker(frames_file: Path, steps: int) -> dict[str, object]:
    """The steps on whatever code ``sys.path`` finds first (this checkout or the baseline)."""
    from schemas import codec
    from schemas.messages import CameraCloud
    from services.perception.config import PerceptionConfig
    from services.perception.pipeline import SelectionMemo, perceive_clouds
    from services.planner.config import PlannerConfig
    from services.planner.planning import plan

    frames: dict[str, list[bytes]] = pickle.loads(frames_file.read_bytes())
    names = sorted(frames)
    with_origins = "origins" in inspect.signature(plan).parameters
    pcfg, plcfg, memo = PerceptionConfig(), PlannerConfig(), SelectionMemo()
    latest: dict[str, CameraCloud] = {}
    dec, per, pla = [], [], []
    radius = []
    for i in range(steps):
        v = names[i % len(names)]
        payload = frames[v][(i // len(names)) % len(frames[v])]
        t0 = time.perf_counter()
        cloud = codec.decode(payload, CameraCloud).model_copy(update={"stamp": 10**9 + i * 10**8, "seq": i})
        t1 = time.perf_counter()
        latest[v] = cloud
        pipe = perceive_clouds([latest[k] for k in sorted(latest)], pcfg, memo)
        t2 = time.perf_counter()
        if pipe.found:
            origins = pipe.ray_origins() if with_origins and hasattr(pipe, "ray_origins") else None
            kw = {"origins": origins} if with_origins else {}
            res = plan(pipe.points.xyz(), plcfg, **kw)
            radius.append(res.pipe.radius)
        t3 = time.perf_counter()
        dec.append(t1 - t0)
        per.append(t2 - t1)
        pla.append(t3 - t2)
    warm = slice(len(names), None)  # the first frame of each vehicle is a cold detection in both versions
    return {
        "root": str(Path(inspect.getfile(perceive_clouds)).parents[2]),
        "steps": steps,
        "decode_ms": _stats(dec[warm]),
        "perceive_ms": _stats(per[warm]),
        "plan_ms": _stats(pla[warm]),
        "tracked": getattr(memo, "tracked", None),
        "radius_mm_median": 1000 * float(np.median(radius)) if radius else float("nan"),
    }


def _stats(xs: list[float]) -> dict[str, float]:
    a = 1000 * np.asarray(xs)
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)), "max": float(a.max())}


def run_on(root: Path, frames_file: Path, steps: int) -> dict[str, object]:
    env = dict(os.environ, PYTHONPATH=str(root))
    out = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--worker", str(frames_file), "--frames", str(steps)],
        capture_output=True, text=True, cwd=root, env=env, timeout=3600,
    )  # fmt: skip
    if out.returncode != 0:
        raise SystemExit(f"the run on {root} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a few steps: a smoke run")
    ap.add_argument("--frames", type=int, default=60, help="steps of the stream (default 60)")
    ap.add_argument("--baseline", type=Path, help="another checkout to measure the same way, right after")
    ap.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    steps = 6 if a.quick else a.frames
    if a.worker:
        print(json.dumps(worker(a.worker, steps)))
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        frames_file = Path(tmp) / "frames.pkl"
        frames_file.write_bytes(pickle.dumps(render_frames(2 if a.quick else 4)))
        runs = [run_on(ROOT, frames_file, steps)]
        if a.baseline:
            runs.append(run_on(a.baseline.resolve(), frames_file, steps))
    print(f"two-vehicle stream, 640x480 clean tank, {steps} steps (the first frame of each vehicle left out)")
    head = f"{'code':<32} {'decode ms':>10} {'perceive ms (median/p90/max)':>30} {'plan ms (median/p90)':>22}"
    print(head + " tracked r mm")
    for r in runs:
        d, p, q = r["decode_ms"], r["perceive_ms"], r["plan_ms"]
        root = str(r["root"])[-32:]
        print(
            f"{root:<32} {d['median']:10.1f} {p['median']:12.1f} / {p['p90']:6.1f} / {p['max']:6.0f} "  # type: ignore[index]
            f"{q['median']:12.1f} / {q['p90']:6.1f} {r['tracked']!s:>7} {r['radius_mm_median']:.2f}"  # type: ignore[index]
        )
    if len(runs) == 2:
        for key in ("perceive_ms", "plan_ms"):
            ratio = runs[0][key]["median"] / runs[1][key]["median"]  # type: ignore[index]
            print(f"{key[:-3]}: this code / baseline, ratio of medians {ratio:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
