"""twingrasp messages -> ROS 2 messages (typestore objects), the one translation the bridge and the MCAP
export share.

Topics live under a namespace (default ``/twingrasp``); TF goes on the global ``/tf``:

| twingrasp | ROS topic | type |
|---|---|---|
| ``<vehicle>/camera/points`` | ``<ns>/<vehicle>/camera/points`` | sensor_msgs/PointCloud2 (xyz float32, rgb packed) |
| ``perception/pipe`` | ``<ns>/perception/pipe`` | sensor_msgs/PointCloud2 |
| ``planner/candidates`` | ``<ns>/planner/candidates`` | geometry_msgs/PoseArray (grasp poses) |
| ``assignment/plan`` | ``<ns>/<vehicle>/<arm>/grasp`` and ``.../pregrasp`` | geometry_msgs/PoseStamped |
| candidates and states | ``<ns>/scene`` | visualization_msgs/MarkerArray (pipe cylinder, hulls, arm links) |
| states, clouds | ``/tf`` | TFMessage: ``world_enu`` -> ``world`` (NED) -> ``<vehicle>/base_link``, camera |

RViz wants a z-up fixed frame: pick ``world_enu``; ``world`` (NED, z down) hangs under it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from schemas import topics
from schemas.arrays import PackedPoints
from schemas.geometry import Capsule, Pose
from schemas.messages import (
    AgentState,
    AssignmentStatus,
    CameraCloud,
    GraspAssignment,
    GraspCandidates,
    Message,
    PipeCloud,
    PipeModel,
)
from services.ros2 import fastpath, pointcloud, rostypes
from services.ros2.rostypes import MARKER_ARRAY, POINTCLOUD2, POSE_ARRAY, POSE_STAMPED, TF_MESSAGE, msg

WORLD, WORLD_ENU = "world", "world_enu"
TF_TOPIC = "/tf"
# world_enu -> world: x_enu = y_ned, y_enu = x_ned, z_enu = -z_ned, a half turn about (1, 1, 0)/sqrt(2)
Q_ENU_NED = (0.7071067811865476, 0.7071067811865476, 0.0, 0.0)
HULL_RGBA = (0.85, 0.45, 0.1, 0.8)
LINK_RGBA = (0.6, 0.6, 0.65, 0.9)
PIPE_RGBA = (1.0, 0.85, 0.0, 0.9)
STATE_LIFETIME_NS = 1_000_000_000  # a vehicle's markers vanish a second after its last state


@dataclass(frozen=True)
class RosOut:
    """One ROS message to send: its topic, type and typestore object."""

    topic: str
    typename: str
    message: Any
    stamp_ns: int


def ros_pose(p: Pose) -> Any:
    o = p.orientation
    return ros_pose_of((p.position.x, p.position.y, p.position.z), (o.x, o.y, o.z, o.w))


def ros_pose_of(t: Sequence[float] | np.ndarray, q: Sequence[float] | np.ndarray) -> Any:
    """geometry_msgs/Pose of a position (x, y, z) and a quaternion (x, y, z, w)."""
    return msg("geometry_msgs/msg/Pose")(
        position=msg("geometry_msgs/msg/Point")(x=t[0], y=t[1], z=t[2]),
        orientation=msg("geometry_msgs/msg/Quaternion")(x=q[0], y=q[1], z=q[2], w=q[3]),
    )


def _transform(stamp_ns: int, parent: str, child: str, t: tuple[float, float, float],
               q: tuple[float, float, float, float]) -> Any:  # fmt: skip
    return msg("geometry_msgs/msg/TransformStamped")(
        header=rostypes.header(stamp_ns, parent),
        child_frame_id=child,
        transform=msg("geometry_msgs/msg/Transform")(
            translation=msg("geometry_msgs/msg/Vector3")(x=t[0], y=t[1], z=t[2]),
            rotation=msg("geometry_msgs/msg/Quaternion")(x=q[0], y=q[1], z=q[2], w=q[3]),
        ),
    )


def _pose_transform(stamp_ns: int, parent: str, child: str, p: Pose) -> Any:
    o = p.orientation
    return _transform(stamp_ns, parent, child, (p.position.x, p.position.y, p.position.z), (o.x, o.y, o.z, o.w))


def tf_message(stamp_ns: int, transforms: list[Any]) -> Any:
    """A TFMessage that always carries world_enu -> world, so RViz has its z-up frame."""
    enu = _transform(stamp_ns, WORLD_ENU, WORLD, (0.0, 0.0, 0.0), Q_ENU_NED)
    return msg(TF_MESSAGE)(transforms=[enu, *transforms])


def _duration(ns: int) -> Any:
    return msg("builtin_interfaces/msg/Duration")(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _marker(stamp_ns: int, ns: str, mid: int, kind: int, pose: Any, scale: tuple[float, float, float],
            rgba: tuple[float, float, float, float], lifetime_ns: int = 0, text: str = "") -> Any:  # fmt: skip
    M = msg("visualization_msgs/msg/Marker")
    return M(
        header=rostypes.header(stamp_ns, WORLD),
        ns=ns,
        id=mid,
        type=kind,
        action=M.ADD,
        pose=pose,
        scale=msg("geometry_msgs/msg/Vector3")(x=scale[0], y=scale[1], z=scale[2]),
        color=msg("std_msgs/msg/ColorRGBA")(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
        lifetime=_duration(lifetime_ns),
        frame_locked=False,
        points=[],
        colors=[],
        texture_resource="",
        texture=msg("sensor_msgs/msg/CompressedImage")(
            header=rostypes.header(0, ""), format="", data=np.zeros(0, np.uint8)
        ),
        uv_coordinates=[],
        text=text,
        mesh_resource="",
        mesh_file=msg("visualization_msgs/msg/MeshFile")(filename="", data=np.zeros(0, np.uint8)),
        mesh_use_embedded_materials=False,
    )


def _z_to(direction: np.ndarray) -> np.ndarray:
    """(4,) xyzw of the shortest rotation taking +z onto ``direction``."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ d)
    if c < -1 + 1e-9:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = np.cross(z, d)
    q = np.array([axis[0], axis[1], axis[2], 1.0 + c])
    return q / np.linalg.norm(q)


