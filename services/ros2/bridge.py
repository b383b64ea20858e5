"""The ROS 2 bridge service: twingrasp's messages out to an rmw_zenoh network, ROS camera clouds in.

Two Zenoh sessions: the service's own on the mission bus, and a client session to the ROS side's router
(rmw_zenohd). Export: every camera cloud, pipe cloud, candidate set, plan and vehicle state is translated
(``convert.Translator``) and put on its rmw_zenoh key with the attachment, each publisher announced by its
liveliness token under the bridge's node token. Import: each ``--camera VEHICLE=TOPIC`` is a subscription on
the topic's key with any type hash; a sample is checked (type hash, attachment, CDR, PointCloud2 layout),
placed in the world by ``--camera-pose`` or by TF, and republished as the vehicle's CameraCloud. A sample
that fails a check is reported (ErrorReport with the numbers, the status' ``ros_rejected``) and dropped; the
bridge keeps serving.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from schemas import codec, topics
from schemas.arrays import PackedPoints
from schemas.geometry import Pose
from schemas.messages import AgentState, CameraCloud, CameraIntrinsics, GraspAssignment, GraspCandidates, PipeCloud
from services import bus
from services.ros2 import fastpath, pointcloud, rostypes, wire
from services.ros2.convert import TF_TOPIC, Translator
from services.ros2.errors import NoCameraPose, Ros2Error
from services.ros2.rosnode import RosNode
from services.ros2.tfbuffer import TfBuffer
from services.runtime import NewestWorker, Service
from services.settings import BusSettings

log = logging.getLogger(__name__)
NAME = "ros2-bridge"
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class BridgeOptions:
    ros: BusSettings = field(default_factory=lambda: BusSettings(mode="client", connect=(DEFAULT_ROUTER,)))
    domain: int = 0
    namespace: str = "/twingrasp"
    node: str = "twingrasp_bridge"
    cameras: tuple[tuple[str, str], ...] = ()  # (vehicle, ROS PointCloud2 topic)
    camera_poses: tuple[tuple[str, Pose], ...] = ()  # (vehicle, fixed T_world_camera, NED)
    tf_topic: str = TF_TOPIC  # where camera frames are looked up when a vehicle has no fixed pose
    hfov_deg: float = 60.0  # nominal horizontal field of view for the intrinsics of imported clouds
    stereo_baselines: tuple[tuple[str, float], ...] = ()  # (vehicle, baseline [m]) of a stereo matcher's clouds
    export: bool = True


@dataclass(frozen=True)
class _Arrived:
    key: str
    payload: bytes
    attachment: bytes | None
    recv_ns: int


def nominal_intrinsics(width: int, height: int, hfov_deg: float) -> CameraIntrinsics:
    """A pinhole model of the cloud's organisation (ROS clouds carry none): perception uses positions only."""
    f = 0.5 * width / float(np.tan(np.deg2rad(hfov_deg) / 2))
    return CameraIntrinsics(width=width, height=height, fx=f, fy=f, cx=(width - 1) / 2, cy=(height - 1) / 2)


