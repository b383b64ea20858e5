"""Helpers for service-level tests: free ports, subprocesses of the CLI, waiting with deadlines."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from services import bus

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_port(port: int, timeout: float = 20.0) -> None:
    """Block until something accepts TCP connections on the port (deadline, no fixed sleep)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout} s")


class Proc:
    """A twingrasp (or python) subprocess with its output captured to files."""

    def __init__(self, args: list[str], tmp: Path, name: str, *, module: bool = True) -> None:
        self.name = name
        self.out_path = tmp / f"{name}.out"
        self.err_path = tmp / f"{name}.err"
        cmd = [sys.executable, "-m", "services", *args] if module else [sys.executable, *args]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        with open(self.out_path, "wb") as out, open(self.err_path, "wb") as err:
            self.popen = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=out, stderr=err)  # the child keeps its copies

    def signal(self, sig: int) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)

    def stop(self, timeout: float = 20.0) -> int:
        """SIGINT, then wait; SIGKILL if it does not finish in time."""
        self.signal(signal.SIGINT)
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait()
            raise

    def wait(self, timeout: float = 60.0) -> int:
        return self.popen.wait(timeout)

    @property
    def stdout(self) -> str:
        return self.out_path.read_text(errors="replace")

    @property
    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")


def start(procs: list[Proc], tmp: Path, name: str, args: list[str], *, module: bool = True) -> Proc:
    p = Proc(args, tmp, name, module=module)
    procs.append(p)
    return p


def wait_alive(session: object, prefix: str, *names: str, timeout: float = 30.0) -> None:
    """Block until every name holds its liveliness token."""
    alive = bus.Liveliness(session, prefix)  # type: ignore[arg-type]
    try:
        assert alive.wait_for(set(names), timeout), f"{set(names) - alive.alive} not alive after {timeout} s"
    finally:
        alive.close()
