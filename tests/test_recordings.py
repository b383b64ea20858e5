"""Guard: every sample recording is described, small, and replays through today's services to the same plan."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from services import mcapfile

ROOT = Path(__file__).resolve().parents[1]
RECORDINGS = sorted((ROOT / "recordings").glob("*.mcap"))


def test_recordings_are_described_and_small():
    assert RECORDINGS, "recordings/ holds no sample mission"
    readme = (ROOT / "recordings" / "README.md").read_text()
    for path in RECORDINGS:
        assert f"`{path.name}`" in readme, f"{path.name} is not described in recordings/README.md"
        info = mcapfile.info(path)
        assert info["metadata"]["twingrasp.mission"]["mission"]
    assert sum(p.stat().st_size for p in RECORDINGS) < 20e6


@pytest.mark.service
@pytest.mark.slow
@pytest.mark.parametrize("path", RECORDINGS, ids=[p.stem for p in RECORDINGS])
def test_recording_replays_through_services_to_the_same_plan(path: Path, tmp_path: Path):
    """Without --workdir the services' logs go to a temporary folder, removed after a passing run: nothing is
    written next to the recording (it used to leave a ``.regression`` folder inside ``recordings/``)."""
    here, scratch = tmp_path / "here", tmp_path / "tmp"
    here.mkdir()
    scratch.mkdir()
    copy = here / path.name
    shutil.copyfile(path, copy)
    out = subprocess.run(
        [sys.executable, "-m", "services", "replay", str(copy), "--through-services", "--quiet"],
        cwd=ROOT,
        env={**os.environ, "TMPDIR": str(scratch)},
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "same plan as the recording" in out.stdout
    assert "compared status, reasons, per arm candidate, grasp and pre-grasp poses" in out.stdout
    assert [p.name for p in here.iterdir()] == [path.name]
    assert list(scratch.iterdir()) == []