class CameraImport:
    """One ROS PointCloud2 topic feeding one vehicle's CameraCloud, newest sample first: handed to the bridge's
    ``deliver`` (perception, when the bridge runs inside it) and then put on the bus (the recorder, viz)."""

    def __init__(self, bridge: Bridge, vehicle: str, topic: str) -> None:
        self.bridge = bridge
        self.vehicle = vehicle
        self.topic = topic
        self.stereo_baseline = dict(bridge.options.stereo_baselines).get(vehicle)  # None: not a matcher's clouds
        svc = bridge.svc
        # with a deliver (perception itself), the bus copy is for the others: not back to this process
        key = topics.CAMERA.key(svc.prefix, vehicle=vehicle)
        self.pub = svc.publisher(key, CameraCloud, remote_only=bridge.deliver is not None)
        self.worker: NewestWorker[_Arrived] = NewestWorker(f"ros2:{vehicle}", self._handle, svc.stop_event)
        self.worker.start()
        ros = bridge.ros
        self._sub = ros.session.declare_subscriber(
            wire.data_wildcard(ros.domain, topic, rostypes.POINTCLOUD2), self._on_sample
        )
        ros.announce_subscription(topic, rostypes.POINTCLOUD2)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        att = sample.attachment
        raw_att = None if att is None else att.to_bytes()
        self.worker.offer(_Arrived(str(sample.key_expr), sample.payload.to_bytes(), raw_att, time.time_ns()))

    def _handle(self, s: _Arrived) -> None:
        svc = self.bridge.svc
        try:
            cloud = self.convert(s)
        except Ros2Error as exc:
            svc.count("ros_rejected")
            svc.report_error(s.key, exc, kind=exc.kind)
            return
        except Exception as exc:  # anything else about one sample is reported too; the next one is handled
            log.exception("%s: converting a cloud failed", NAME)
            svc.count("ros_rejected")
            svc.report_error(s.key, exc)
            return
        deliver, copies = self.bridge.deliver, self.bridge.copies
        if deliver is not None and copies is not None:  # inside another service: to it first, then on the bus
            deliver(cloud)
            copies.offer(self.pub, cloud)
        else:
            self.pub.put(cloud)  # packed: the records' bytes as they are
        svc.count("imported")
        svc.gauge("import_superseded", sum(c.worker.superseded for c in self.bridge.imports))

    def convert(self, s: _Arrived) -> CameraCloud:
        """Check one sample and make it a CameraCloud; a Ros2Error says what is wrong, with numbers."""
        wire.check_type(s.key, rostypes.POINTCLOUD2)
        att = wire.Attachment.decode(s.attachment)
        msg = rostypes.deserialize(memoryview(s.payload), rostypes.POINTCLOUD2)  # a view: the data is not copied
        if fastpath.is_standard(msg):
            points = fastpath.packed_points(msg)
        else:
            arrays = pointcloud.decode(msg)
            points = PackedPoints.from_xyz_rgb(arrays.xyz, arrays.rgb)
        frame = msg.header.frame_id or f"{self.vehicle}/camera"
        pose = self.bridge.camera_pose(self.vehicle, frame)
        if pose is None:
            raise NoCameraPose(
                f"{self.topic}: frame {frame!r} has no pose in 'world' (no --camera-pose for {self.vehicle}; "
                f"TF on {self.bridge.options.tf_topic} knows {len(self.bridge.tf.frames())} frames)"
            )
        stamp = rostypes.ns_of(msg.header.stamp) or att.source_ns or s.recv_ns
        return CameraCloud(
            stamp=stamp,
            vehicle=self.vehicle,
            frame_id=frame,
            intrinsics=nominal_intrinsics(int(msg.width), int(msg.height), self.bridge.options.hfov_deg),
            T_world_camera=pose,
            points=points,
            stereo_baseline=self.stereo_baseline,
        )

    def close(self) -> None:
        self._sub.undeclare()
        self.worker.close()


