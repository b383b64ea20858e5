"""The vehicle-model benchmark runs in quick mode and prints its table."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_vehicles_quick() -> None:
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_vehicles.py"), "--quick"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
        cwd=ROOT,
    ).stdout
    lines = out.splitlines()
    assert lines[0].split()[:3] == ["benchmark", "median", "p95"]
    names = "\n".join(lines[1:])
    for row in ("fk single", "ik round-trip success", "reach map query", "reach_report 200 candidates, map"):
        assert row in names
    success = next(line for line in lines if line.startswith("ik round-trip success")).split()[3]
    assert float(success) > 0.0
