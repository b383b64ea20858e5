"""benchmarks/bench_ros2.py runs in quick mode and prints its tables (its targets live in benchmarks/RESULTS.md)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.service, pytest.mark.slow]


def test_bench_ros2_quick():
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_ros2.py"), "--quick"],
                         capture_output=True, text=True, timeout=600, cwd=ROOT)  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    text = out.stdout
    for row in ("export: JSON decode, convert, CDR", "import: CDR, twingrasp points, JSON", "of this work per second"):
        assert row in text
    for v in ("alpha", "beta", "gamma", "delta"):
        m = re.search(rf"(export|import) {v}\s.*?: (\d+)/(\d+) received", text)
        assert m and int(m.group(2)) > 0, text  # something crossed in each of the four streams
    assert re.search(r"direct \(CameraCloud on the bus\):\s+\d+ plans", text)
    assert re.search(r"bridge \(PointCloud2 on ROS side\):\s+[1-9]\d* plans", text), text
