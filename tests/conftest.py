"""Shared fixtures: a real Zenoh router process on 127.0.0.1, sessions connected to it, CLI processes."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from procs import Proc, free_port, wait_port

from services import bus
from services.settings import BusSettings


@pytest.fixture
def prefix() -> str:
    return f"tgtest-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def router(tmp_path: Path) -> Iterator[str]:
    """A `twingrasp router` process; yields its endpoint."""
    port = free_port()
    proc = Proc(["router", "--listen", f"tcp/127.0.0.1:{port}"], tmp_path, "router")
    try:
        wait_port(port)
        yield f"tcp/127.0.0.1:{port}"
    finally:
        proc.stop()


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[list[Proc]]:
    """Processes started by a test; any still running at the end are killed."""
    started: list[Proc] = []
    yield started
    for p in started:
        if p.popen.poll() is None:
            p.popen.kill()
            p.popen.wait()


@pytest.fixture
def session(router: str, prefix: str) -> Iterator[object]:
    s = bus.open_session(BusSettings(connect=(router,), prefix=prefix))
    try:
        yield s
    finally:
        s.close()
