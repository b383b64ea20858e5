"""The service runtime's health, without a bus: counters and state change through the service's methods and
are read as one snapshot."""

from __future__ import annotations

import pytest

from services.runtime import Service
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

