"""The perception service: camera clouds in, the pipe's cloud out on ``perception/pipe``.

Each vehicle's newest cloud is kept (a slow frame never builds a backlog); a new cloud is fused with the other
vehicles' clouds that are fresh (within ``--fresh`` seconds of it) and segmented. A frame that yields no pipe
publishes a PipeCloud with ``found=false`` and the reason, and the reason shows in the status; a malformed
frame is reported as an error and the next one is processed.
"""

from __future__ import annotations

import argparse
import threading
import time
from pathlib import Path

from schemas import topics
from schemas.messages import CameraCloud, PipeCloud
from services.perception.config import PerceptionConfig, load_config
from services.perception.errors import PerceptionError
from services.perception.pipeline import SelectionMemo, perceive_clouds
from services.runtime import Service
from services.settings import BusSettings, add_bus_arguments, settings_from_args

NAME = "perception"


class PerceptionNode:
    """The state between frames: the newest cloud of each vehicle."""

    def __init__(self, svc: Service, config: PerceptionConfig, fresh_s: float) -> None:
        self.svc = svc
        self.config = config
        self.fresh_ns = int(fresh_s * 1e9)
        self.latest: dict[str, CameraCloud] = {}
        self.memo = SelectionMemo()  # a cloud fused again with the other vehicle's next one is not re-filtered
        self.seq = 0
        self._lock = threading.Lock()
        self.pub = svc.publisher(topics.PIPE.key(svc.prefix), PipeCloud)

    def on_cloud(self, key: str, cloud: CameraCloud) -> None:
        with self._lock:
            self.latest[cloud.vehicle] = cloud
            clouds = [c for c in self.latest.values() if abs(cloud.stamp - c.stamp) <= self.fresh_ns]
        t0 = time.perf_counter()
        try:
            pipe = perceive_clouds(sorted(clouds, key=lambda c: c.vehicle), self.config, self.memo)
        except PerceptionError as exc:
            self.svc.report_error(key, exc)
            self.svc.degraded_reasons.add("last frame malformed")
            return
        self.svc.degraded_reasons.discard("last frame malformed")
        pipe = pipe.model_copy(update={"seq": self.seq})
        self.seq += 1
        self.pub.put(pipe)
        self.svc.counters["frames"] += 1
        self.svc.counters["pipes_found" if pipe.found else "no_pipe"] += 1
        self.svc.detail = (
            f"pipe: {pipe.points.count} points from {', '.join(pipe.sources)} in {time.perf_counter() - t0:.3f} s"
            if pipe.found
            else f"no pipe: {pipe.reason}"
        )
        if pipe.found:
            self.svc.degraded_reasons.discard("no pipe")
        else:
            self.svc.degraded_reasons.add("no pipe")


def main(settings: BusSettings, config: PerceptionConfig | None = None, fresh_s: float = 1.0) -> None:
    with Service(NAME, settings) as svc:
        node = PerceptionNode(svc, config or PerceptionConfig(), fresh_s)
        svc.subscribe(topics.CAMERA.wildcard(svc.prefix), CameraCloud, node.on_cloud, per_key=True)
        svc.run_until_stopped()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--perception-config", type=Path, help="perception config (TOML or JSON)")
    p.add_argument("--fresh", type=float, default=1.0, help="fuse clouds whose stamps are this close [s]")
    add_bus_arguments(p)


def run(args: argparse.Namespace) -> int:
    config = load_config(args.perception_config) if args.perception_config else PerceptionConfig()
    main(settings_from_args(args), config, args.fresh)
    return 0


if __name__ == "__main__":
    import sys

    from services.cli import main as cli_main

    sys.exit(cli_main([NAME, *sys.argv[1:]]))
