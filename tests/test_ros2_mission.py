"""Service level, real processes: ROS 2 camera clouds drive a whole plan.

The vehicles' agents run without their simulated cameras; instead this test, as a ROS 2 camera driver would,
publishes each vehicle's 640x480 frame as a sensor_msgs/PointCloud2 the rmw_zenoh way, in two different
layouts (alpha: float64 xyz, separate r/g/b, big endian, organised with row padding; beta: float32 xyz, packed
rgb, little endian, unorganised). The bridge imports them (alpha's pose fixed, beta's from TF rooted in
``world_enu``); perception, planner and assignment make a plan from them, and the plan comes back to the ROS
side as PoseStamped grasps.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
from procs import Process, wait_alive
from ros2_peer import RosPeer, close_all, decode_independently, pointcloud2, two_routers, with_stamp

from schemas import topics
from schemas.messages import AssignmentStatus, CameraCloud, GraspAssignment, PipeCloud, ServiceStatus
from services import bus
from services.ros2 import rostypes
from services.ros2.tfbuffer import T_ENU_NED
from services.settings import BusSettings

pytestmark = [pytest.mark.service, pytest.mark.slow]

PREFIX = "rosmission"


def render_frames() -> dict[str, CameraCloud]:
    from agents.missions import load_tank
    from agents.process import SimCamera, station_in_tank
    from agents.vehicle import default_vehicles

    cam = SimCamera(load_tank("clean"), "640x480", 0)
    out = {}
    for v in default_vehicles():
        v = station_in_tank(v, cam.pipe_centre)
        out[v.name] = cam.frame(v.T_world_vehicle, v.name, 0, 0)
    return out


def _pose_text(c: CameraCloud) -> str:
    p, q = c.T_world_camera.position, c.T_world_camera.orientation
    return ",".join(repr(v) for v in (p.x, p.y, p.z, q.x, q.y, q.z, q.w))


def _tf_enu(c: CameraCloud, child: str) -> bytes:
    """TF world_enu -> child for beta's camera (a ROS side that knows only its z-up frame)."""
    from schemas.geometry import Pose

    T = Pose.of_matrix(T_ENU_NED @ c.T_world_camera.to_matrix())
    M = rostypes.msg
    t = M("geometry_msgs/msg/TransformStamped")(
        header=rostypes.header(0, "world_enu"),
        child_frame_id=child,
        transform=M("geometry_msgs/msg/Transform")(
            translation=M("geometry_msgs/msg/Vector3")(x=T.position.x, y=T.position.y, z=T.position.z),
            rotation=M("geometry_msgs/msg/Quaternion")(
                x=T.orientation.x, y=T.orientation.y, z=T.orientation.z, w=T.orientation.w
            ),
        ),
    )
    return rostypes.serialize(M(rostypes.TF_MESSAGE)(transforms=[t]), rostypes.TF_MESSAGE)


