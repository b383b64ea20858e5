"""benchmarks/bench_ros2.py runs in quick mode and prints its tables (its targets live in benchmarks/RESULTS.md)."""

from __future__ import annotations

import re

import pytest
from benchrun import quick

pytestmark = [pytest.mark.service, pytest.mark.slow]


def test_bench_ros2_quick():
    text = quick("ros2", timeout=600)
    for row in ("export: packed decode, convert, CDR", "import: CDR, twingrasp points, packed",
                "of this work per second"):  # fmt: skip
        assert row in text
    for v in ("alpha", "beta", "gamma", "delta"):
        m = re.search(rf"(export|import) {v}\s.*?: (\d+)/(\d+) received", text)
        assert m and int(m.group(2)) > 0, text  # something crossed in each of the four streams
    assert re.search(r"direct \(CameraCloud on the bus\):\s+\d+ plans", text)
    assert re.search(r"bridge \(PointCloud2 on ROS side\):\s+[1-9]\d* plans", text), text
