"""The assignment's pure checks: which reach answers it takes, and who counts as present (heartbeat)."""

from __future__ import annotations

from helpers_candidates import pipe_candidates

from agents.reach import reach_report
from agents.vehicle import default_vehicles
from schemas import topics
from schemas.messages import ReachQuery
from services.assignment.answers import take_answers
from services.assignment.heartbeat import VehicleWatch
from services.bus import Answer

P = "p"


def _setup():  # type: ignore[no-untyped-def]
    alpha, beta = default_vehicles()
    cands = pipe_candidates(n_axial=2, end_margin=0.5, angles=(0.0,)).model_copy(update={"seq": 4})
    q = ReachQuery.of(cands)
    return q, reach_report(alpha, q, seq=4), reach_report(beta, q, seq=4)


Q, A, B = _setup()
KA, KB = topics.REACH.key(P, vehicle="alpha"), topics.REACH.key(P, vehicle="beta")


def test_one_answer_per_vehicle_on_its_key_is_taken() -> None:
    t = take_answers([Answer(KA, KA, A), Answer(KB, KB, B)], Q, P)
    assert [r.vehicle for r in t.reports] == ["alpha", "beta"] and not t.refused


def test_an_answer_naming_another_vehicle_is_refused() -> None:
    t = take_answers([Answer(KB, KB, A)], Q, P)  # alpha's answer relayed on beta's key
    assert not t.reports and "names vehicle 'alpha', the key is vehicle 'beta'" in t.refused[0]


def test_a_second_answer_for_a_vehicle_refuses_both() -> None:
    poisoned = A.model_copy(update={"seconds": 0.0})
    t = take_answers([Answer(KA, KA, A), Answer(KA, KA, poisoned), Answer(KB, KB, B)], Q, P)
    assert [r.vehicle for r in t.reports] == ["beta"]
    assert "2 answers for vehicle alpha" in t.refused[0]


def test_an_answer_on_another_key_or_for_other_candidates_is_refused() -> None:
    t = take_answers([Answer(KA, topics.REACH.key(P, vehicle="x"), A)], Q, P)
    assert not t.reports and "came on another key" in t.refused[0]
    t = take_answers([Answer(KA, KA, A.model_copy(update={"candidates_seq": 5}))], Q, P)
    assert not t.reports and "candidates seq 5, the query was seq 4" in t.refused[0]


def test_error_replies_are_failures_not_reports() -> None:
    t = take_answers([Answer(KA, KA, None, "ReachError: boom")], Q, P)
    assert t.failed == ["ReachError: boom"] and not t.reports


def test_heartbeat_needs_token_and_recent_state() -> None:
    w = VehicleWatch(timeout=1.0)
    w.token("beta", True)
    assert w.changes(0.0) == []  # a token alone (a rogue may declare one) is not presence
    w.heard("beta", 0.0)
    assert w.changes(0.1) == [("beta", True)]
    w.heard("beta", 0.5)
    assert w.changes(1.4) == []
    assert w.changes(1.51) == [("beta", False)]  # silent for more than 1 s: lost, token or not
    w.heard("beta", 2.0)
    assert w.changes(2.0) == [("beta", True)]
    w.token("beta", False)
    assert w.changes(2.1) == [("beta", False)]
    assert w.present(2.1) == frozenset()
