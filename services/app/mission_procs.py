"""The processes of one mission on one router: start them, wait until they are ready, stop them in order.

:class:`MissionProcesses` is the one launcher of the demo, the replay regression, the mission tests and the
mission benchmark. It starts (each a :class:`~services.app.process.Process` with its logs in ``logdir``):

- the router, when the harness does not embed one itself (``start_router``);
- the recorder, when the mission is recorded;
- the services (perception, planner, assignment), each with its flags and its service config file;
- the vehicle agents, each with the mission's agent flags.

Readiness is the liveliness token of each started process (``wait_ready``; a process that exits meanwhile
fails it at once, naming the process). ``stop_all`` stops in this order, each group with SIGINT, one bounded
wait and SIGKILL for what is left: the services (assignment first, so that no plan is withdrawn while the
vehicles go), the agents, then the recorder (last of the mission's parts, so it records every message; it may
take longer, to write what it holds), and the router. ``restart`` brings one process back with the flags it was
started with (the tests kill and restart the planner).
"""

from __future__ import annotations

import signal
import subprocess
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from schemas import topics
from schemas.messages import ServiceStatus
from services import bus
from services.app.process import STOP_TIMEOUT, Process, free_port, wait_port
from services.errors import TwingraspError

if TYPE_CHECKING:
    import zenoh

SERVICES = ("perception", "planner", "assignment")
RECORDER = "recorder"
ROUTER = "router"


class LaunchError(TwingraspError):
    """A mission process did not start, or did not become ready in time."""


@dataclass(frozen=True)
class MissionLayout:
    """What a mission starts, and the flags of each part (the bus flags are added by the launcher)."""

    prefix: str
    vehicles: tuple[str, ...] = ("alpha", "beta")
    services: tuple[str, ...] = SERVICES
    service_configs: Mapping[str, Path] = field(default_factory=dict)  # service -> its --<service>-config file
    service_args: Mapping[str, Sequence[str]] = field(default_factory=dict)  # service -> further flags
    agent_args: Sequence[str] = ()  # every agent's flags beyond --name (scenario, camera rate, ...)
    zenoh_configs: Mapping[str, Path] = field(default_factory=dict)  # process name -> its Zenoh --config

    def service_command(self, name: str) -> list[str]:
        args = [name]
        if name in ("perception", "assignment") and self.vehicles:
            args += ["--vehicles", *self.vehicles]
        if name in self.service_configs:
            args += [f"--{name}-config", str(self.service_configs[name])]
        return [*args, *self.service_args.get(name, ())]

    def agent_command(self, vehicle: str) -> list[str]:
        return ["agent", "--name", vehicle, *self.agent_args]


