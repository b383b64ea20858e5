"""The service runtime without a bus: its health (counters and state change through the service's methods and
are read as one snapshot) and the newest-item worker."""

from __future__ import annotations

import itertools
import threading
import time

import pytest

from services.runtime import NewestWorker, Service
from services.settings import BusSettings


def _svc() -> Service:
    return Service("probe", BusSettings())  # not entered: no session is opened


def test_count_adds_and_gauge_sets():
    svc = _svc()
    svc.count("frames")
    svc.count("frames", 4)
    svc.gauge("backlog", 7)
    svc.gauge("backlog", 3)
    svc.gauges({"motions": 2, "most_motions_at_once": 1})
    c = svc.health().counters
    assert (c["frames"], c["backlog"], c["motions"], c["most_motions_at_once"]) == (5, 3, 2, 1)
    assert c["never_counted"] == 0


def test_degrade_until_recovered_and_the_detail():
    svc = _svc()
    svc.set_detail("12 candidates in 0.010 s")
    svc.degrade("no pipe")
    svc.degrade("vehicle beta missing")
    svc.degrade("no pipe")  # a reason is held once
    assert svc.health().degraded == {"no pipe", "vehicle beta missing"}
    svc.recover("no pipe")
    svc.recover("never degraded for this")
    h = svc.health()
    assert h.degraded == {"vehicle beta missing"} and h.detail == "12 candidates in 0.010 s"
    svc.recover("vehicle beta missing")
    assert not svc.health().degraded


def test_a_snapshot_is_a_copy_that_cannot_be_written():
    svc = _svc()
    svc.count("plans")
    snap = svc.health()
    svc.count("plans")
    svc.degrade("no candidates")
    assert snap.counters["plans"] == 1 and not snap.degraded  # taken before the changes
    with pytest.raises(TypeError):
        snap.counters["plans"] += 1  # type: ignore[index]
    assert svc.health().counters["plans"] == 2



def test_newest_worker_skips_to_the_newest_item():
    """Items offered while the worker is busy replace each other: it does the newest next, nothing twice."""
    stop = threading.Event()
    busy, release = threading.Event(), threading.Event()
    cond = threading.Condition()
    done: list[int] = []

    def work(i: int) -> None:
        with cond:
            done.append(i)
            cond.notify_all()
        busy.set()
        release.wait(10)

    w: NewestWorker[int] = NewestWorker("test", work, stop)
    w.start()
    w.offer(0)
    assert busy.wait(10)
    for i in range(1, 30):  # all while 0 is in hand
        w.offer(i)
    release.set()
    with cond:
        assert cond.wait_for(lambda: done[-1] == 29, 10)
    assert done == [0, 29] and w.superseded == 28
    w.kick()  # again on the last item
    with cond:
        assert cond.wait_for(lambda: len(done) == 3, 10)
    assert done == [0, 29, 29]
    stop.set()
    w.close()


def test_newest_worker_starts_at_most_once_per_min_interval():
    stop = threading.Event()
    cond = threading.Condition()
    starts: list[float] = []

    def work(_i: int) -> None:
        with cond:
            starts.append(time.monotonic())
            cond.notify_all()

    w: NewestWorker[int] = NewestWorker("test", work, stop, min_interval=0.1)
    w.start()
    for i in range(5):  # each offered once the one before has started: none is skipped, each waits its turn
        w.offer(i)
        with cond:
            assert cond.wait_for(lambda n=i: len(starts) == n + 1, 10)
    assert w.superseded == 0
    gaps = [b - a for a, b in itertools.pairwise(starts)]
    assert all(g >= 0.1 - 0.005 for g in gaps), gaps  # a lower bound: a slow machine only widens the gaps
    stop.set()
    w.close()
