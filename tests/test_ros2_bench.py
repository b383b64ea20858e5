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
    copied = 0
    for v in ("alpha", "beta"):
        m = re.search(rf"bus copy {v}\s*: (\d+)/(\d+) put on the bus", text)
        assert m and int(m.group(1)) > 0, text
        copied += int(m.group(1))
    # perception --ros-camera put every cloud it imported on the bus (one superseded on import, the import
    # keeping the newest on a loaded machine, is counted there and never imported)
    m = re.search(r"perception status: .*imported (\d+), superseded on import (\d+), bus copies dropped (\d+)", text)
    assert m and copied == int(m.group(1)) and int(m.group(3)) == 0, text
    plans = text.split("  frame -> plan:")[1].split("  frame -> pipe cloud")[0]
    for mode in ("direct", "bridge", "perception"):  # a plan came out of each camera source
        assert re.search(rf"^    {mode}\s+[1-9]\d* frames, median \d+ ms", plans, re.M), text
