"""The end-to-end mission benchmark runs (quick mode) and prints its lines."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.service
@pytest.mark.slow
def test_mission_benchmark_quick_runs():
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_mission.py"), "--quick"],
        capture_output=True,
        text=True,
        timeout=400,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "frame -> plan latency over 6 frames" in out.stdout
    assert "recording:" in out.stdout and "camera frames published" in out.stdout
