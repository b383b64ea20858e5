"""One child process: a ``twingrasp`` command (``python -m services ...``) or a Python script, its output in files.

Every harness that starts processes (the mission launcher, the tests, the benchmarks) uses :class:`Process`: it
captures stdout and stderr to ``<logdir>/<name>.out`` and ``.err``, runs the same code as its parent (the
parent's source tree is put first on the child's ``PYTHONPATH``), and stops with SIGINT, a bounded wait and
SIGKILL as the last resort.
"""

from __future__ import annotations

import faulthandler
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

CODE_ROOT = Path(__file__).resolve().parents[2]  # the tree holding schemas/, services/, agents/
STOP_TIMEOUT = 20.0  # seconds a process may take to stop after SIGINT before it is killed


def free_port() -> int:
    """A TCP port of 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_port(port: int, timeout: float = 20.0) -> None:
    """Block until something accepts TCP connections on 127.0.0.1:``port`` (TimeoutError after ``timeout``)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.05)  # polling a port with a deadline: there is nothing to wait on
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port} after {timeout} s")


DUMP_SIGNAL = signal.SIGUSR1  # a twingrasp process prints every thread's stack to stderr on it
DUMP_WAIT = 1.0  # [s] given to a stuck process to write its stacks before it is killed


def dump_stacks_on_signal() -> None:
    """Print every thread's Python stack to stderr on DUMP_SIGNAL, even when the process is deadlocked (the
    handler is faulthandler's, in C, needing neither the GIL nor the main thread). Written to the process's
    own stderr, not to what ``sys.stderr`` may have been replaced with (a test capturing it); skipped where
    there is no such file."""
    err = sys.__stderr__
    if err is None:
        return
    try:
        faulthandler.register(DUMP_SIGNAL, file=err, all_threads=True)
    except (OSError, ValueError):  # io.UnsupportedOperation among them: no file descriptor behind it
        return


def pass_on_sigint() -> None:
    """Make SIGINT interrupt this process and the children it starts, even if it was started ignoring SIGINT.

    A non-interactive shell starts background commands (``cmd &``, CI runners, nohup'd scripts) with SIGINT
    ignored, and children inherit an ignored signal across exec. A twingrasp service installs its own handler
    only once it is up, so a SIGINT sent while it starts would be lost and the process would run on until killed.
    With Python's KeyboardInterrupt handler installed here instead, every child starts with SIGINT at its
    default action (a handler, unlike an ignored signal, does not survive exec).
    """
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def _child_env() -> dict[str, str]:
    path = os.environ.get("PYTHONPATH", "")
    return {
        **os.environ,
        "PYTHONUNBUFFERED": "1",
        "PYTHONPATH": os.pathsep.join(p for p in (str(CODE_ROOT), path) if p),
    }


class Process:
    """A child process with its stdout and stderr captured to ``<logdir>/<name>.out`` and ``.err``.

    ``args`` are the arguments of ``python -m services`` (a twingrasp command) or, with ``module=False``, of
    ``python`` (a script and its arguments).
    """

    def __init__(self, args: list[str], logdir: Path, name: str, *, module: bool = True) -> None:
        self.name = name
        self.args = list(args)
        self.out_path = logdir / f"{name}.out"
        self.err_path = logdir / f"{name}.err"
        self.killed = False  # stopped by SIGKILL because it did not stop in time
        self.module = module
        pass_on_sigint()  # else a child started from a background shell ignores SIGINT until it is up
        cmd = [sys.executable, "-m", "services", *args] if module else [sys.executable, *args]
        with open(self.out_path, "wb") as out, open(self.err_path, "wb") as err:  # the child keeps its copies
            self.popen = subprocess.Popen(cmd, env=_child_env(), stdout=out, stderr=err)

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def running(self) -> bool:
        return self.popen.poll() is None

    @property
    def returncode(self) -> int | None:
        return self.popen.poll()

    def signal(self, sig: int) -> None:
        """Send ``sig`` if the process still runs."""
        if self.popen.poll() is None:
            self.popen.send_signal(sig)

    def wait(self, timeout: float | None = 60.0) -> int:
        """The exit code; ``subprocess.TimeoutExpired`` if it still runs after ``timeout`` seconds."""
        return self.popen.wait(timeout)

    def kill(self) -> int:
        """SIGKILL, then wait for it: the exit code (``-9`` unless it had already exited)."""
        self.signal(signal.SIGKILL)
        return self.popen.wait()

    def stop(self, timeout: float = STOP_TIMEOUT) -> int:
        """SIGINT and wait up to ``timeout`` seconds; SIGKILL if it has not exited by then. The exit code."""
        self.signal(signal.SIGINT)
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            return self.kill_stuck()

    def kill_stuck(self) -> int:
        """A process that did not stop in time: a twingrasp one is first asked for its threads' stacks (SIGUSR1,
        see ``dump_stacks_on_signal``), which land at the end of its stderr, then SIGKILL. The exit code."""
        self.killed = True
        if self.module and self.popen.poll() is None:
            self.signal(DUMP_SIGNAL)
            time.sleep(DUMP_WAIT)  # the dump is written by the child's own C-level handler; no reply to wait for
        return self.kill()

    @property
    def stdout(self) -> str:
        return self.out_path.read_text(errors="replace")

    @property
    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")

    def tail(self, n: int = 8000) -> str:
        """The end of its stderr, for an error message."""
        return self.stderr[-n:]

    def __repr__(self) -> str:
        state = "running" if self.running else f"exited {self.returncode}"
        return f"Process({self.name!r}, pid {self.pid}, {state})"
