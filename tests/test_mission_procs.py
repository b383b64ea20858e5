"""The mission launcher and its process wrapper, with real processes on 127.0.0.1.

A mission's ``[planner]`` table reaches the planner process through the launcher and ``--planner-config``
(the planner's reply quotes the setting); a restarted planner keeps it; ``--perception-config`` and
``--assignment-config`` reach theirs (the pipe's stage notes and the solve reply show the setting); a process
that exits before it is ready fails the wait at once, naming it; one that ignores SIGINT is killed after the
bounded wait; ``stop_all`` stops services, then agents, then the recorder, then the router.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from factories import camera_cloud
from helpers_candidates import pipe_candidates

from schemas import topics
from schemas.arrays import PackedPoints
from schemas.messages import CameraCloud, GraspAssignment, GraspCandidates, PipeCloud, PlanRequest, SolveRequest
from services import bus
from services.app.mission_procs import LaunchError, MissionLayout, MissionProcesses
from services.app.missions import load_mission, service_config_files
from services.app.process import Process
from services.settings import BusSettings
from services.testing.scans import half_visible_pipe

pytestmark = pytest.mark.service


def _plan_note(session: object, prefix: str) -> GraspCandidates:
    scan = half_visible_pipe(0.0375, 2.0, n_points=5000, seed=3)
    request = PlanRequest(points=PackedPoints.from_xyz_rgb(scan.points))
    return bus.request(session, topics.PLAN_QUERY.key(prefix), request, GraspCandidates, timeout=60)  # type: ignore[arg-type]


def test_a_mission_table_reaches_the_planner_and_survives_its_restart(tmp_path: Path, prefix: str):
    mission_file = tmp_path / "m.toml"
    mission_file.write_text('name = "m"\n[planner]\nmin_points = 100000\n')
    configs = service_config_files(load_mission(mission_file), {}, tmp_path)
    assert set(configs) == {"planner"}
    layout = MissionLayout(prefix=prefix, vehicles=(), services=("planner",), service_configs=configs)
    with MissionProcesses(layout, tmp_path) as procs:
        procs.start_router()
        procs.start_services_and_agents()
        assert procs.procs["planner"].args[:3] == ["planner", "--planner-config", str(configs["planner"])]
        with bus.open_session(BusSettings(connect=(procs.endpoint,), prefix=prefix)) as session:
            alive = bus.Liveliness(session, prefix)
            try:
                procs.wait_ready(alive, timeout=60)
                reply = _plan_note(session, prefix)
                assert not reply.candidates and "need at least 100000" in reply.note, reply.note
                old = procs.procs["planner"].pid
                procs.kill("planner")
                assert procs.dead() == ["planner"]
                assert alive.wait_for({"planner"}, 10, present=False)
                procs.restart("planner")
                assert procs.procs["planner"].pid != old
                procs.wait_ready(alive, ["planner"], timeout=60)
                assert "need at least 100000" in _plan_note(session, prefix).note
            finally:
                alive.close()
        codes = procs.stop_all()
    assert codes == {"planner": 0, "router": 0}, codes
    assert "Traceback" not in procs.procs["planner"].stderr


@contextlib.contextmanager
def _one_service(tmp_path: Path, prefix: str, name: str, config: str) -> Iterator[tuple[MissionProcesses, Any]]:
    """Router and one service (its config file holding ``config``) started by the launcher, ready; a session."""
    path = tmp_path / f"{name}.toml"
    path.write_text(config)
    layout = MissionLayout(prefix=prefix, vehicles=(), services=(name,), service_configs={name: path})
    with MissionProcesses(layout, tmp_path) as procs:
        procs.start_router()
        procs.start_services_and_agents()
        with bus.open_session(BusSettings(connect=(procs.endpoint,), prefix=prefix)) as session:
            alive = bus.Liveliness(session, prefix)
            try:
                procs.wait_ready(alive, timeout=60)
            finally:
                alive.close()
            yield procs, session


def test_the_perception_config_flag_reaches_perception(tmp_path: Path, prefix: str):
    got: list[PipeCloud] = []
    cond = threading.Condition()

    def on_pipe(_key: str, m: PipeCloud) -> None:
        with cond:
            got.append(m)
            cond.notify_all()

    with _one_service(tmp_path, prefix, "perception", "[guard]\nmax_points = 1000\n") as (_procs, session):
        sub = bus.Subscription(session, topics.PIPE.key(prefix), on_pipe, model=PipeCloud)
        pub = bus.Publisher(session, topics.CAMERA.key(prefix, vehicle="alpha"), CameraCloud)
        try:
            pub.put(camera_cloud(0, 80, 60).model_copy(update={"stamp": time.time_ns()}))
            with cond:
                assert cond.wait_for(lambda: got, 60), "no pipe message"
        finally:
            pub.close()
            sub.close()
    notes = " ".join(s.note for s in got[0].stages)
    assert "exceed guard.max_points 1000" in notes, notes


def test_the_assignment_config_flag_reaches_the_assignment(tmp_path: Path, prefix: str):
    with _one_service(tmp_path, prefix, "assignment", 'expected_vehicles = ["gamma"]\n') as (_procs, session):
        request = SolveRequest(candidates=pipe_candidates(), reports=())
        reply = bus.request(session, topics.SOLVE_QUERY.key(prefix), request, GraspAssignment, timeout=60)
    assert "gamma" in reply.missing, (reply.status, reply.missing, reply.reasons)


def test_a_process_that_exits_before_it_is_ready_fails_the_wait_naming_it(tmp_path: Path, prefix: str):
    layout = MissionLayout(
        prefix=prefix, vehicles=(), services=("planner",), service_configs={"planner": tmp_path / "missing.toml"}
    )
    with MissionProcesses(layout, tmp_path) as procs:
        procs.start_router()
        procs.start_services_and_agents()
        with bus.open_session(BusSettings(connect=(procs.endpoint,), prefix=prefix)) as session:
            alive = bus.Liveliness(session, prefix)
            t0 = time.monotonic()
            try:
                with pytest.raises(LaunchError, match="planner exited") as info:
                    procs.wait_ready(alive, timeout=120)
            finally:
                alive.close()
    assert time.monotonic() - t0 < 60  # at its exit, not at the deadline
    assert str(tmp_path) in str(info.value)  # where its logs are


def test_the_first_cloud_waits_until_the_assignment_counts_every_vehicle_present(tmp_path: Path, prefix: str):
    """A replay's first cloud once went out while the assignment had not heard one vehicle yet: that vehicle was
    not asked, its warm-started later answers differed, and the replay planned on a neighbouring candidate.
    The launcher's wait holds until the assignment counts the layout's vehicles, and names the count if not."""
    layout = MissionLayout(
        prefix=prefix, vehicles=("alpha", "beta"), services=("assignment",),
        agent_args=["--scenario", "clean", "--camera-rate", "0"],
    )  # fmt: skip
    with MissionProcesses(layout, tmp_path) as procs:
        procs.start_router()
        procs.start_service("assignment")
        procs.start_agent("alpha")
        with bus.open_session(BusSettings(connect=(procs.endpoint,), prefix=prefix)) as session:
            alive = bus.Liveliness(session, prefix)
            try:
                procs.wait_ready(alive, timeout=60)
                with pytest.raises(LaunchError, match=r"counted 1 of 2 vehicles \(alpha, beta\) present"):
                    procs.wait_present(session, timeout=5)
                procs.start_agent("beta")
                procs.wait_present(session, timeout=60)
            finally:
                alive.close()


def test_stop_kills_a_process_that_ignores_sigint_after_the_bounded_wait(tmp_path: Path):
    script = (
        "import signal, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\nprint('ready', flush=True)\ntime.sleep(60)"
    )
    p = Process(["-c", script], tmp_path, "stubborn", module=False)
    deadline = time.monotonic() + 30
    while "ready" not in p.stdout and time.monotonic() < deadline:
        time.sleep(0.05)  # polling a file the child writes, with a deadline
    assert "ready" in p.stdout
    t0 = time.monotonic()
    assert p.stop(timeout=1.0) == -9
    assert p.killed and 1.0 <= time.monotonic() - t0 < 10


_STOPPED_AT = """
import signal, sys, time
def stop(*_):
    print(time.monotonic_ns(), flush=True)
    sys.exit(0)
