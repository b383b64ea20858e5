"""Every benchmark runs in quick mode and prints its table (the speed targets live in benchmarks/RESULTS.md)."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
from benchrun import ROOT, quick

pytestmark = pytest.mark.service  # each runs a benchmark script as a process


def test_assignment():
    lines = quick("assignment").splitlines()
    header = next(i for i, line in enumerate(lines) if "total med" in line and "p95" in line)
    rows = [line.split() for line in lines[header + 1 :] if line.strip()]
    assert {(r[0], r[1]) for r in rows} >= {("50", "2"), ("50", "4"), ("200", "2"), ("200", "4")}
    for r in rows:
        solved, count = r[3].split("/")
        assert solved == count, r  # every synthetic instance is solved to optimality
        assert float(r[4]) > 0


def test_perception():
    lines = quick("perception").splitlines()
    assert any(line.startswith("scenario") and "median ms" in line and "p95 ms" in line for line in lines)
    rows = [line.split() for line in lines if line.startswith(("clean ", "no_pipe "))]
    assert len(rows) == 4
    clean_hsv = next(r for r in rows if r[0] == "clean" and r[2] == "hsv")
    assert clean_hsv[4] == "True" and float(clean_hsv[5]) >= 0.99


def test_planner():
    out = quick("planner")
    assert "accuracy on 12 simulated pipes" in out
    for row in ("fit ", "pca ", "SIMULATED organised table scan", "plan (fit + candidates)", "candidates per plan"):
        assert row in out
    assert "median / p95 / min" in out


def test_accuracy(tmp_path):
    """Render -> segment -> fit and plan on one frame: a plan, and the radius within the 2 mm goal; the rows it
    saved give the same table again without a run."""
    saved = tmp_path / "rows.jsonl"
    out = quick("accuracy", "--jsonl", str(saved), timeout=300)
    row = next(line for line in out.splitlines() if line.startswith("| fast | 640x480 | 2.2 | single |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[5] == "100", row
    assert abs(float(cells[6])) <= 2.0 and float(cells[8]) <= 0.5 and float(cells[9]) <= 3.0, row
    assert "| fast | clean | 100 (1) |" in out
    again = subprocess.run([sys.executable, "benchmarks/bench_accuracy.py", "--table-from", str(saved)],
                           capture_output=True, text=True, timeout=120, cwd=ROOT, check=True).stdout  # fmt: skip
    assert row in again and len(saved.read_text().splitlines()) == out.count(" | 640x480 | 2.2 | single |")


def _table(name: str, rows: tuple[str, ...]) -> list[str]:
    lines = quick(name).splitlines()
    assert lines[0].split()[:3] == ["benchmark", "median", "p95"]
    names = "\n".join(lines[1:])
    for row in rows:
        assert row in names
    return lines


def test_vehicles():
    lines = _table(
        "vehicles", ("fk single", "ik round-trip success", "reach map query", "reach_report 200 candidates, map")
    )
    success = next(line for line in lines if line.startswith("ik round-trip success")).split()[3]
    assert float(success) > 0.0


def test_viz():
    lines = _table(
        "viz", ("to_foxglove PipeCloud 20k points", "to_foxglove GraspCandidates 400", "to_foxglove AgentState")
    )
    assert all(float(line.split()[-4]) > 0 for line in lines[1:])


def test_codec():
    """Both versions timed in one run on the same candidates; the packed message is smaller and decodes faster."""
    lines = _table("codec", ("v1 decode 480, collector on", "v1 decode 480, heap frozen + collector paused"))
    cells = [re.split(r"\s{2,}", line.strip()) for line in lines[1:]]
    medians = {c[0]: float(c[1]) for c in cells}
    assert medians["v2 decode 480, collector on"] < medians["v1 decode 480, collector on"]
    assert medians["v2 message size 480"] < medians["v1 message size 480"]
    assert all(m > 0 for m in medians.values())
    cam = "CameraCloud 640x480: "  # the clouds' wire formats, timed in the same run
    assert medians[cam + "packed size"] < 0.76 * medians[cam + "JSON+base64 size"]
    assert medians[cam + "packed decode, CPU"] < medians[cam + "JSON+base64 decode, CPU"]
    assert "CameraCloud 640x480 one router hop, packed, shm: arrived" in medians


def test_recorder():
    out = quick("recorder", timeout=300)
    for name in ("none", "lz4", "zstd"):
        assert f"\n{name:>11} " in out
    assert "ratio of medians" in out


@pytest.mark.slow
def test_mission():
    out = quick("mission", timeout=400)
    assert "frame -> plan latency over 6 frames" in out
    assert "recording:" in out and "camera frames published" in out


def test_realscans():
    lines = quick("realscans").splitlines()
    assert any(line.startswith("scan") and "map frame fits" in line for line in lines)
    rows = {line.split()[0]: line for line in lines if line.startswith(("sewer400 ", "pcl_jug "))}
    assert set(rows) == {"sewer400", "pcl_jug"}
    for row in rows.values():
        assert "1 / 1" in row, row  # both fit in a map frame as in their sensor frame
