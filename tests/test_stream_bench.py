"""The stream benchmark in quick mode, against this very checkout as its own baseline."""

from __future__ import annotations

import re

import pytest
from benchrun import ROOT, quick

pytestmark = [pytest.mark.service, pytest.mark.slow]  # runs the benchmark as processes


def test_stream_benchmark_measures_this_code_and_a_baseline_the_same_way():
    out = quick("stream", "--baseline", str(ROOT), timeout=600)
    rows = [line for line in out.splitlines() if line.startswith(str(ROOT)[-32:])]
    assert len(rows) == 2, out
    for row in rows:
        fields = row.split()
        tracked, radius = fields[-2], float(fields[-1])
        assert int(tracked) >= 1 and abs(radius - 37.5) < 2.0, row  # the clean tank's 75 mm pipe, tracked
    ratios = [float(m) for m in re.findall(r"ratio of medians (\d+\.\d+)", out)]
    assert len(ratios) == 2 and all(r > 0 for r in ratios), out
