"""The viz benchmark runs in quick mode and prints its table."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_viz_quick() -> None:
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_viz.py"), "--quick"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
        cwd=ROOT,
    ).stdout
    lines = out.splitlines()
    assert lines[0].split()[:3] == ["benchmark", "median", "p95"]
    names = "\n".join(lines[1:])
    for row in ("to_foxglove PipeCloud 20k points", "to_foxglove GraspCandidates 400", "to_foxglove AgentState"):
        assert row in names
    medians = [float(line.split()[-4]) for line in lines[1:]]
    assert all(m > 0 for m in medians)
