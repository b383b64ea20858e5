"""Which reach answers the assignment takes (pure: bus answers in, reports and refusals out).

The assignment asks each present vehicle on its own ``<vehicle>/reach`` key. An answer is taken only when it
came on the key that was asked, names the vehicle of that key, answers the candidate set asked about, and is the
only answer for that vehicle: when two processes answer for one vehicle neither is taken (which one is genuine
cannot be told from the bus; on a secured bus the router lets only the vehicle's own identity serve the key).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

from schemas import topics
from schemas.messages import ReachQuery, ReachReport
from services.assignment import AssignmentError
from services.bus import Answer


class ReachRefused(AssignmentError):
    """A reach answer the assignment will not use; the message says why."""


@dataclass(frozen=True)
class Taken:
    reports: list[ReachReport]
    refused: list[str]  # one line per refused answer, with the key and the reason
    failed: list[str]  # error replies and answers that did not decode


def _vehicle_of(key: str, prefix: str) -> str | None:
    names = topics.REACH.match(key, prefix)
    return None if names is None else names["vehicle"]


def take_answers(answers: list[Answer[ReachReport]], query: ReachQuery, prefix: str) -> Taken:
    by_vehicle: dict[str, list[Answer[ReachReport]]] = defaultdict(list)
    refused: list[str] = []
    failed: list[str] = []
    for a in answers:
        if a.message is None:
            failed.append(a.error)
            continue
        asked = _vehicle_of(a.asked, prefix)
        if asked is None:
            refused.append(f"{a.key}: an answer to {a.asked}, which is not a reach key")
            continue
        by_vehicle[asked].append(a)
    reports = []
    for vehicle, got in sorted(by_vehicle.items()):
        if len(got) > 1:
            keys = ", ".join(sorted({a.key for a in got}))
            refused.append(f"{len(got)} answers for vehicle {vehicle} (on {keys}): none taken")
            continue
        a = got[0]
        m = a.message
        assert m is not None
        if a.key != a.asked or _vehicle_of(a.key, prefix) != vehicle:
            refused.append(f"{a.key}: answer to {a.asked} came on another key")
        elif m.vehicle != vehicle:
            refused.append(f"{a.key}: the answer names vehicle {m.vehicle!r}, the key is vehicle {vehicle!r}'s")
        elif m.candidates_seq != query.candidates_seq:
            refused.append(
                f"{a.key}: the answer is for candidates seq {m.candidates_seq}, "
                f"the query was seq {query.candidates_seq}"
            )
        else:
            reports.append(m)
    return Taken(reports, refused, failed)