class MissionProcesses:
    """A mission's child processes on the router at ``endpoint`` (see the module docstring)."""

    def __init__(self, layout: MissionLayout, logdir: Path, endpoint: str | None = None) -> None:
        self.layout = layout
        self.logdir = logdir
        self.endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
        self.procs: dict[str, Process] = {}
        self._commands: dict[str, list[str]] = {}  # name -> the command it was started with, for restart

    # ------------------------------------------------------------------------------------------ start

    def _bus_flags(self, name: str) -> list[str]:
        flags = ["--connect", self.endpoint, "--prefix", self.layout.prefix]
        if name in self.layout.zenoh_configs:
            flags += ["--config", str(self.layout.zenoh_configs[name])]
        return flags

    def start(self, name: str, command: list[str]) -> Process:
        """Start ``twingrasp COMMAND`` as ``name`` on the mission's bus."""
        if name in self.procs and self.procs[name].running:
            raise LaunchError(f"{name} is already running (pid {self.procs[name].pid})")
        self._commands[name] = list(command)
        flags = [] if name == ROUTER else self._bus_flags(name)
        self.procs[name] = Process([*command, *flags], self.logdir, name)
        return self.procs[name]

    def start_router(self, timeout: float = 20.0) -> Process:
        """A ``twingrasp router`` process listening on the endpoint (by its Zenoh config when it has one)."""
        if ROUTER in self.layout.zenoh_configs:
            command = ["router", "--config", str(self.layout.zenoh_configs[ROUTER])]
        else:
            command = ["router", "--listen", self.endpoint]
        p = self.start(ROUTER, command)
        try:
            wait_port(int(self.endpoint.rsplit(":", 1)[1]), timeout)
        except TimeoutError as exc:
            raise LaunchError(f"the router did not listen on {self.endpoint}: {exc}; {p.tail()}") from None
        return p

    def start_recorder(self, out: Path, *flags: str) -> Process:
        return self.start(RECORDER, ["record", str(out), *flags])

    def start_service(self, name: str) -> Process:
        return self.start(name, self.layout.service_command(name))

    def start_agent(self, vehicle: str) -> Process:
        return self.start(vehicle, self.layout.agent_command(vehicle))

    def start_services_and_agents(self) -> None:
        for name in self.layout.services:
            self.start_service(name)
        for vehicle in self.layout.vehicles:
            self.start_agent(vehicle)

    def restart(self, name: str) -> Process:
        """Stop ``name`` if it still runs, then start it again with the command it was started with."""
        if name in self.procs:
            self.procs[name].stop()
        return self.start(name, self._commands[name])

    # ------------------------------------------------------------------------------------------ watch

    @property
    def names(self) -> list[str]:
        """The mission's processes that announce themselves (all but the router)."""
        return [n for n in self.procs if n != ROUTER]

    def dead(self) -> list[str]:
        """Processes that have exited (a process killed on purpose and not restarted included)."""
        return [n for n, p in self.procs.items() if not p.running]

    def wait_ready(self, alive: bus.Liveliness, names: Iterable[str] | None = None, timeout: float = 60.0) -> None:
        """Until every one of ``names`` (default: every started process) holds its liveliness token.

        LaunchError when one exits first or ``timeout`` passes, naming them and the logs."""
        want = set(self.names if names is None else names)
        deadline = time.monotonic() + timeout
        while not alive.wait_for(want, min(0.5, max(0.0, deadline - time.monotonic()))):
            exited = [n for n in want if n in self.procs and not self.procs[n].running]
            if exited:
                tails = "; ".join(f"{n} exited {self.procs[n].returncode}: {self.procs[n].tail(500)}" for n in exited)
                raise LaunchError(
                    f"{', '.join(sorted(exited))} exited before it was ready ({tails}); logs in {self.logdir}"
                )
            if time.monotonic() >= deadline:
                missing = sorted(want - alive.alive)
                raise LaunchError(f"{', '.join(missing)} not ready after {timeout:g} s; logs in {self.logdir}")

    def wait_present(self, session: zenoh.Session, timeout: float = 30.0) -> None:
        """Until the assignment's status counts every vehicle of the layout present (``vehicles_present``).

        A token is not presence: the assignment asks a vehicle about reach only once it has heard its state, and
        a vehicle left out of the first query warm-starts its later answers differently (a replay then plans on
        other candidates). LaunchError after ``timeout``, with the count last reported and the logs."""
        want = len(self.layout.vehicles)
        cond = threading.Condition()
        counted: list[int] = []

        def on_status(_key: str, status: ServiceStatus) -> None:
            with cond:
                counted.append(status.counters.get("vehicles_present", -1))
                cond.notify_all()

        key = topics.STATUS.key(self.layout.prefix, service="assignment")
        sub = bus.Subscription(session, key, on_status, model=ServiceStatus)
        try:
            with cond:
                if cond.wait_for(lambda: bool(counted) and counted[-1] >= want, timeout):
                    return
                last = f"{counted[-1]}" if counted else "no status"
        finally:
            sub.close()
        raise LaunchError(
            f"the assignment counted {last} of {want} vehicles ({', '.join(self.layout.vehicles)}) present after "
            f"{timeout:g} s; logs in {self.logdir}"
        )

    # ------------------------------------------------------------------------------------------ stop

    def kill(self, name: str) -> int:
        """SIGKILL ``name`` and wait for it (it stays in the table, dead, until restarted)."""
        return self.procs[name].kill()

    def stop(self, name: str, timeout: float = STOP_TIMEOUT) -> int | None:
        """Stop one process (None when it was never started)."""
        p = self.procs.get(name)
        return None if p is None else p.stop(timeout)

    def stop_group(self, names: Iterable[str], timeout: float = STOP_TIMEOUT) -> dict[str, int]:
        """SIGINT to each at once, one shared deadline, SIGKILL to what is left: their exit codes."""
        group = [self.procs[n] for n in names if n in self.procs]
        for p in group:
            if p.running:
                p.signal(signal.SIGCONT)  # a process held with SIGSTOP would never see the SIGINT
                p.signal(signal.SIGINT)
        deadline = time.monotonic() + timeout
        codes = {}
        for p in group:
            try:
                codes[p.name] = p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                codes[p.name] = p.kill_stuck()
        return codes

    def stop_order(self) -> list[list[str]]:
        """The groups ``stop_all`` stops, first to last."""
        services = [n for n in reversed(self.layout.services) if n in self.procs]
        agents = [v for v in self.layout.vehicles if v in self.procs]
        known = {*services, *agents, RECORDER, ROUTER}
        others = [n for n in self.procs if n not in known]  # anything else a harness started: with the agents
        return [services, [*agents, *others], [RECORDER], [ROUTER]]

    def stop_all(self, timeout: float = STOP_TIMEOUT, recorder_timeout: float = 120.0) -> dict[str, int]:
        """Stop everything in order (see the module docstring): every process's exit code."""
        codes: dict[str, int] = {}
        for group in self.stop_order():
            names = [n for n in group if n in self.procs]
            codes.update(self.stop_group(names, recorder_timeout if names == [RECORDER] else timeout))
        return codes

    def __enter__(self) -> MissionProcesses:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop_all()