def test_ros2_clouds_drive_a_whole_plan_and_the_plan_goes_back_to_ros(tmp_path: Path):
    frames = render_frames()
    procs, endpoint, ros_endpoint = two_routers(tmp_path)
    session = bus.open_session(BusSettings(connect=(endpoint,), prefix=PREFIX))
    ros = RosPeer(ros_endpoint)
    cond = threading.Condition()
    plans: list[GraspAssignment] = []
    pipes: list[PipeCloud] = []
    clouds: dict[str, CameraCloud] = {}

    def on(_key: str, m: object) -> None:
        with cond:
            if isinstance(m, GraspAssignment):
                plans.append(m)
            elif isinstance(m, PipeCloud):
                pipes.append(m)
            elif isinstance(m, CameraCloud):
                clouds[m.vehicle] = m
            cond.notify_all()

    subs = [bus.Subscription(session, topics.PLAN.key(PREFIX), on, model=GraspAssignment),
            bus.Subscription(session, topics.PIPE.key(PREFIX), on, model=PipeCloud),
            bus.Subscription(session, topics.CAMERA.wildcard(PREFIX), on, model=CameraCloud)]  # fmt: skip
    common = ["--connect", endpoint, "--prefix", PREFIX]
    try:
        for name in ("perception", "planner"):
            procs.append(Process([name, *common], tmp_path, name))
        procs.append(Process(["assignment", "--vehicles", "alpha", "beta", *common], tmp_path, "assignment"))
        for v in ("alpha", "beta"):
            args = ["agent", "--name", v, "--scenario", "clean", "--camera-rate", "0", *common]
            procs.append(Process(args, tmp_path, v))
        bridge = Process(
            ["ros2-bridge", *common, "--ros-connect", ros_endpoint, "--camera", "alpha=/alpha/depth/points",
             "--camera-pose", f"alpha={_pose_text(frames['alpha'])}", "--camera", "beta=/beta/points"],
            tmp_path, "bridge",
        )  # fmt: skip
        procs.append(bridge)
        wait_alive(session, PREFIX, "perception", "planner", "assignment", "alpha", "beta", "ros2-bridge", timeout=120)
        assert ros.wait_token("%alpha%depth%points", 20) and ros.wait_token("%beta%points", 20)

        alpha, beta = frames["alpha"], frames["beta"]
        a_xyz, a_rgb = alpha.points.xyz(), alpha.points.rgb()
        b_xyz, b_rgb = beta.points.xyz(), beta.points.rgb()
        w, h = alpha.intrinsics.width, alpha.intrinsics.height
        ros.put("/tf", rostypes.TF_MESSAGE, _tf_enu(beta, "beta/camera_optical"), seq=1)
        sent: set[int] = set()
        deadline = time.monotonic() + 240
        seq = 0
        while time.monotonic() < deadline:
            seq += 1
            stamp = time.time_ns()
            sent.add(stamp)
            a = pointcloud2(a_xyz, a_rgb, width=w, height=h, frame_id="alpha/camera", stamp_ns=stamp,
                            xyz_type="f8", colour="separate", big_endian=True, row_pad=8)  # fmt: skip
            b = pointcloud2(b_xyz, b_rgb, width=w * h, height=1, frame_id="beta/camera_optical", stamp_ns=stamp,
                            xyz_type="f4", colour="packed")  # fmt: skip
            ros.put("/alpha/depth/points", rostypes.POINTCLOUD2, rostypes.serialize(a, rostypes.POINTCLOUD2), seq=seq)
            ros.put("/beta/points", rostypes.POINTCLOUD2, rostypes.serialize(b, rostypes.POINTCLOUD2), seq=seq)
            with cond:
                if cond.wait_for(lambda: any(p.status == AssignmentStatus.OPTIMAL for p in plans), 2.0):
                    break
        with cond:
            optimal = [p for p in plans if p.status == AssignmentStatus.OPTIMAL]
            assert optimal, (
                [p.reasons for p in plans],
                [pp.reason for pp in pipes][-3:],
                bridge.stderr[-2000:],
                procs[2].stderr[-2000:],
            )
            found = [p for p in pipes if p.found]
            imported = dict(clouds)
        plan = optimal[0]
        # the imported clouds: the same points and colours, each camera where the simulation put it
        for v, frame in frames.items():
            got = imported[v]
            np.testing.assert_allclose(got.T_world_camera.to_matrix(), frame.T_world_camera.to_matrix(), atol=1e-9)
            ok = np.isfinite(frame.points.xyz()).all(axis=1)
            np.testing.assert_array_equal(got.points.xyz()[ok], frame.points.xyz()[ok])
            np.testing.assert_array_equal(got.points.rgb(), frame.points.rgb())
        assert (imported["alpha"].intrinsics.height, imported["beta"].intrinsics.height) == (480, 1)
        assert {a.vehicle for a in plan.arms} == {"alpha", "beta"}
        # the plan was made of the ROS clouds: the fused pipe's sources carry the stamps this test sent
        assert found and all(set(p.source_stamps) <= sent for p in found)
        assert any(set(p.sources) == {"alpha", "beta"} for p in found), [p.sources for p in found]
        # and it went back to ROS: each arm's grasp as a PoseStamped, decoded by both decoders
        want = {f"/twingrasp/{a.vehicle}/{a.arm}/grasp" for a in plan.arms}
        assert ros.wait_topics(want, 30), (want, set(ros.topic_keys()))
        keys = ros.topic_keys()
        for arm in plan.arms:
            s = ros.samples[keys[f"/twingrasp/{arm.vehicle}/{arm.arm}/grasp"]][-1]
            for dec in (rostypes.deserialize(s.payload, rostypes.POSE_STAMPED),
                        decode_independently(rostypes.POSE_STAMPED, s.payload)):  # fmt: skip
                assert dec.header.frame_id == "world"
                got = np.array([dec.pose.position.x, dec.pose.position.y, dec.pose.position.z])
                with cond:  # plans go on coming while the bridge publishes: the sample is of one of them
                    latest = [p for p in plans if p.status == AssignmentStatus.OPTIMAL]
                near = [p for p in latest if any(x.vehicle == arm.vehicle for x in p.arms)]
                assert any(
                    np.allclose(got, x.T_world_grasp.position.to_numpy()) for p in near for x in p.arms
                ), got
    finally:
        close_all(subs, ros, session, procs)


