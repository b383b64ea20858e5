"""One executor per vehicle: plans and withdrawals interleaved in any order never leave two motions running.

Issue 12: a withdrawal followed at once by a new plan left two executor threads driving the same arm. Here a
motion is a real thread stepping until it is told to stop (as the agent's is); a hypothesis-chosen sequence of
plans (``replace``), withdrawals (``stop``) and waits for a motion to end is run from two threads at once, and
the motions' own record of when they ran must show no overlap.
"""

from __future__ import annotations

import itertools
import threading
import time

from hypothesis import given, settings
from hypothesis import strategies as st

from agents.executor import Executor


class Log:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.running = 0
        self.overlaps = 0
        self.intervals: list[tuple[float, float]] = []

    def motion(self, steps: int):  # type: ignore[no-untyped-def]
        def run(abort: threading.Event) -> None:
            with self.lock:
                self.running += 1
                if self.running > 1:
                    self.overlaps += 1
                t0 = time.perf_counter()
            try:
                for _ in range(steps):
                    if abort.wait(0.0005):
                        return
            finally:
                with self.lock:
                    self.running -= 1
                    self.intervals.append((t0, time.perf_counter()))

        return run


OPS = st.lists(st.tuples(st.sampled_from(["plan", "withdraw", "settle"]), st.integers(1, 20)), max_size=25)


@settings(max_examples=60, deadline=None)
@given(a=OPS, b=OPS)
def test_plans_and_withdrawals_never_overlap(a, b) -> None:
    ex = Executor("test", stop_timeout=5.0)
    log = Log()

    def drive(ops) -> None:  # type: ignore[no-untyped-def]
        for op, n in ops:
            if op == "plan":
                ex.replace(log.motion(n))
            elif op == "withdraw":
                ex.stop()
            else:
                ex.join(1.0)

    other = threading.Thread(target=drive, args=(b,))
    other.start()
    drive(a)
    other.join(30)
    ex.stop()
    assert not ex.busy
    assert log.overlaps == 0
    assert ex.most_running <= 1
    spans = sorted(log.intervals)
    assert all(s1[0] >= s0[1] for s0, s1 in itertools.pairwise(spans)), spans
    assert len(spans) == ex.started == sum(op == "plan" for op, _ in [*a, *b])


def test_stop_waits_for_the_motion() -> None:
    ex = Executor("test")
    ended = threading.Event()
    started = threading.Event()

    def motion(abort: threading.Event) -> None:
        started.set()
        abort.wait(10)
        ended.set()

    ex.replace(motion)
    assert started.wait(5)
    assert ex.stop() is True
    assert ended.is_set()  # stop() returned only after the motion ended
    assert ex.stop() is False
