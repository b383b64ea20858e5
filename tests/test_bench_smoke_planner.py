"""The planner benchmark runs in --quick mode and prints its tables."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_planner_quick_prints_its_tables() -> None:
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_planner.py"), "--quick"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
        cwd=ROOT,
    ).stdout
    assert "accuracy on 12 simulated pipes" in out
    for row in ("fit ", "pca ", "SIMULATED organised table scan", "plan (fit + candidates)", "candidates per plan"):
        assert row in out
    assert "median / p95 / min" in out
