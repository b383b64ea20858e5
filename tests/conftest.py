"""Shared fixtures: a real Zenoh router process on 127.0.0.1, sessions connected to it, CLI processes.

A test that starts a process or opens a Zenoh session (its fixtures included) must be marked ``service``, so
that ``pytest -m "not service and not slow"`` is the quick loop: an unmarked one fails when it tries.
"""

from __future__ import annotations

import contextlib
import subprocess
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from procs import Process, free_port, wait_port

from services import bus
from services.settings import BusSettings


@contextlib.contextmanager
def _refusing_processes_and_sessions(item: pytest.Item) -> Iterator[None]:
    if item.get_closest_marker("service") is not None:
        yield
        return

    def refuse(what: str):  # type: ignore[no-untyped-def]
        def refused(*_args: object, **_kwargs: object) -> None:
            pytest.fail(f"{item.nodeid} {what}: mark it @pytest.mark.service", pytrace=False)

        return refused

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(subprocess.Popen, "__init__", refuse("starts a process"))
        mp.setattr(zenoh, "open", refuse("opens a Zenoh session"))
        yield


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_setup(item: pytest.Item) -> Iterator[None]:
    with _refusing_processes_and_sessions(item):
        yield


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_call(item: pytest.Item) -> Iterator[None]:
    with _refusing_processes_and_sessions(item):
        yield


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The tests that start processes or sessions run one after another on one worker (``--dist loadgroup``),
    beside the in-process tests on the others: two missions of seven processes at once on two cores would
    judge the machine, not the code (their timing bounds were set for one at a time)."""
    for item in items:
        if item.get_closest_marker("service") is not None:
            item.add_marker(pytest.mark.xdist_group("service"))


@pytest.fixture
def prefix() -> str:
    return f"tgtest-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def router(tmp_path: Path) -> Iterator[str]:
    """A `twingrasp router` process; yields its endpoint."""
    port = free_port()
    proc = Process(["router", "--listen", f"tcp/127.0.0.1:{port}"], tmp_path, "router")
    try:
        wait_port(port)
        yield f"tcp/127.0.0.1:{port}"
    finally:
        proc.stop()


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[list[Process]]:
    """Processes started by a test; any still running at the end are killed."""
    started: list[Process] = []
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
