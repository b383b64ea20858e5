"""Issue 15's benchmarks in quick mode: the seeded fuzz (25 mutated files) and the two-vehicle load with kill -9."""

from __future__ import annotations

import re

import pytest
from benchrun import quick


@pytest.mark.service
def test_fuzz_of_mutated_recordings_has_no_traceback_no_hang_and_bounded_memory():
    out = quick("fuzz_mcap", timeout=300)
    assert "fuzzed 25 mutated MCAP files" in out
    assert "tracebacks: 0" in out and "hangs: 0" in out
    peak = float(re.search(r"peak RSS per run: median \d+ MB, max (\d+) MB", out).group(1))  # type: ignore[union-attr]
    assert peak < 500


@pytest.mark.service
@pytest.mark.slow
def test_recorder_load_run_prints_its_row():
    out = quick("recorder_load", timeout=300)
    row = next(line for line in out.splitlines() if line.split()[:2] == ["packed", "10"])  # wire, rate [Hz]
    published, before, recorded, shed, lost = (int(x) for x in row.split()[2:7])
    assert recorded + shed + lost == before <= published
    assert recorded > 0
