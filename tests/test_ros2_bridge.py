"""Service level, real processes: the bridge between a mission bus and a ROS 2 (rmw_zenoh) network.

A second Zenoh session plays the ROS 2 side: it finds the bridge's topics the way ``ros2 topic list`` does
(liveliness tokens under ``@ros2_lv/<domain>/**``), subscribes to the data keys like ``ros2 topic echo``, and
decodes every sample with rosbags and, independently, with mcap-ros2-support. It also publishes PointCloud2s
the rmw_zenoh way, good and bad: the good ones come out as CameraClouds, the bad ones as ErrorReports with
numbers, and the bridge keeps serving.
"""

from __future__ import annotations

import dataclasses
import threading
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import xxhash
from procs import Process, free_port, wait_alive, wait_port
from ros2_peer import RosPeer, dds_to_type, decode_independently, pointcloud2

from schemas import codec, topics
from schemas.geometry import Pose, Quaternion, Vector3
from schemas.messages import (
    AgentState,
    AssignmentStatus,
    CameraCloud,
    ErrorReport,
    GraspAssignment,
    GraspCandidates,
    Message,
    PipeCloud,
    ServiceStatus,
)
from services import bus, mcapfile
from services.ros2 import rostypes
from services.settings import BusSettings

pytestmark = [pytest.mark.service, pytest.mark.slow]

PREFIX = "rosbr"
ROOT = Path(__file__).resolve().parents[1]
GAMMA_POSE = Pose(position=Vector3(x=1.0, y=2.0, z=3.0), orientation=Quaternion.of_xyzw([0.0, 0.0, 0.6, 0.8]))


def recorded_samples() -> dict[type, tuple[str, Message]]:
    """One real message of each exported kind, from the sample mission."""
    want = (CameraCloud, AgentState, PipeCloud, GraspCandidates, GraspAssignment)
    out: dict[type, tuple[str, Message]] = {}
    for m in mcapfile.read_messages(ROOT / "recordings" / "clean.mcap"):
        if m.rejected or m.shed or not m.zenoh_encoding.startswith(("application/json", "application/x-twingrasp")):
            continue  # (the Foxglove views have no Zenoh encoding)
        msg = codec.decode(m.data, m.zenoh_encoding)
        if isinstance(msg, want) and type(msg) not in out:
            if isinstance(msg, GraspAssignment) and msg.status != AssignmentStatus.OPTIMAL:
                continue
            if isinstance(msg, PipeCloud) and not msg.found:
                continue
            out[type(msg)] = (m.topic.split("/", 1)[1], msg)
    assert set(out) == set(want)
    return out


class Rig:
    def __init__(self, tmp: Path) -> None:
        self.procs: list[Process] = []
        bus_port, ros_port = free_port(), free_port()
        self.endpoint, self.ros_endpoint = f"tcp/127.0.0.1:{bus_port}", f"tcp/127.0.0.1:{ros_port}"
        self.procs.append(Process(["router", "--listen", self.endpoint], tmp, "router"))
        self.procs.append(
            Process(["router", "--listen", self.ros_endpoint, "--prefix", "rmw_zenohd"], tmp, "rmw_zenohd")
        )
        wait_port(bus_port)
        wait_port(ros_port)
        self.session = bus.open_session(BusSettings(connect=(self.endpoint,), prefix=PREFIX))
        self.ros = RosPeer(self.ros_endpoint)
        self.cond = threading.Condition()
        self.errors: list[ErrorReport] = []
        self.clouds: dict[str, list[CameraCloud]] = defaultdict(list)
        self.status: ServiceStatus | None = None
        s = self.session
        self.subs = [
            bus.Subscription(s, topics.ERROR.key(PREFIX, service="ros2-bridge"), self._on, model=ErrorReport),
            bus.Subscription(s, topics.CAMERA.wildcard(PREFIX), self._on, model=CameraCloud),
            bus.Subscription(s, topics.STATUS.key(PREFIX, service="ros2-bridge"), self._on, model=ServiceStatus),
        ]
        pose = ",".join(str(v) for v in (1.0, 2.0, 3.0, 0.0, 0.0, 0.6, 0.8))
        self.bridge = Process(
            ["ros2-bridge", "--connect", self.endpoint, "--prefix", PREFIX, "--ros-connect", self.ros_endpoint,
             "--camera", "gamma=/gamma/points", "--camera-pose", f"gamma={pose}", "--camera", "delta=/delta/points",
             "--stereo-baseline", "gamma=0.12"],
            tmp, "bridge",
        )  # fmt: skip
        self.procs.append(self.bridge)
        wait_alive(self.session, PREFIX, "ros2-bridge", timeout=60)
        assert self.ros.wait_token("%gamma%points", 20), "the bridge's subscription token for /gamma/points"
        assert self.ros.wait_token("%tf/tf2_msgs", 20), "the bridge's subscription token for /tf"

    def _on(self, _key: str, m: Message) -> None:
        with self.cond:
            if isinstance(m, ErrorReport):
                self.errors.append(m)
            elif isinstance(m, CameraCloud):
                self.clouds[m.vehicle].append(m)
            elif isinstance(m, ServiceStatus):
                self.status = m
            self.cond.notify_all()

    def wait(self, pred, timeout: float, what: str) -> None:  # type: ignore[no-untyped-def]
        with self.cond:
            assert self.cond.wait_for(pred, timeout), f"{what} not seen in {timeout} s\n{self.bridge.stderr[-3000:]}"

    def close(self) -> None:
        for s in self.subs:
            s.close()
        self.ros.close()
        self.session.close()
        for p in reversed(self.procs):
            p.stop()


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory):
    r = Rig(tmp_path_factory.mktemp("ros2"))
    try:
        yield r
    finally:
        r.close()


