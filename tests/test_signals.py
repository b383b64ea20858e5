"""Stopping a twingrasp process with SIGINT works from its first instant, also when it was started ignoring SIGINT.

A non-interactive shell starts background commands (``cmd &``, nohup, CI runners) with SIGINT ignored, and a
child inherits that. A service installs its own SIGINT handler only once it is up, so a SIGINT sent before that
(a test or a launcher that stops a process right after starting it) used to be lost, and the process ran on
until it was killed.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from services.app.process import CODE_ROOT, free_port

pytestmark = pytest.mark.service


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _ignores_sigint(pid: int) -> bool:
    """Whether SIGINT is in the process's ignored set (/proc/PID/status SigIgn)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigIgn:"):
            return bool(int(line.split()[1], 16) & (1 << (signal.SIGINT - 1)))
    raise AssertionError(f"/proc/{pid}/status has no SigIgn line")


def test_a_router_started_with_sigint_ignored_stops_on_an_early_sigint() -> None:
    port = free_port()
    popen = subprocess.Popen(
        [sys.executable, "-m", "services", "router", "--listen", f"tcp/127.0.0.1:{port}"],
        cwd=CODE_ROOT,
        preexec_fn=_ignore_sigint,  # what `cmd &` in a non-interactive shell does to its children
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 30.0
        while _ignores_sigint(popen.pid) and popen.poll() is None and time.monotonic() < deadline:
            time.sleep(0.002)  # until the command has taken SIGINT back
        with socket.socket() as probe:  # ... before its service is up (a service takes it back once up)
            assert probe.connect_ex(("127.0.0.1", port)) != 0, "SIGINT was ignored until the router was up"
        popen.send_signal(signal.SIGINT)
        try:
            code = popen.wait(10.0)
        except subprocess.TimeoutExpired:
            pytest.fail("the router ignored a SIGINT sent while it was starting")
        assert code in (0, 130, -signal.SIGINT), code  # stopped, cleanly or by the signal itself
    finally:
        if popen.poll() is None:
            popen.kill()
            popen.wait()


LAUNCHER = """
import sys, time
from pathlib import Path
from services.app.process import Process
proc = Process(["router", "--listen", "tcp/127.0.0.1:" + sys.argv[1]], Path(sys.argv[2]), "router")
t0 = time.monotonic()
code = proc.stop(timeout=10.0)  # at once: the child is still starting
print(code, proc.killed, round(time.monotonic() - t0, 2))
"""


def test_a_launcher_started_with_sigint_ignored_stops_its_child_at_once(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-c", LAUNCHER, str(free_port()), str(tmp_path)],
        cwd=CODE_ROOT,
        preexec_fn=_ignore_sigint,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    _, killed, seconds = out.stdout.split()
    assert killed == "False", f"the child ignored SIGINT and was killed after {seconds} s"
