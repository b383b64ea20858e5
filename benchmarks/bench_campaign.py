"""Campaign benchmark: grasp success rate over seeded random missions, judged against the simulator's truth.

    python benchmarks/bench_campaign.py [--missions 100] [--seed 0] [--jobs 1] [--out DIR] [--quick]

Runs ``twingrasp campaign --missions N --seed S --jobs J --out DIR`` in-process (no bus) and prints the success
rate on the truth-feasible missions with its 95 % Wilson interval, the outcomes, the grasps attempted on
truth-infeasible missions, the failures by cause and by kind, and the median seconds per mission and the wall
time. ``--quick``: 2 missions. The outputs (campaign.json, campaign.md, failures.png) stay in DIR (default: a
temporary folder, named at the end).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--quick", action="store_true", help="2 missions")
    a = ap.parse_args()
    from services.app.campaign.campaign import run

    n = 2 if a.quick else a.missions
    out = a.out or Path(tempfile.mkdtemp(prefix="twingrasp-campaign-"))
    t0 = time.monotonic()
    rc = run(argparse.Namespace(missions=n, seed=a.seed, jobs=a.jobs, through_bus=0, out=out, json=True))
    wall = time.monotonic() - t0
    doc = json.loads((out / "campaign.json").read_text())
    s = doc["summary"]
    lo, hi = s["wilson95"]
    rate = "-" if s["success_rate"] is None else f"{100 * s['success_rate']:.1f} %"
    print(f"campaign: {n} missions, seed {a.seed}, jobs {a.jobs}")
    print(f"success rate (truth-feasible): {rate} ({s['grasped_of_feasible']}/{s['feasible']}), "
          f"95 % Wilson {100 * lo:.1f}-{100 * hi:.1f} %")  # fmt: skip
    print("outcomes: " + ", ".join(f"{k} {v}" for k, v in s["outcomes"].items()))
    print(f"grasps attempted on truth-infeasible missions: {s['attempted_on_infeasible']}")
    print("failures by cause: " + (", ".join(f"{k} {v}" for k, v in sorted(s["failures_by_cause"].items())) or "none"))
    print("failures by kind: " + (", ".join(f"{k} {v}" for k, v in sorted(s["failures_by_kind"].items())) or "none"))
    for cam in ("fast", "stereo"):
        ms = [m for m in doc["missions"] if m["params"]["camera"] == cam and m["truth"]["feasible"]]
        if ms:
            k = sum(m["outcome"] == "grasped" for m in ms)
            print(f"  {cam} camera: {k}/{len(ms)} feasible missions grasped")
    print(f"median seconds per mission: {s['median_seconds_per_mission']:.1f}; wall {wall:.0f} s")
    print(f"outputs in {out}")
    return rc


if __name__ == "__main__":
    sys.exit(main())