def _expected_topics(samples: dict[type, tuple[str, Message]]) -> dict[str, str]:
    plan = samples[GraspAssignment][1]
    assert isinstance(plan, GraspAssignment)
    cam = samples[CameraCloud][1]
    assert isinstance(cam, CameraCloud)
    out = {
        f"/twingrasp/{cam.vehicle}/camera/points": rostypes.POINTCLOUD2,
        "/twingrasp/perception/pipe": rostypes.POINTCLOUD2,
        "/twingrasp/planner/candidates": rostypes.POSE_ARRAY,
        "/twingrasp/scene": rostypes.MARKER_ARRAY,
        "/tf": rostypes.TF_MESSAGE,
    }
    for arm in plan.arms:
        for part in ("grasp", "pregrasp"):
            out[f"/twingrasp/{arm.vehicle}/{arm.arm}/{part}"] = rostypes.POSE_STAMPED
    return out


def test_every_exported_topic_is_discovered_with_its_type_and_hash_and_decodes_twice(rig: Rig):
    samples = recorded_samples()
    for key, m in samples.values():
        pub = bus.Publisher(rig.session, f"{PREFIX}/{key}", type(m))
        pub.put(m)
        pub.close()
    expected = _expected_topics(samples)
    assert rig.ros.wait_topics(set(expected), 30), (set(expected) - set(rig.ros.topic_keys()), rig.bridge.stderr)
    keys = rig.ros.topic_keys()

    # discovery, as `ros2 topic list -t` does it: the publisher tokens under @ros2_lv/0/**
    for _ in range(3):  # a liveliness query can come back empty on a loaded machine: ask again, 3 times at most
        tokens = rig.ros.tokens()
        nodes = [t for t in tokens if t.split("/")[5] == "NN"]
        if any(t.endswith("/%twingrasp/twingrasp_bridge") for t in nodes):
            break
    assert any(t.endswith("/%twingrasp/twingrasp_bridge") for t in nodes), nodes
    pubs = {}
    for t in tokens:
        p = t.split("/")
        if p[5] == "MP" and p[8] == "twingrasp_bridge":
            pubs[p[9].replace("%", "/")] = (dds_to_type(p[10]), p[11], t)
    for topic, typename in expected.items():
        assert topic in pubs, f"no publisher token for {topic}"
        assert pubs[topic][:2] == (typename, rostypes.type_hash(typename)), topic
        k = keys[topic].split("/")
        assert (dds_to_type(k[-2]), k[-1]) == (typename, rostypes.type_hash(typename)), topic
    subs = {t.split("/")[9].replace("%", "/") for t in tokens if t.split("/")[5] == "MS"}
    assert {"/gamma/points", "/delta/points", "/tf"} <= subs

    # every sample: the attachment, then both decoders
    decoded = {}
    for topic, typename in expected.items():
        seen = rig.ros.samples[keys[topic]]
        gid = xxhash.xxh3_128_digest(pubs[topic][2].encode())[::-1]
        for i, s in enumerate(seen):
            assert s.attachment is not None and len(s.attachment) == 33, topic
            assert int.from_bytes(s.attachment[:8], "little") == i + 1, topic  # sequence numbers from 1
            assert s.attachment[16] == 16 and s.attachment[17:] == gid, topic
            assert s.payload[:4] == b"\x00\x01\x00\x00", topic  # CDR little endian
            a = rostypes.deserialize(s.payload, typename)
            b = decode_independently(typename, s.payload)
            if typename != rostypes.TF_MESSAGE and typename != rostypes.MARKER_ARRAY:
                assert a.header.frame_id == b.header.frame_id
            decoded[topic] = (a, b)

    cam = samples[CameraCloud][1]
    assert isinstance(cam, CameraCloud)
    a, b = decoded[f"/twingrasp/{cam.vehicle}/camera/points"]
    assert (a.width, a.height, b.width, b.height) == (cam.intrinsics.width, cam.intrinsics.height) * 2
    assert bytes(b.data) == a.data.tobytes()
    xyz = np.frombuffer(bytes(b.data), dtype="<f4").reshape(-1, 4)[:, :3]
    want = cam.points.xyz()
    ok = np.isfinite(want).all(axis=1)
    np.testing.assert_allclose(xyz[ok], want[ok], rtol=1e-6)
    cands = samples[GraspCandidates][1]
    assert isinstance(cands, GraspCandidates)
    a, b = decoded["/twingrasp/planner/candidates"]
    assert len(a.poses) == len(b.poses) == len(cands.candidates) > 0
    got = np.array([[p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z,
                     p.orientation.w] for p in b.poses])  # fmt: skip
    np.testing.assert_allclose(got, cands.arrays().poses("grasp"), atol=1e-12)
    plan = samples[GraspAssignment][1]
    assert isinstance(plan, GraspAssignment)
    arm = plan.arms[0]
    a, b = decoded[f"/twingrasp/{arm.vehicle}/{arm.arm}/grasp"]
    assert (a.pose.position.z, b.pose.position.z) == (arm.T_world_grasp.position.z,) * 2
    assert b.header.frame_id == "world"
    a, b = decoded["/twingrasp/scene"]
    assert len(a.markers) == len(b.markers) >= 2
    state = samples[AgentState][1]
    assert isinstance(state, AgentState)
    assert {m.ns for m in b.markers} >= {"pipe", f"{state.vehicle}/hull", f"{state.vehicle}/label"}
    a, b = decoded["/tf"]
    frames = {(t.header.frame_id, t.child_frame_id) for t in b.transforms}
    assert ("world_enu", "world") in frames


