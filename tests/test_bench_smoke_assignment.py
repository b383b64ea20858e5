"""The assignment benchmark runs with --quick and prints its table."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_assignment_quick_prints_table():
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_assignment.py"), "--quick"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    header = next(i for i, line in enumerate(lines) if "total med" in line and "p95" in line)
    rows = [line.split() for line in lines[header + 1 :] if line.strip()]
    assert {(r[0], r[1]) for r in rows} >= {("50", "2"), ("50", "4"), ("200", "2"), ("200", "4")}
    for r in rows:
        solved, count = r[3].split("/")
        assert solved == count, r  # every synthetic instance is solved to optimality
        assert float(r[4]) > 0
