"""The recorder benchmark runs (quick mode) and prints its table."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_recorder_benchmark_quick_runs():
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_recorder.py"), "--quick"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr
    for name in ("none", "lz4", "zstd"):
        assert f"\n{name:>11} " in out.stdout
    assert "ratio of medians" in out.stdout
