"""Perception benchmark: ground-truth precision/recall of the pipe points and segmentation time per frame.

    python benchmarks/bench_perception.py [--quick]

For each scenario of ``agents.scene.SCENARIOS`` and each resolution, one frame is rendered (seeded) and
segmented ``--repeats`` times; the time is ``segment()`` only (rendering excluded). Precision is the share of
returned points that are pipe; recall is relative to the pipe points present in the frame with valid depth.
Also measured: the thesis' RGB box, and the thesis' plane-only approach (no colour: RANSAC planes removed and
everything else kept), which keeps walls, floor, surface and snow. Prints tables; writes nothing.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.camera import render_scenario
from agents.scene import SCENARIOS, Label
from services.perception.config import PLANE_ONLY, PerceptionConfig
from services.perception.pipeline import precision_recall, segment

THESIS_RGB = PerceptionConfig.model_validate({"colour": {"mode": "rgb"}})
METHODS: dict[str, PerceptionConfig] = {
    "hsv (default)": PerceptionConfig(),
    "rgb (thesis box)": THESIS_RGB,
    "shape only": PerceptionConfig.model_validate({"colour": {"mode": "none"}}),
    "plane-only (thesis)": PLANE_ONLY,
}


@dataclass(frozen=True)
class Evaluation:
    scenario: str
    resolution: str
    method: str
    found: bool
    precision: float  # NaN when nothing returned
    recall: float  # NaN when the frame holds no pipe
    kept: int  # points returned
    seconds: list[float]  # per repeat, segment() only
    reason: str


def evaluate(
    scenario: str,
    resolution: str = "640x480",
    config: PerceptionConfig | None = None,
    seed: int = 0,
    repeats: int = 1,
    method: str = "hsv (default)",
) -> Evaluation:
    """Render ``scenario`` and segment it; precision/recall of the returned points against the labels."""
    frame = render_scenario(scenario, resolution, seed=seed)
    xyz, rgb = frame.xyz.reshape(-1, 3), frame.rgb.reshape(-1, 3)
    truth = frame.label.reshape(-1) == Label.PIPE  # only pixels with valid depth carry the pipe label
    cfg = config or PerceptionConfig()
    times = []
    if repeats > 1:
        segment(xyz, rgb, cfg)  # untimed warm-up: first calls into scipy are slow
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = segment(xyz, rgb, cfg)
        times.append(time.perf_counter() - t0)
    p, r = precision_recall(result.indices, truth)
    return Evaluation(scenario, resolution, method, result.found, p, r, result.indices.size, times, result.reason)


def _fmt(x: float) -> str:
    return "  -  " if np.isnan(x) else f"{x:.3f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two scenarios, 640x480, few repeats")
    ap.add_argument("--repeats", type=int, default=None, help="segmentations per frame [15, quick 3]")
    ap.add_argument("--method", action="append", choices=sorted(METHODS), help="only these methods")
    args = ap.parse_args(argv)
    repeats = args.repeats or (3 if args.quick else 15)
    scenarios = ["clean", "no_pipe"] if args.quick else list(SCENARIOS)
    resolutions = ["640x480"] if args.quick else ["640x480", "1280x720"]
    methods = {k: METHODS[k] for k in ("hsv (default)", "plane-only (thesis)")} if args.quick else METHODS
    if args.method:
        methods = {k: METHODS[k] for k in args.method}

    segment(np.zeros((10, 3)), None)  # warm up imports (scipy) outside the timings
    print(f"perception benchmark: {repeats} repeats per frame, seed 0, time = segment() only")
    print(
        f"{'scenario':<12} {'resolution':<9} {'method':<20} {'found':<5} {'precision':>9} {'recall':>7} "
        f"{'kept':>7} {'median ms':>9} {'p95 ms':>7}"
    )
    for res in resolutions:
        for name in scenarios:
            for method, cfg in methods.items():
                slow = cfg.colour.mode == "none"
                ev = evaluate(name, res, cfg, repeats=max(1, repeats // 5) if slow else repeats, method=method)
                ms = np.asarray(ev.seconds) * 1e3
                print(
                    f"{name:<12} {res:<9} {method:<20} {ev.found!s:<5} {_fmt(ev.precision):>9} "
                    f"{_fmt(ev.recall):>7} {ev.kept:>7} {np.median(ms):>9.1f} {np.percentile(ms, 95):>7.1f}"
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
