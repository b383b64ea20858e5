"""The perception benchmark runs in quick mode and prints its table."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_perception_quick_prints_its_table():
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_perception.py"), "--quick"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
        cwd=ROOT,
    ).stdout
    lines = out.splitlines()
    assert any(line.startswith("scenario") and "median ms" in line and "p95 ms" in line for line in lines)
    rows = [line.split() for line in lines if line.startswith(("clean ", "no_pipe "))]
    assert len(rows) == 4
    clean_hsv = next(r for r in rows if r[0] == "clean" and r[2] == "hsv")
    assert clean_hsv[4] == "True" and float(clean_hsv[5]) >= 0.99
