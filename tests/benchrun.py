"""Running a benchmark script in quick mode from a test: one helper for every benchmark smoke test."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def quick(name: str, *args: str, timeout: float = 120) -> str:
    """stdout of ``benchmarks/bench_<name>.py --quick ARGS``; fails the test with its output when it exits non-zero."""
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / f"bench_{name}.py"), *args, "--quick"],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-4000:]
    return out.stdout