def test_perception_takes_ros2_clouds_itself_and_still_puts_them_on_the_bus_once(tmp_path: Path):
    # perception --ros-camera: the bridge's import inside perception (one process hop less); the clouds it
    # imports go on the bus for the recorder, and perception does not fuse them a second time from there
    frames = render_frames()
    procs, endpoint, ros_endpoint = two_routers(tmp_path)
    session = bus.open_session(BusSettings(connect=(endpoint,), prefix=PREFIX))
    ros = RosPeer(ros_endpoint, listen=False)
    cond = threading.Condition()
    plans: list[GraspAssignment] = []
    pipes: list[PipeCloud] = []
    on_bus: list[tuple[str, int]] = []
    status: list[ServiceStatus] = []

    def on(_key: str, m: object) -> None:
        with cond:
            if isinstance(m, GraspAssignment):
                plans.append(m)
            elif isinstance(m, PipeCloud):
                pipes.append(m)
            elif isinstance(m, CameraCloud):
                on_bus.append((m.vehicle, m.stamp))
            elif isinstance(m, ServiceStatus):
                status.append(m)
            cond.notify_all()

    subs = [bus.Subscription(session, topics.PLAN.key(PREFIX), on, model=GraspAssignment),
            bus.Subscription(session, topics.PIPE.key(PREFIX), on, model=PipeCloud),
            bus.Subscription(session, topics.CAMERA.wildcard(PREFIX), on, model=CameraCloud),
            bus.Subscription(session, topics.STATUS.key(PREFIX, service="perception"), on,
                             model=ServiceStatus)]  # fmt: skip
    common = ["--connect", endpoint, "--prefix", PREFIX]
    try:
        ros_args = ["--ros-connect", ros_endpoint]
        for v in ("alpha", "beta"):
            ros_args += ["--ros-camera", f"{v}=/{v}/points", "--camera-pose", f"{v}={_pose_text(frames[v])}"]
        perception = Process(["perception", "--max-rate", "0", *common, *ros_args], tmp_path, "perception")
        procs.append(perception)
        procs.append(Process(["planner", *common], tmp_path, "planner"))
        procs.append(Process(["assignment", "--vehicles", "alpha", "beta", *common], tmp_path, "assignment"))
        for v in ("alpha", "beta"):
            args = ["agent", "--name", v, "--scenario", "clean", "--camera-rate", "0", *common]
            procs.append(Process(args, tmp_path, v))
        wait_alive(session, PREFIX, "perception", "planner", "assignment", "alpha", "beta", timeout=120)
        assert ros.wait_token("%alpha%points", 20) and ros.wait_token("%beta%points", 20)
        assert ros.wait_token("twingrasp_perception", 5)  # perception is a ROS node of its own
        cdr = {v: rostypes.serialize(_standard(frames[v]), rostypes.POINTCLOUD2) for v in frames}
        sent: set[int] = set()
        deadline = time.monotonic() + 240
        seq = 0
        while time.monotonic() < deadline:
            seq += 1
            for v in ("alpha", "beta"):
                stamp = time.time_ns()
                sent.add(stamp)
                ros.put(f"/{v}/points", rostypes.POINTCLOUD2, with_stamp(cdr[v], stamp), seq=seq)
            with cond:
                if cond.wait_for(lambda: any(p.status == AssignmentStatus.OPTIMAL for p in plans), 2.0):
                    break
        time.sleep(1.0)  # the last clouds' copies reach this subscriber too
        with cond:
            assert any(p.status == AssignmentStatus.OPTIMAL for p in plans), (
                [pp.reason for pp in pipes][-3:], perception.stderr[-2000:]
            )
            found = [p for p in pipes if p.found]
            seen = list(on_bus)
        assert found and all(set(p.source_stamps) <= sent for p in found)
        assert any(set(p.sources) == {"alpha", "beta"} for p in found)
        # every imported cloud on the bus, once (perception put it there; nothing fused it twice)
        assert {s for _, s in seen} == sent and len(seen) == len(set(seen)) == len(sent)
        # and perception took none of them back from the bus: it fused each imported cloud once
        with cond:
            n = len(status)
            assert cond.wait_for(lambda: len(status) > n, 10)
            counters = status[-1].counters
        assert counters.get("received", 0) == 0 and counters["frames"] >= 1, counters
    finally:
        close_all(subs, ros, session, procs)


def _standard(c: CameraCloud) -> object:
    """A camera driver's usual PointCloud2: 16-byte points, x, y, z float32 and packed rgb, organised."""
    from services.ros2 import convert

    return convert.camera_cloud(c)
