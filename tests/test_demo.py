"""The README's first command: the demo mission runs end to end as real processes and says how it ended."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from services import mcapfile

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.service, pytest.mark.slow]


def _demo(tmp_path: Path, scenario: str) -> tuple[subprocess.CompletedProcess[str], Path]:
    out = tmp_path / f"{scenario}.mcap"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "services",
            "demo",
            "--scenario",
            scenario,
            "--out",
            str(out),
            "--quiet",
            "--timeout",
            "180",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    return proc, out


def test_demo_clean_mission_grasps_and_records(tmp_path):
    proc, out = _demo(tmp_path, "clean")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "mission clean: grasped" in proc.stdout
    assert "against ground truth" in proc.stdout
    assert "alpha: grasped" in proc.stdout and "beta: grasped" in proc.stdout
    assert out.with_suffix(".png").stat().st_size > 10_000
    info = mcapfile.info(out)
    topics = {c["topic"] for c in info["channels"]}
    assert {"twingrasp/assignment/plan", "twingrasp/alpha/camera/points", "twingrasp/viz/plan"} <= topics
    assert info["metadata"]["twingrasp.mission"]["mission"] == "clean"


def test_demo_short_pipe_ends_infeasible_with_numbers(tmp_path):
    proc, _ = _demo(tmp_path, "short_pipe")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "mission short_pipe: infeasible" in proc.stdout
    assert "why: " in proc.stdout and " m" in proc.stdout.split("why: ", 1)[1]
