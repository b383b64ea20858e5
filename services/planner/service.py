"""The planner service: ``perception/pipe`` in, ``planner/candidates`` out; the same work on ``planner/plan``.

The stream and the queryable's replies are numbered by the candidates publisher, from one counter: a seq
names one candidate set whichever way it left (the vehicles' reach answers and the plans refer to it).
"""

from __future__ import annotations

import time

from schemas import topics
from schemas.messages import GraspCandidates, PipeCloud, PlanRequest
from services.planner import PlannerConfig, PlannerError, plan
from services.runtime import Service
from services.settings import BusSettings

NAME = "planner"


class PlannerNode:
    def __init__(self, svc: Service, config: PlannerConfig) -> None:
        self.svc = svc
        self.config = config
        self.pub = svc.publisher(topics.CANDIDATES.key(svc.prefix), GraspCandidates)

    def _plan(self, points_msg: PipeCloud | PlanRequest, method: str = "fit") -> GraspCandidates:
        origins = points_msg.ray_origins() if isinstance(points_msg, PipeCloud) else None
        baselines = points_msg.ray_baselines() if isinstance(points_msg, PipeCloud) else None
        result = plan(
            points_msg.points.xyz(),
            self.config,
            method,  # type: ignore[arg-type]
            frame_id=points_msg.frame_id,
            stamp=time.time_ns(),
            pipe_stamp=points_msg.stamp,
            origins=origins,
            baselines=baselines,
        )
        self.svc.count("plans")
        if result.candidates:
            self.svc.recover("no candidates")
            self.svc.set_detail(f"{len(result.candidates)} candidates in {result.seconds:.3f} s")
        else:
            self.svc.degrade("no candidates")
            self.svc.set_detail(f"no candidates: {result.note}")
        return result

    def on_pipe(self, key: str, pipe: PipeCloud) -> None:
        if not pipe.found:
            self.svc.count("skipped_no_pipe")
            return
        try:
            result = self._plan(pipe)
        except (PlannerError, ValueError) as exc:  # ValueError: point sources that name no viewpoint
            self.svc.report_error(key, exc)
            return
        self.pub.put(result)

    def on_request(self, request: PlanRequest) -> GraspCandidates:
        self.svc.count("requests")
        return self.pub.number(self._plan(request, request.method))


def main(settings: BusSettings, config: PlannerConfig | None = None) -> None:
    with Service(NAME, settings) as svc:
        node = PlannerNode(svc, config or PlannerConfig())
        svc.subscribe(topics.PIPE.key(svc.prefix), PipeCloud, node.on_pipe, maxlen=1)
        svc.serve(topics.PLAN_QUERY.key(svc.prefix), PlanRequest, node.on_request)
        svc.run_until_stopped()