def _segment_pose(a: np.ndarray, b: np.ndarray) -> Any:
    mid = (a + b) / 2
    d = b - a
    q = _z_to(d) if np.linalg.norm(d) > 1e-9 else np.array([0.0, 0.0, 0.0, 1.0])
    return ros_pose_of(mid, q)


def pipe_marker(stamp_ns: int, pipe: PipeModel) -> Any:
    c = pipe.axis_point.to_numpy()
    d = pipe.axis_direction.to_numpy() * pipe.length / 2
    M = msg("visualization_msgs/msg/Marker")
    return _marker(stamp_ns, "pipe", 0, M.CYLINDER, _segment_pose(c - d, c + d),
                   (2 * pipe.radius, 2 * pipe.radius, max(pipe.length, 1e-3)), PIPE_RGBA)  # fmt: skip


def capsule_markers(stamp_ns: int, ns: str, capsules: tuple[Capsule, ...], rgba: tuple[float, ...]) -> list[Any]:
    """One cylinder per capsule core (its rounded ends left out: RViz has no capsule)."""
    M = msg("visualization_msgs/msg/Marker")
    out = []
    for i, cap in enumerate(capsules):
        a, b = cap.a.to_numpy(), cap.b.to_numpy()
        length = float(np.linalg.norm(b - a)) + 2 * cap.radius
        out.append(_marker(stamp_ns, ns, i, M.CYLINDER, _segment_pose(a, b), (2 * cap.radius, 2 * cap.radius, length),
                           rgba, STATE_LIFETIME_NS))  # type: ignore[arg-type]  # fmt: skip
    return out


def vehicle_markers(state: AgentState) -> list[Any]:
    M = msg("visualization_msgs/msg/Marker")
    if state.hull:
        out = capsule_markers(state.stamp, f"{state.vehicle}/hull", state.hull, HULL_RGBA)
    else:  # the Girona 500's envelope
        out = [_marker(state.stamp, f"{state.vehicle}/hull", 0, M.CUBE, ros_pose(state.T_world_vehicle),
                       (1.51, 1.01, 1.01), HULL_RGBA, STATE_LIFETIME_NS)]  # fmt: skip
    for arm in state.arms:
        out += capsule_markers(state.stamp, f"{state.vehicle}/{arm.arm}", arm.links, LINK_RGBA)
    p = state.T_world_vehicle.position
    label = ros_pose_of((p.x, p.y, p.z - 0.8), (0.0, 0.0, 0.0, 1.0))
    out.append(_marker(state.stamp, f"{state.vehicle}/label", 0, M.TEXT_VIEW_FACING, label, (0.0, 0.0, 0.2),
                       (1.0, 1.0, 1.0, 1.0), STATE_LIFETIME_NS, text=f"{state.vehicle} {state.phase}"))  # fmt: skip
    return out


def _xyz_rgb(points: PackedPoints) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) float32 positions and (N, 3) uint8 colours, straight off the bytes for the usual 16-byte layout."""
    rec = points.to_records()
    names = rec.dtype.names or ()
    if names[:3] == ("x", "y", "z") and all(rec.dtype[n] == np.dtype("<f4") for n in "xyz") and \
            [rec.dtype.fields[n][1] for n in "xyz"] == [0, 4, 8]:  # type: ignore[index]  # fmt: skip
        raw = rec.view(np.uint8).reshape(rec.size, rec.dtype.itemsize)
        xyz = raw[:, :12].copy().view("<f4")
        rgb = None
        if {"red", "green", "blue"} <= set(names):
            offs = [rec.dtype.fields[n][1] for n in ("red", "green", "blue")]  # type: ignore[index]
            rgb = raw[:, offs] if all(rec.dtype[n] == np.dtype("u1") for n in ("red", "green", "blue")) else None
        return xyz, rgb if rgb is not None else points.rgb()
    return points.xyz().astype(np.float32), points.rgb()


def _fast(points: PackedPoints, width: int, height: int, frame_id: str, stamp_ns: int) -> Any | None:
    """A standard PointCloud2 of twingrasp's 16-byte layout or of a cloud that came from ROS; None otherwise."""
    if fastpath.is_ros_layout(points):
        data = np.frombuffer(points.data, np.uint8)
    else:
        words = fastpath.camera_words(points)
        if words is None:
            return None
        data = fastpath.pointcloud2_data(words)
    fin = np.isfinite(data.view("<f4").reshape(-1, 4))  # the whole contiguous array: strided reductions are slower
    dense = bool(fin[:, 0].all() and fin[:, 1].all() and fin[:, 2].all())
    return pointcloud.message(data, True, width=width, height=height, frame_id=frame_id, stamp_ns=stamp_ns,
                              dense=dense)  # fmt: skip


