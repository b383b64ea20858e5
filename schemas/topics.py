"""The topic registry: every key expression under the mission prefix and the model it carries.

Keys are templates relative to the prefix; ``{vehicle}`` and ``{service}`` stand for one chunk. Code never
spells a key as a literal: it asks this module.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from schemas.messages import (
    AgentState,
    CameraCloud,
    ErrorReport,
    GraspAssignment,
    GraspCandidates,
    Message,
    PipeCloud,
    PlanRequest,
    ReachQuery,
    ReachReport,
    ServiceStatus,
    SolveRequest,
)
from schemas.prefix import DEFAULT_PREFIX


@dataclass(frozen=True)
class Topic:
    """A publication or queryable key template and its message model(s)."""

    template: str
    model: type[Message]
    doc: str
    request: type[Message] | None = None  # set for queryables: the request payload's model

    @property
    def is_queryable(self) -> bool:
        return self.request is not None

    def key(self, prefix: str = DEFAULT_PREFIX, **names: str) -> str:
        """The concrete key, e.g. ``CAMERA.key('twingrasp', vehicle='alpha')``."""
        for name, value in names.items():
            if not value or "/" in value or any(c in value for c in "*$?#"):
                raise ValueError(f"{name}={value!r} is not a single key chunk")
        return f"{prefix}/{self.template.format(**names)}"

    def wildcard(self, prefix: str = DEFAULT_PREFIX) -> str:
        """A key expression matching the topic for every vehicle/service."""
        return f"{prefix}/" + re.sub(r"\{\w+\}", "*", self.template)

    def match(self, key: str, prefix: str = DEFAULT_PREFIX) -> dict[str, str] | None:
        """The names in ``key`` if it is this topic, else None."""
        pattern = (
            "^" + re.escape(prefix + "/") + re.sub(r"\\\{(\w+)\\\}", r"(?P<\1>[^/]+)", re.escape(self.template)) + "$"
        )
        m = re.match(pattern, key)
        return m.groupdict() if m else None


CAMERA = Topic("{vehicle}/camera/points", CameraCloud, "organised stereo cloud of a vehicle's camera")
STATE = Topic("{vehicle}/state", AgentState, "vehicle pose, arm joints, health, plan progress (10 Hz)")
PIPE = Topic("perception/pipe", PipeCloud, "segmented pipe points with per-stage diagnostics")
CANDIDATES = Topic("planner/candidates", GraspCandidates, "fitted pipe model and 6-DoF grasp candidates")
PLAN = Topic("assignment/plan", GraspAssignment, "the cooperative grasp plan, or why there is none")
STATUS = Topic("{service}/status", ServiceStatus, "service health at 1 Hz")
ERROR = Topic("{service}/error", ErrorReport, "inputs a service rejected, and why")
REACH = Topic("{vehicle}/reach", ReachReport, "queryable: which candidates the vehicle's arms reach", ReachQuery)
PLAN_QUERY = Topic("planner/plan", GraspCandidates, "queryable: plan on a pipe cloud", PlanRequest)
SOLVE_QUERY = Topic("assignment/solve", GraspAssignment, "queryable: solve an assignment", SolveRequest)
REACH_ASKED = Topic("assignment/reach_query", ReachQuery, "every reach query the assignment sent (for the record)")
REACH_ANSWER = Topic(
    "assignment/reach_answer/{vehicle}",
    ReachReport,
    "every reach answer the assignment received, by the vehicle whose key it came on (taken or refused)",
)

PUBLICATIONS: tuple[Topic, ...] = (CAMERA, STATE, PIPE, CANDIDATES, PLAN, STATUS, ERROR, REACH_ASKED, REACH_ANSWER)
QUERYABLES: tuple[Topic, ...] = (REACH, PLAN_QUERY, SOLVE_QUERY)
ALL_TOPICS: tuple[Topic, ...] = PUBLICATIONS + QUERYABLES


def alive_key(prefix: str, name: str) -> str:
    """Liveliness token key of a vehicle or service."""
    return f"{prefix}/{name}/alive"


def alive_wildcard(prefix: str) -> str:
    """A key expression matching the liveliness token of every vehicle and service of the mission."""
    return f"{prefix}/*/alive"


def alive_name(key: str, prefix: str) -> str | None:
    """The vehicle or service whose liveliness token ``key`` is, or None when it is not one."""
    m = re.fullmatch(re.escape(prefix) + r"/([^/]+)/alive", key)
    return m.group(1) if m else None


def mission_wildcard(prefix: str) -> str:
    """A key expression matching every key of the mission (what the recorder records by default)."""
    return f"{prefix}/**"


def topic_for_key(key: str, prefix: str = DEFAULT_PREFIX) -> Topic | None:
    """The publication topic a concrete key belongs to, or None."""
    for topic in PUBLICATIONS:
        if topic.match(key, prefix) is not None:
            return topic
    return None
