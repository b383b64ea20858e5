"""A service asked to stop stops, even when the bus does not let it go."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest
from procs import ROOT, free_port

pytestmark = pytest.mark.service  # a real Zenoh session on 127.0.0.1, in a child process

_CHILD = textwrap.dedent(
    """
    import sys, time
    from services import runtime
    from services.runtime import Service
    from services.settings import BusSettings

    runtime.BUS_TEARDOWN_TIMEOUT = 0.5
    port = int(sys.argv[1])
    with Service("router", BusSettings("router", (), (f"tcp/127.0.0.1:{port}",), None, "teardown")) as svc:
        if sys.argv[2] == "hang":
            svc._close_bus = lambda: time.sleep(60)  # a session close that never returns
    print("left the service", flush=True)
    """
)


@pytest.mark.parametrize("mode", ["hang", "normal"])
def test_a_stopping_service_exits_even_when_its_bus_teardown_hangs(mode: str):
    t0 = time.monotonic()
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(free_port()), mode], capture_output=True, text=True, cwd=ROOT, timeout=60
    )
    took = time.monotonic() - t0
    if mode == "hang":
        assert out.returncode == 70, out.stderr[-2000:]
        assert "closing the bus session did not finish within 0.5 s" in out.stderr
        assert "left the service" not in out.stdout and took < 30
    else:
        assert out.returncode == 0 and "left the service" in out.stdout, out.stderr[-2000:]
