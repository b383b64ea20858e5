"""The perception service: camera clouds in, the pipe's cloud out on ``perception/pipe``.

Each vehicle's newest cloud is kept (a slow frame never builds a backlog); a new cloud is fused with the other
vehicles' clouds that are fresh (within ``--fresh`` seconds of it) and segmented. A frame that yields no pipe
publishes a PipeCloud with ``found=false`` and the reason, and the reason shows in the status; a malformed
frame is reported as an error and the next one is processed. Only clouds of the configured vehicles
(``--vehicles``), each on its own vehicle's key, are fused; any other is reported and left out.
"""

from __future__ import annotations

import threading
import time
from dataclasses import replace
from typing import TYPE_CHECKING

from schemas import topics
from schemas.messages import CameraCloud, PipeCloud
from services.perception.config import PerceptionConfig
from services.perception.errors import PerceptionError
from services.perception.pipeline import SelectionMemo, perceive_clouds
from services.perception.service_cli import DEFAULT_MAX_RATE, DEFAULT_VEHICLES
from services.runtime import NewestWorker, Service
from services.settings import BusSettings

if TYPE_CHECKING:
    from services.ros2.bridge import BridgeOptions

NAME = "perception"


class CloudRefused(PerceptionError):
    """A camera cloud that is not fused: an unconfigured vehicle, or a vehicle's name on another's key."""


class PerceptionNode:
    """The state between frames: the newest cloud of each vehicle, fused by a worker at most ``max_rate`` Hz.

    Clouds arriving faster than that (two 10 Hz cameras give 20 clouds a second) are kept as each vehicle's
    newest and fused on the worker's next turn; the ones in between are counted as ``superseded``. Every
    cloud still reaches the recorder: the cap bounds perception's CPU, not what is recorded.
    """

    def __init__(
        self,
        svc: Service,
        config: PerceptionConfig,
        fresh_s: float,
        max_rate: float = DEFAULT_MAX_RATE,
        vehicles: tuple[str, ...] = DEFAULT_VEHICLES,
    ) -> None:
        self.svc = svc
        self.vehicles = frozenset(vehicles)
        self.config = config
        self.fresh_ns = int(fresh_s * 1e9)
        self.latest: dict[str, CameraCloud] = {}
        self.memo = SelectionMemo()  # a cloud fused again with the other vehicle's next one is not re-filtered
        self._lock = threading.Lock()
        self.pub = svc.publisher(topics.PIPE.key(svc.prefix), PipeCloud)
        self.worker: NewestWorker[tuple[str, CameraCloud]] = NewestWorker(
            "perception:fuse", self._fuse_newest, svc.stop_event, 1.0 / max_rate if max_rate > 0 else 0.0
        )
        self._idle = threading.Condition()
        self._busy = False  # a cloud offered and not fused yet, or a fusion running

    def start(self) -> None:
        self.worker.start()

    def close(self) -> None:
        """Stop fusing and wait, before the publisher closes."""
        self.worker.close()

    def on_cloud(self, key: str, cloud: CameraCloud) -> None:
        names = topics.CAMERA.match(key, self.svc.prefix)
        if names is None or names["vehicle"] != cloud.vehicle:
            self.svc.count("clouds_refused")
            raise CloudRefused(
                f"a cloud naming vehicle {cloud.vehicle!r} on {key}: clouds are fused only from their own vehicle's key"
            )
        if cloud.vehicle not in self.vehicles:
            self.svc.count("clouds_refused")
            raise CloudRefused(
                f"a cloud from vehicle {cloud.vehicle!r}, not one of the configured vehicles {sorted(self.vehicles)}: "
                "not fused"
            )
        with self._lock:
            self.latest[cloud.vehicle] = cloud
        with self._idle:
            self._busy = True
        self.worker.offer((key, cloud))
        self.svc.gauge("superseded", self.worker.superseded)

    def wait_idle(self, timeout: float) -> bool:
        """Wait until every cloud offered has been fused (at most ``timeout`` s); whether it is so."""
        with self._idle:
            return self._idle.wait_for(lambda: not self._busy, timeout)

    def _fuse_newest(self, newest: tuple[str, CameraCloud]) -> None:
        key, cloud = newest
        try:
            with self._lock:
                clouds = [c for c in self.latest.values() if abs(cloud.stamp - c.stamp) <= self.fresh_ns]
            self.fuse(key, clouds)
        finally:
            with self._idle:
                self._busy = self.worker.pending
                if not self._busy:
                    self._idle.notify_all()

    def fuse(self, key: str, clouds: list[CameraCloud]) -> None:
        t0 = time.perf_counter()
        try:
            pipe = perceive_clouds(sorted(clouds, key=lambda c: c.vehicle), self.config, self.memo)
        except PerceptionError as exc:
            self.svc.report_error(key, exc)
            self.svc.degrade("last frame malformed")
            return
        self.svc.recover("last frame malformed")
        self.pub.put(pipe)
        self.svc.count("frames")
        self.svc.count("pipes_found" if pipe.found else "no_pipe")
        if pipe.found:
            self.svc.recover("no pipe")
            took = time.perf_counter() - t0
            self.svc.set_detail(f"pipe: {pipe.points.count} points from {', '.join(pipe.sources)} in {took:.3f} s")
        else:
            self.svc.degrade("no pipe")
            self.svc.set_detail(f"no pipe: {pipe.reason}")


def main(settings: BusSettings, config: PerceptionConfig | None = None, fresh_s: float = 1.0,
         max_rate: float = DEFAULT_MAX_RATE, vehicles: tuple[str, ...] = DEFAULT_VEHICLES,
         ros: BridgeOptions | None = None) -> None:  # fmt: skip
    """``ros``: the ROS 2 cameras perception imports itself (``--ros-camera``): each cloud goes to the node,
    then on the bus for the others (not back to this process's own subscription)."""
    with Service(NAME, settings) as svc:
        node = PerceptionNode(svc, config or PerceptionConfig(), fresh_s, max_rate, vehicles)

        def from_ros(cloud: CameraCloud) -> None:
            try:
                node.on_cloud(topics.CAMERA.key(svc.prefix, vehicle=cloud.vehicle), cloud)
            except CloudRefused as exc:
                svc.report_error(f"ros2:{cloud.vehicle}", exc)

        svc.subscribe(topics.CAMERA.wildcard(svc.prefix), CameraCloud, node.on_cloud, per_key=True)
        svc.own(node)  # closed before its publisher: owned later, closed earlier
        if ros is not None:
            from services.ros2.bridge import start

            # the bus copies wait for a quiet moment: their puts would slow the fusion of the very cloud
            start(svc, replace(ros, export=False), deliver=from_ros, quiet=node.wait_idle)  # closed before the node
        node.start()
        svc.run_until_stopped()


if __name__ == "__main__":
    import sys

    from services.app.cli import main as cli_main

    sys.exit(cli_main([NAME, *sys.argv[1:]]))