signal.signal(signal.SIGINT, stop)
print("ready", flush=True)
time.sleep(60)
"""


def test_stop_all_stops_services_then_agents_then_the_recorder_then_the_router(tmp_path: Path):
    procs = MissionProcesses(MissionLayout(prefix="order"), tmp_path)
    names = ("router", "recorder", "perception", "planner", "assignment", "alpha", "beta", "viewer")
    for name in names:
        procs.procs[name] = Process(["-c", _STOPPED_AT], tmp_path, name, module=False)
    try:
        deadline = time.monotonic() + 60
        while not all("ready" in p.stdout for p in procs.procs.values()) and time.monotonic() < deadline:
            time.sleep(0.05)  # polling the files the children write, with a deadline
        assert procs.stop_order() == [
            ["assignment", "planner", "perception"],
            ["alpha", "beta", "viewer"],
            ["recorder"],
            ["router"],
        ]
        assert procs.stop_all(timeout=10) == dict.fromkeys(names, 0)
    finally:
        for p in procs.procs.values():
            p.kill()
    at = {n: int(procs.procs[n].stdout.split()[1]) for n in names}  # when each saw its SIGINT
    services, agents = ("perception", "planner", "assignment"), ("alpha", "beta", "viewer")
    assert max(at[n] for n in services) < min(at[n] for n in agents)
    assert max(at[n] for n in agents) < at["recorder"] < at["router"]


def _serving_router(tmp_path: Path) -> Process:
    """A router process that has said it serves (its main thread waiting to be stopped); the caller kills it."""
    from services.app.process import free_port, wait_port

    port = free_port()
    p = Process(["router", "--listen", f"tcp/127.0.0.1:{port}"], tmp_path, "router")
    try:
        wait_port(port, timeout=60)
        deadline = time.monotonic() + 30
        while "listening" not in p.stdout and time.monotonic() < deadline:
            time.sleep(0.05)  # polling a file the child writes, with a deadline: it prints once it serves
    except BaseException:
        p.kill()
        raise
    return p


def test_a_process_killed_for_not_stopping_leaves_every_thread_s_stack_in_its_stderr(tmp_path: Path):
    """What a stuck service was doing is the first thing its failure needs: before the SIGKILL the harness asks
    a twingrasp process for its threads' stacks (SIGUSR1), which faulthandler writes even from a deadlock."""
    p = _serving_router(tmp_path)
    try:
        assert p.kill_stuck() == -9 and p.killed
    finally:
        p.kill()
    tail = p.tail()
    assert "Current thread 0x" in tail and "Thread 0x" in tail.replace("Current thread 0x", ""), tail  # all threads
    assert "in run_until_stopped" in tail, tail  # where the main thread was: waiting to be stopped


def test_a_service_stops_on_a_sigint_that_lands_on_one_of_its_other_threads(tmp_path: Path):
    """Linux hands a process-directed signal to any of its threads; Python runs the handler in the main thread
    only, and a main thread blocked on a lock with no timeout is woken only by a signal that lands on it. A
    service waiting to be stopped must still stop when the SIGINT lands on a Zenoh or worker thread (the
    intermittent "did not stop within 20 s" of the suite): sent here to one such thread by ``tgkill``."""
    import ctypes

    p = _serving_router(tmp_path)
    try:
        pid = p.popen.pid
        others = sorted(int(t) for t in os.listdir(f"/proc/{pid}/task") if int(t) != pid)
        assert others, "the router has threads besides its main one"
        assert ctypes.CDLL(None, use_errno=True).tgkill(pid, others[-1], signal.SIGINT) == 0
        assert p.wait(10) == 0, p.tail()
    finally:
        p.kill()