def camera_cloud(cloud: CameraCloud) -> Any:
    w, h = cloud.intrinsics.width, cloud.intrinsics.height
    fast = _fast(cloud.points, w, h, cloud.frame_id, cloud.stamp)
    if fast is not None:
        return fast
    xyz, rgb = _xyz_rgb(cloud.points)
    return pointcloud.encode(xyz, rgb, width=cloud.intrinsics.width, height=cloud.intrinsics.height,
                             frame_id=cloud.frame_id, stamp_ns=cloud.stamp)  # fmt: skip


def pipe_cloud(pipe: PipeCloud) -> Any:
    n = pipe.points.count
    fast = _fast(pipe.points, n, 1, pipe.frame_id, pipe.stamp)
    if fast is not None:
        return fast
    xyz, rgb = _xyz_rgb(pipe.points)
    return pointcloud.encode(xyz, rgb, width=n, height=1, frame_id=pipe.frame_id,
                             stamp_ns=pipe.stamp)  # fmt: skip


def pose_array(c: GraspCandidates) -> Any:
    """The grasp poses, one geometry_msgs/Pose each (the packed columns, read once)."""
    a = c.arrays()
    poses = [ros_pose_of(t, q) for t, q in zip(a.grasp_xyz.tolist(), a.grasp_q_xyzw.tolist(), strict=True)]
    return msg(POSE_ARRAY)(header=rostypes.header(c.stamp, c.frame_id), poses=poses)


@dataclass
class Translator:
    """Maps each twingrasp message to the ROS messages it becomes; keeps what the scene needs between them.

    ``skip_cameras``: vehicles whose clouds came from ROS in the first place (the bridge's imports), not
    sent back."""

    prefix: str = topics.DEFAULT_PREFIX
    namespace: str = "/twingrasp"
    skip_cameras: frozenset[str] = frozenset()
    pipe: PipeModel | None = None
    states: dict[str, AgentState] = field(default_factory=dict)

    def topic(self, *parts: str) -> str:
        return "/".join([self.namespace.rstrip("/"), *parts])

    def translate(self, key: str, m: Message) -> list[RosOut]:
        if isinstance(m, CameraCloud):
            if m.vehicle in self.skip_cameras:
                return []
            tf = tf_message(m.stamp, [_pose_transform(m.stamp, WORLD, m.frame_id, m.T_world_camera)])
            return [
                RosOut(self.topic(m.vehicle, "camera", "points"), POINTCLOUD2, camera_cloud(m), m.stamp),
                RosOut(TF_TOPIC, TF_MESSAGE, tf, m.stamp),
            ]
        if isinstance(m, PipeCloud):
            return [RosOut(self.topic("perception", "pipe"), POINTCLOUD2, pipe_cloud(m), m.stamp)] if m.found else []
        if isinstance(m, GraspCandidates):
            out = [RosOut(self.topic("planner", "candidates"), POSE_ARRAY, pose_array(m), m.stamp)]
            if m.pipe.shape == "cylinder":
                self.pipe = m.pipe
                out.append(self.scene(m.stamp))
            return out
        if isinstance(m, GraspAssignment):
            return self.plan(m)
        if isinstance(m, AgentState):
            self.states[m.vehicle] = m
            tf = tf_message(m.stamp, [_pose_transform(m.stamp, WORLD, f"{m.vehicle}/base_link", m.T_world_vehicle)])
            return [RosOut(TF_TOPIC, TF_MESSAGE, tf, m.stamp), self.scene(m.stamp)]
        return []

    def plan(self, m: GraspAssignment) -> list[RosOut]:
        if m.status != AssignmentStatus.OPTIMAL:
            return []
        out = []
        for arm in m.arms:
            for name, pose in (("grasp", arm.T_world_grasp), ("pregrasp", arm.T_world_pregrasp)):
                ps = msg(POSE_STAMPED)(header=rostypes.header(m.stamp, m.frame_id), pose=ros_pose(pose))
                out.append(RosOut(self.topic(arm.vehicle, arm.arm, name), POSE_STAMPED, ps, m.stamp))
        return out

    def scene(self, stamp_ns: int) -> RosOut:
        markers = [pipe_marker(stamp_ns, self.pipe)] if self.pipe is not None else []
        for state in self.states.values():
            markers += vehicle_markers(state)
        return RosOut(self.topic("scene"), MARKER_ARRAY, msg(MARKER_ARRAY)(markers=markers), stamp_ns)