class BusCopies:
    """Puts the clouds a bridge inside another service imported on the bus, in order, each once that service
    is done with what it was given (``quiet``, at most ``wait`` s) unless more copies are waiting: a 5 MB put
    and its receivers, during the work on the very cloud, slow that work by about 10 ms (benchmarks/RESULTS.md,
    issue 11). At most ``limit`` wait; beyond, the oldest is dropped and counted (``bus_copies_dropped``)."""

    def __init__(self, svc: Service, quiet: Callable[[float], bool] | None, limit: int = 16, wait: float = 0.3):
        self.svc = svc
        self.quiet = quiet
        self.limit = limit
        self.wait = wait
        self._queue: deque[tuple[bus.Publisher[CameraCloud], CameraCloud]] = deque()
        self._cond = threading.Condition()
        self._closing = False
        self._thread = threading.Thread(target=self._run, name="ros2:bus-copies", daemon=True)
        self._thread.start()

    def offer(self, pub: bus.Publisher[CameraCloud], cloud: CameraCloud) -> None:
        with self._cond:
            if len(self._queue) >= self.limit:
                self._queue.popleft()
                self.svc.count("bus_copies_dropped")
            self._queue.append((pub, cloud))
            self._cond.notify_all()

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._queue or self._closing)
                if not self._queue:
                    return
                pub, cloud = self._queue.popleft()
                caught_up = not self._queue and not self._closing
            if caught_up and self.quiet is not None:
                self.quiet(self.wait)
            try:
                pub.put(cloud)
            except Exception as exc:  # a failed put is reported; the next copy is tried
                log.exception("%s: putting an imported cloud on the bus failed", NAME)
                self.svc.report_error(pub.key, exc)

    def close(self) -> None:
        """Put what is waiting, then stop."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        self._thread.join(30.0)


class Bridge:
    """Both directions of the bridge, on a service (the bus) and a ROS node (the ROS session)."""

    def __init__(
        self, svc: Service, ros_session: zenoh.Session, options: BridgeOptions,
        deliver: Callable[[CameraCloud], None] | None = None, quiet: Callable[[float], bool] | None = None,
    ) -> None:  # fmt: skip
        """``deliver``: called with each imported cloud before it is put on the bus (the service the bridge
        runs inside, so the cloud skips a hop); ``quiet(timeout)``: waits until that service is done with
        what it was given (see :class:`BusCopies`)."""
        self.svc = svc
        self.options = options
        self.deliver = deliver
        self.copies = BusCopies(svc, quiet) if deliver is not None else None
        self.ros = RosNode(ros_session, options.domain, options.namespace, options.node)
        self.poses = dict(options.camera_poses)
        self.tf = TfBuffer()
        self._lock = threading.Lock()
        self.translator = Translator(svc.prefix, options.namespace, frozenset(v for v, _ in options.cameras))
        exported = set(self.export_topics())
        for vehicle, topic in options.cameras:
            own = {"/" + wire.topic_chunk(self.translator.topic(v, "camera", "points")) for v, _ in options.cameras}
            if "/" + wire.topic_chunk(topic) in exported | own:
                raise ValueError(f"--camera {vehicle}={topic}: that is a topic the bridge exports (a loop)")
        self._tf_sub = None
        if any(v not in self.poses for v, _ in options.cameras):
            self._tf_sub = ros_session.declare_subscriber(
                wire.data_wildcard(options.domain, options.tf_topic, rostypes.TF_MESSAGE), self._on_tf
            )
            self.ros.announce_subscription(options.tf_topic, rostypes.TF_MESSAGE)
        self.imports = [CameraImport(self, v, t) for v, t in options.cameras]
        if options.export:
            for topic, typename in self.export_topics().items():
                self.ros.publisher(topic, typename)

    def export_topics(self) -> dict[str, str]:
        """The topics declared from the start (per-vehicle ones follow the vehicles)."""
        t = Translator(self.svc.prefix, self.options.namespace)
        return {
            t.topic("perception", "pipe"): rostypes.POINTCLOUD2,
            t.topic("planner", "candidates"): rostypes.POSE_ARRAY,
            t.topic("scene"): rostypes.MARKER_ARRAY,
            TF_TOPIC: rostypes.TF_MESSAGE,
        }

    def subscribe(self) -> None:
        """The bus subscriptions of the export side (after the bridge is owned, so they close first)."""
        if not self.options.export:
            return
        p = self.svc.prefix
        # camera clouds arrive raw; those of imported vehicles (not sent back) are not even copied out of Zenoh
        self._cameras = self.svc.own(bus.Subscription(self.svc.session, topics.CAMERA.wildcard(p), self._on_camera,
                                                      raw=True, per_key=True, accept=self._exports_camera))  # fmt: skip
        self.svc.subscribe(topics.STATE.wildcard(p), AgentState, self.export, per_key=True)
        self.svc.subscribe(topics.PIPE.key(p), PipeCloud, self.export, maxlen=2)
        self.svc.subscribe(topics.CANDIDATES.key(p), GraspCandidates, self.export, maxlen=4)
        self.svc.subscribe(topics.PLAN.key(p), GraspAssignment, self.export)

    def _exports_camera(self, key: str) -> bool:
        names = topics.CAMERA.match(key, self.svc.prefix)
        return names is not None and names["vehicle"] not in self.translator.skip_cameras

    def _on_camera(self, key: str, sample: bus.RawSample) -> None:
        try:
            cloud = codec.decode(sample.payload, CameraCloud, encoding=sample.encoding)
        except codec.DecodeError as exc:
            self.svc.reject(sample, exc)
            return
        self.svc.count("received")
        self.export(key, cloud)
        self.svc.gauge("export_superseded", self._cameras.inbox.dropped)

    def export(self, key: str, message: Any) -> None:
        if isinstance(message, CameraCloud):  # the big one touches no shared state: no lock
            self._send(self.translator.translate(key, message))
            return
        with self._lock:  # translated and sent in one go, so the newest scene is the last one sent
            self._send(self.translator.translate(key, message))

    def _send(self, outs: list[Any]) -> None:
        for out in outs:
            self.ros.publisher(out.topic, out.typename).put(out.message)
            self.svc.count("exported")

    def _on_tf(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            wire.check_type(key, rostypes.TF_MESSAGE)
            wire.Attachment.decode(None if sample.attachment is None else sample.attachment.to_bytes())
            self.tf.add(rostypes.deserialize(sample.payload.to_bytes(), rostypes.TF_MESSAGE))
        except Ros2Error as exc:
            self.svc.count("ros_rejected")
            self.svc.report_error(key, exc, kind=exc.kind)
        except Exception as exc:  # never out of a Zenoh callback: reported, and the next TF message is read
            self.svc.count("ros_rejected")
            self.svc.report_error(key, exc)

    def camera_pose(self, vehicle: str, frame: str) -> Pose | None:
        fixed = self.poses.get(vehicle)
        return fixed if fixed is not None else self.tf.pose(frame)

    def close(self) -> None:
        for imp in self.imports:
            imp.close()
        if self.copies is not None:
            self.copies.close()  # every copy put, before the publishers close
        if self._tf_sub is not None:
            self._tf_sub.undeclare()
        self.ros.close()


def start(
    svc: Service, options: BridgeOptions, deliver: Callable[[CameraCloud], None] | None = None,
    quiet: Callable[[float], bool] | None = None,
) -> Bridge:  # fmt: skip
    """A bridge on its own ROS session, owned by ``svc`` (closed with it, the bridge first)."""
    ros_session = zenoh.open(options.ros.zenoh_config())
    try:
        bridge = Bridge(svc, ros_session, options, deliver, quiet)
    except BaseException:
        ros_session.close()
        raise
    svc.own(_Closing(bridge, ros_session))
    return bridge


def main(settings: BusSettings, options: BridgeOptions) -> None:
    with Service(NAME, settings) as svc:
        bridge = start(svc, options)
        bridge.subscribe()
        svc.set_detail(
            f"ROS domain {options.domain} via {', '.join(options.ros.connect) or 'its config'}; "
            f"importing {', '.join(f'{v}={t}' for v, t in options.cameras) or 'nothing'}"
        )
        svc.run_until_stopped()


class _Closing:
    """Closes the bridge, then its ROS session (the service closes it after the bus subscriptions)."""

    def __init__(self, bridge: Bridge, session: zenoh.Session) -> None:
        self.bridge, self.session = bridge, session

    def close(self) -> None:
        try:
            self.bridge.close()
        finally:
            self.session.close()