def _gamma_cloud(seed: int, **layout: object) -> tuple[object, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    xyz = rng.normal(0, 1, (48, 3))
    rgb = rng.integers(0, 256, (48, 3), dtype=np.uint8)
    msg = pointcloud2(xyz, rgb, width=8, height=6, frame_id="gamma/camera", stamp_ns=1_800_000_000_000_000_000 + seed,
                      **layout)  # type: ignore[arg-type]  # fmt: skip
    return msg, xyz, rgb


def _put(rig: Rig, topic: str, msg: object, seq: int, **kw: object) -> None:
    rig.ros.put(topic, rostypes.POINTCLOUD2, rostypes.serialize(msg, rostypes.POINTCLOUD2), seq=seq, **kw)  # type: ignore[arg-type]


def test_a_ros_cloud_becomes_the_vehicles_camera_cloud(rig: Rig):
    msg, xyz, rgb = _gamma_cloud(1, xyz_type="f8", colour="separate", big_endian=True)
    _put(rig, "/gamma/points", msg, 1)
    rig.wait(lambda: len(rig.clouds["gamma"]) >= 1, 20, "gamma's camera cloud")
    c = rig.clouds["gamma"][-1]
    assert c.stamp == 1_800_000_000_000_000_001 and c.frame_id == "gamma/camera"
    assert (c.intrinsics.width, c.intrinsics.height) == (8, 6)
    assert c.T_world_camera == GAMMA_POSE
    assert c.stereo_baseline == 0.12  # --stereo-baseline gamma=0.12: perception judges it as a stereo camera's
    np.testing.assert_allclose(c.points.xyz(), xyz.astype(np.float32))
    np.testing.assert_array_equal(c.points.rgb(), rgb)


def test_a_camera_pose_comes_from_tf(rig: Rig):
    T = rostypes.msg("geometry_msgs/msg/TransformStamped")
    V, Q = rostypes.msg("geometry_msgs/msg/Vector3"), rostypes.msg("geometry_msgs/msg/Quaternion")
    tf = rostypes.msg(rostypes.TF_MESSAGE)(transforms=[
        T(header=rostypes.header(0, "world"), child_frame_id="delta/base_link",
          transform=rostypes.msg("geometry_msgs/msg/Transform")(translation=V(x=5.0, y=0.0, z=2.0),
                                                                 rotation=Q(x=0.0, y=0.0, z=0.0, w=1.0))),
        T(header=rostypes.header(0, "delta/base_link"), child_frame_id="delta/camera",
          transform=rostypes.msg("geometry_msgs/msg/Transform")(translation=V(x=0.5, y=0.0, z=0.25),
                                                                 rotation=Q(x=0.0, y=0.0, z=0.0, w=1.0))),
    ])  # fmt: skip
    rig.ros.put("/tf", rostypes.TF_MESSAGE, rostypes.serialize(tf, rostypes.TF_MESSAGE), seq=1)
    msg, _, _ = _gamma_cloud(2)
    msg = dataclasses.replace(msg, header=rostypes.header(7, "delta/camera"))  # type: ignore[type-var]
    # TF and the cloud travel on different keys, which Zenoh may deliver in either order: while the bridge says
    # it has no pose for the frame yet (NoCameraPose), send the cloud again
    for seq in range(1, 11):
        n_err = len(rig.errors)
        _put(rig, "/delta/points", msg, seq)
        rig.wait(lambda n=n_err: rig.clouds["delta"] or len(rig.errors) > n, 20, "delta's camera cloud")
        if rig.clouds["delta"] or rig.errors[-1].kind != "NoCameraPose":
            break
    assert rig.clouds["delta"], [e.detail for e in rig.errors[n_err:]]
    p = rig.clouds["delta"][-1].T_world_camera.position
    assert (p.x, p.y, p.z) == pytest.approx((5.5, 0.0, 2.25))
    assert rig.clouds["delta"][-1].stereo_baseline is None  # no baseline given for delta: not a matcher's


BAD_HASH = "RIHS01_" + "ab" * 32


@pytest.mark.parametrize(
    ("name", "kind", "numbers"),
    [
        ("short data", "BadPointCloud", "data holds 100 bytes, height 6 x row_step 128 needs 768"),
        ("field past the point", "BadPointCloud", "ends at byte 20, past point_step 16"),
        ("unknown type hash", "UnknownTypeHash", "RIHS01_abababab"),
        ("missing attachment", "MissingAttachment", "no rmw_zenoh attachment"),
        ("short attachment", "BadAttachment", "attachment of 9 bytes, rmw_zenoh's has 33"),
        ("not cdr", "BadCdr", "PointCloud2: 40 bytes do not deserialise"),
        ("unknown frame", "NoCameraPose", "frame 'nowhere' has no pose"),
    ],
)
def test_bad_ros_input_gets_an_error_report_and_the_bridge_keeps_serving(rig: Rig, name: str, kind: str, numbers: str):
    msg, _, _ = _gamma_cloud(3)
    topic, kw = "/gamma/points", {}
    payload = None
    if name == "short data":
        msg = dataclasses.replace(msg, data=np.zeros(100, np.uint8))  # type: ignore[type-var]
    elif name == "field past the point":
        F = rostypes.msg("sensor_msgs/msg/PointField")
        msg = dataclasses.replace(msg, fields=[*msg.fields[:3], F(name="rgb", offset=16, datatype=7, count=1)])  # type: ignore[type-var,attr-defined]
    elif name == "unknown type hash":
        kw = {"type_hash": BAD_HASH}
    elif name == "missing attachment":
        kw = {"attachment": b""}
    elif name == "short attachment":
        kw = {"attachment": b"\x01" * 9}
    elif name == "not cdr":
        payload = b"\x00\x01\x00\x00" + b"\xee" * 36
    elif name == "unknown frame":
        topic = "/delta/points"
        msg = dataclasses.replace(msg, header=rostypes.header(9, "nowhere"))  # type: ignore[type-var]
    n_err = len(rig.errors)
    if payload is None:
        _put(rig, topic, msg, 1, **kw)
    else:
        rig.ros.put(topic, rostypes.POINTCLOUD2, payload, seq=1)
    rig.wait(lambda: len(rig.errors) > n_err, 20, f"an ErrorReport for {name}")
    err = rig.errors[-1]
    assert err.kind == kind and numbers in err.detail, (err.kind, err.detail)
    assert err.key.startswith("0/") and err.service == "ros2-bridge"
    # still serving: a good cloud right after
    good, _, _ = _gamma_cloud(4)
    n = len(rig.clouds["gamma"])
    _put(rig, "/gamma/points", good, 2)
    rig.wait(lambda: len(rig.clouds["gamma"]) > n, 20, f"a good cloud after {name}")
    assert rig.bridge.popen.poll() is None


def test_rejections_are_counted_in_the_status(rig: Rig):
    rig.wait(lambda: rig.status is not None and rig.status.counters.get("ros_rejected", 0) >= 7, 10,
             "7 rejections in the status")  # fmt: skip
    assert rig.status is not None and rig.status.counters.get("imported", 0) >= 9
    assert rig.status.last_error.startswith("NoCameraPose")  # the last bad input of the test before


@pytest.mark.parametrize("text", ["gamma=0", "gamma=-0.1", "gamma=wide", "gamma=nan", "=0.12"])
def test_a_stereo_baseline_flag_that_is_not_a_positive_length_is_refused(text: str):
    import argparse

    from services.ros2.bridge_cli import _baseline

    with pytest.raises(argparse.ArgumentTypeError, match="VEHICLE="):
        _baseline(text)
