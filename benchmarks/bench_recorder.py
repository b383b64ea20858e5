"""Recorder write path: MB/s and size ratio per chunk compression, on real simulated mission messages.

    python benchmarks/bench_recorder.py [--quick]

Messages are the simulated tank's 640x480 camera clouds (JSON, ~6.6 MB each) and the small messages of a
mission, written through the recorder's own McapSink (decode + MCAP write, as in `twingrasp record`).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.camera import camera_cloud_message, intrinsics_for, render
from agents.scene import SCENARIOS, build_tank
from schemas import codec, topics
from services.bus import RawSample
from services.recorder import COMPRESSIONS, McapSink, RecordOptions


def samples(n_clouds: int) -> list[RawSample]:
    sc = SCENARIOS["clean"]
    tank = build_tank(sc)
    intr = intrinsics_for("640x480")
    out = []
    for i in range(n_clouds):
        f = render(tank, sc.T_world_camera(), intr, sc.water, seed=i)
        msg = camera_cloud_message(f, "alpha", sc.T_world_camera(), intr, time.time_ns(), i)
        out.append(
            RawSample(
                topics.CAMERA.key("bench", vehicle="alpha"),
                codec.encode(msg),
                codec.encoding_of(msg),
                time.time_ns(),
                None,
            )
        )
    return out


def run(quick: bool) -> None:
    n, repeats = (2, 2) if quick else (6, 5)
    data = samples(n)
    total = sum(len(s.payload) for s in data)
    print(f"{n} camera clouds, {total / 1e6:.1f} MB of JSON per run, {repeats} runs each")
    print(f"{'compression':>11} {'median MB/s':>12} {'p5 MB/s':>9} {'size ratio':>10}")
    rows = {}
    for name in COMPRESSIONS:
        rates, ratio = [], 1.0
        for _ in range(repeats):
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp) / "b.mcap"
                sink = McapSink(RecordOptions(out=out, compression=name), "bench")
                t0 = time.perf_counter()
                for s in data:
                    sink.write(s)
                sink.close()
                rates.append(total / 1e6 / (time.perf_counter() - t0))
                ratio = out.stat().st_size / total
        rows[name] = statistics.median(rates)
        print(f"{name:>11} {rows[name]:>12.0f} {np.percentile(rates, 5):>9.0f} {ratio:>10.3f}")
    print(f"ratio of medians lz4/none {rows['lz4'] / rows['none']:.2f}, zstd/none {rows['zstd'] / rows['none']:.2f}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    run(ap.parse_args().quick)
