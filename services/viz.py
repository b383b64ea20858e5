"""Foxglove views of a mission: twingrasp messages -> Foxglove well-known messages, pure (no bus).

``to_foxglove(key, message, prefix)`` turns one mission message into the Foxglove messages that draw it in the
3D panel, on topics under ``<prefix>/viz/``:

| input (key) | topic | schema |
|---|---|---|
| PipeCloud (``perception/pipe``) | ``viz/pipe_cloud`` | foxglove.PointCloud |
| GraspCandidates (``planner/candidates``) | ``viz/pipe_model``, ``viz/candidates`` | foxglove.SceneUpdate |
| GraspAssignment (``assignment/plan``) | ``viz/plan`` | foxglove.SceneUpdate |
| AgentState (``<vehicle>/state``) | ``viz/vehicles``, ``viz/tf`` | SceneUpdate, FrameTransforms |
| CameraCloud (``<vehicle>/camera/points``) | ``viz/camera/<vehicle>`` | foxglove.PointCloud |

The camera clouds travel packed (raw records, not JSON), which Foxglove cannot read from a recording; their view
is the cloud's valid points at every ``CAMERA_VIEW_STEP``-th pixel of every ``CAMERA_VIEW_STEP``-th row, placed
in ``world`` by the pose of the camera.

Payloads are plain dicts in the field layout of Foxglove's published JSON Schemas (``@foxglove/schemas``);
``FOXGLOVE_SCHEMAS`` holds those schemas (descriptions left out) for MCAP ``jsonschema`` schema records and
WebSocket channels. Everything stays in the message's own frame (``world``, NED, z down); the vehicles' body
frames are published as ``<vehicle>/base_link`` and ``<vehicle>/<arm>/base``, and ``world_up`` (world turned
upside down, z up) as a display frame in which the scene is not drawn upside down.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson
import pybase64

from schemas import topics
from schemas.geometry import Capsule, Pose, Quaternion, Vector3
from schemas.messages import (
    AgentState,
    AssignmentStatus,
    CameraCloud,
    GraspAssignment,
    GraspCandidates,
    Health,
    Message,
    PipeCloud,
    ShapeKind,
)
from services.viz_schemas import FOXGLOVE_SCHEMAS, FRAME_TRANSFORMS, POINT_CLOUD, SCENE_UPDATE

__all__ = ["FOXGLOVE_SCHEMAS", "VIZ_TOPICS", "VizMessage", "camera_viz_topic", "to_foxglove", "viz_topic"]


VIZ_TOPICS: dict[str, str] = {
    "pipe_cloud": POINT_CLOUD,
    "pipe_model": SCENE_UPDATE,
    "candidates": SCENE_UPDATE,
    "plan": SCENE_UPDATE,
    "vehicles": SCENE_UPDATE,
    "tf": FRAME_TRANSFORMS,
}
"""Name under ``<prefix>/viz/`` -> Foxglove schema name (and, one per vehicle, ``camera/<vehicle>``)."""
CAMERA_VIEW_STEP = 2  # the camera view keeps every 2nd pixel of every 2nd row: 76,800 of a 640x480 cloud

DELETE_MATCHING_ID = 0  # foxglove.SceneEntityDeletionType
DELETE_ALL = 1
LINE_STRIP = 0  # foxglove.LineType
VEHICLE_LIFETIME_NS = 1_000_000_000  # a vehicle that stops publishing state fades after 1 s (10 missed states)
WORLD_UP = "world_up"  # world turned half a turn about north: x north, y west, z up; a z-up display frame
LABEL_LIFT = 0.25  # labels sit this far above (world -z, NED) what they name [m]


@dataclass(frozen=True)
class VizMessage:
    """One Foxglove message: where it goes, its schema name, and its JSON payload (plain dicts and lists)."""

    topic: str
    schema_name: str
    payload: dict[str, Any]

    def encode(self) -> bytes:
        """The payload as UTF-8 JSON (orjson: about 10x faster than json.dumps on a 478-candidate view)."""
        return orjson.dumps(self.payload)


def viz_topic(prefix: str, name: str) -> str:
    """``<prefix>/viz/<name>`` for a name of ``VIZ_TOPICS``."""
    if name not in VIZ_TOPICS:
        raise KeyError(f"no viz topic {name!r}; the viz topics are {sorted(VIZ_TOPICS)}")
    return f"{prefix}/viz/{name}"


def camera_viz_topic(prefix: str, vehicle: str) -> str:
    """``<prefix>/viz/camera/<vehicle>``: the view of a vehicle's camera cloud (foxglove.PointCloud)."""
    return f"{prefix}/viz/camera/{vehicle}"


def to_foxglove(key: str, message: Message, prefix: str) -> list[VizMessage]:
    """The Foxglove messages that draw ``message`` (received on ``key``); [] for what is not drawn."""
    entry = _CONVERTERS.get(type(message))
    if entry is None:
        return []
    topic, convert = entry
    if topic.match(key, prefix) is None:
        return []
    return convert(message, prefix)


# ------------------------------------------------------------------------------------------- conversions


def _pipe_cloud(msg: PipeCloud, prefix: str) -> list[VizMessage]:
    pts = msg.points
    payload = {
        "timestamp": _time(msg.stamp),
        "frame_id": msg.frame_id,
        "pose": _pose(_ORIGIN, _IDENTITY),
        "point_stride": pts.point_stride,
        "fields": [{"name": f.name, "offset": f.offset, "type": int(f.type)} for f in pts.fields],
        "data": pts.base64(),  # standard base64 of the little-endian records
    }
    return [VizMessage(viz_topic(prefix, "pipe_cloud"), POINT_CLOUD, payload)]


def _camera_cloud(msg: CameraCloud, prefix: str) -> list[VizMessage]:
    pts, step = msg.points, CAMERA_VIEW_STEP
    w, h, stride = msg.intrinsics.width, msg.intrinsics.height, pts.point_stride
    # on the bytes, not the records: numpy's strided and masked copies of structured records are ~5x slower
    raw = np.frombuffer(pts.data, np.uint8).reshape(h, w, stride)[::step, ::step].reshape(-1, stride)
    rec = raw.view(pts.to_records().dtype).reshape(-1)
    if "z" in (rec.dtype.names or ()):
        raw = raw[np.isfinite(rec["z"])]  # a missing point is NaN in all three coordinates
    T = msg.T_world_camera
    payload = {
        "timestamp": _time(msg.stamp),
        "frame_id": "world",
        "pose": _pose(_v(T.position), (T.orientation.x, T.orientation.y, T.orientation.z, T.orientation.w)),
        "point_stride": pts.point_stride,
        "fields": [{"name": f.name, "offset": f.offset, "type": int(f.type)} for f in pts.fields],
        "data": pybase64.b64encode_as_string(np.ascontiguousarray(raw).tobytes()),
    }
    return [VizMessage(camera_viz_topic(prefix, msg.vehicle), POINT_CLOUD, payload)]


def _candidates(msg: GraspCandidates, prefix: str) -> list[VizMessage]:
    pipe = msg.pipe
    p_axis = _v(pipe.axis_point)
    model = _entity("pipe", msg.frame_id, msg.stamp, metadata=_pairs(shape=pipe.shape.value, method=pipe.method))
    if pipe.shape == ShapeKind.CYLINDER and pipe.length > 0:
        e0, e1 = (_v(e) for e in pipe.ends)
        _add_capsule(model, e0, e1, pipe.radius, _PIPE_COLOUR, end_caps=False)
        for end in (e0, e1):
            model["spheres"].append(_sphere(end, 2.4 * pipe.radius, _PIPE_END_COLOUR))
        model["spheres"].append(_sphere(_v(pipe.center_of_mass), 3.0 * pipe.radius, _COM_COLOUR))
        label = (
            f"pipe r={pipe.radius * 1e3:.1f} mm L={pipe.length:.2f} m "
            f"residual {pipe.residual * 1e3:.1f} mm ({pipe.method})"
        )
    else:
        label = f"no cylinder: {pipe.shape.value} {pipe.note}".strip()
    model["texts"].append(_text(_above(p_axis, LABEL_LIFT + pipe.radius), label, _WHITE))
    pipe_update = {"deletions": [], "entities": [model]}

    entities = []
    cand = msg.arrays()
    rows = zip(cand.ids.tolist(), cand.pregrasp_xyz.tolist(), cand.grasp_xyz.tolist(), cand.approach().tolist(),
               cand.axial.tolist(), cand.angle.tolist(), cand.total.tolist(), strict=True)  # fmt: skip
    for cid, tail, tip, approach, axial, angle, total in rows:
        ent = _entity(
            f"candidate/{cid}",
            msg.frame_id,
            msg.stamp,
            metadata=_pairs(id=cid, axial=f"{axial:.3f}", angle=f"{angle:.3f}", score=f"{total:.3f}"),
        )
        ent["arrows"].append(_arrow(tuple(tail), tuple(tip), tuple(approach), _score_colour(total), 0.008))
        entities.append(ent)
    if not len(cand):
        ent = _entity("candidate/none", msg.frame_id, msg.stamp)
        ent["texts"].append(_text(p_axis, f"no candidates: {msg.note}".strip(), _WARN))
        entities.append(ent)
    candidates_update = {"deletions": [_delete_all(msg.stamp)], "entities": entities}
    return [
        VizMessage(viz_topic(prefix, "pipe_model"), SCENE_UPDATE, pipe_update),
        VizMessage(viz_topic(prefix, "candidates"), SCENE_UPDATE, candidates_update),
    ]


def _plan(msg: GraspAssignment, prefix: str) -> list[VizMessage]:
    entities = []
    grasps = []
    for arm in msg.arms:
        grasp = _v(arm.T_world_grasp.position)
        pre = _v(arm.T_world_pregrasp.position)
        grasps.append(grasp)
        colour = _vehicle_colour(arm.vehicle, 1.0)
        ent = _entity(
            f"plan/{arm.vehicle}/{arm.arm}",
            msg.frame_id,
            msg.stamp,
            metadata=_pairs(
                candidate_id=arm.candidate_id,
                load_share=f"{arm.load_share:.3f}",
                manipulability=f"{arm.manipulability:.4f}",
                score=f"{arm.score:.3f}",
            ),
        )
        R_world_grasp = arm.T_world_grasp.orientation.to_matrix()
        approach = (float(R_world_grasp[0, 2]), float(R_world_grasp[1, 2]), float(R_world_grasp[2, 2]))  # grasp z
        ent["arrows"].append(_arrow(pre, grasp, approach, colour, 0.02))
        ent["spheres"] += [_sphere(grasp, 0.06, colour), _sphere(pre, 0.04, _with_alpha(colour, 0.5))]
        ent["lines"].append(_line([pre, grasp], colour, 0.01))
        label = f"{arm.vehicle}/{arm.arm} #{arm.candidate_id} load {arm.load_share:.0%}"
        ent["texts"].append(_text(_above(grasp, LABEL_LIFT), label, colour))
        entities.append(ent)

    if msg.status == AssignmentStatus.OPTIMAL:
        total = msg.objective.total if msg.objective is not None else float("nan")
        summary = f"plan {msg.seq}: optimal, objective {total:.3f} ({msg.solver}, {msg.solve_seconds:.2f} s)"
        colour = _WHITE
    else:
        summary = f"plan {msg.seq}: {msg.status.value}" + "".join(f"\n- {r}" for r in msg.reasons)
        colour = _WARN
    if msg.missing:
        summary += f"\nmissing: {', '.join(msg.missing)}"
    anchor = _above(_mean(grasps) if grasps else _ORIGIN, 3 * LABEL_LIFT)
    status = _entity("plan/status", msg.frame_id, msg.stamp, metadata=_pairs(status=msg.status.value))
    status["texts"].append(_text(anchor, summary, colour))
    entities.append(status)
    update = {"deletions": [_delete_all(msg.stamp)], "entities": entities}
    return [VizMessage(viz_topic(prefix, "plan"), SCENE_UPDATE, update)]


def _vehicles(msg: AgentState, prefix: str) -> list[VizMessage]:
    ent = _entity(
        f"vehicle/{msg.vehicle}",
        msg.frame_id,
        msg.stamp,
        lifetime_ns=VEHICLE_LIFETIME_NS,
        metadata=_pairs(health=msg.health.value, phase=msg.phase.value, plan_seq=msg.plan_seq, detail=msg.detail),
    )
    for cap in msg.hull:
        _add_capsule_msg(ent, cap, _vehicle_colour(msg.vehicle, 0.35))
    for arm in msg.arms:
        for cap in arm.links:
            _add_capsule_msg(ent, cap, _vehicle_colour(msg.vehicle, 0.9))
    T_world_vehicle = msg.T_world_vehicle
    label = f"{msg.vehicle}: {msg.phase.value}" + ("" if msg.health == Health.OK else f" [{msg.health.value}]")
    colour = _WHITE if msg.health == Health.OK else _WARN
    ent["texts"].append(_text(_above(_v(T_world_vehicle.position), 4 * LABEL_LIFT), label, colour))
    scene = {"deletions": [], "entities": [ent]}

    base = f"{msg.vehicle}/base_link"
    transforms = [_transform(msg.stamp, msg.frame_id, base, T_world_vehicle)]
    transforms += [_transform(msg.stamp, base, f"{msg.vehicle}/{a.arm}/base", a.T_vehicle_armbase) for a in msg.arms]
    transforms.append(_transform(msg.stamp, msg.frame_id, WORLD_UP, _T_WORLD_UP))
    return [
        VizMessage(viz_topic(prefix, "vehicles"), SCENE_UPDATE, scene),
        VizMessage(viz_topic(prefix, "tf"), FRAME_TRANSFORMS, {"transforms": transforms}),
    ]


_CONVERTERS: dict[type[Message], tuple[topics.Topic, Callable[[Any, str], list[VizMessage]]]] = {
    PipeCloud: (topics.PIPE, _pipe_cloud),
    CameraCloud: (topics.CAMERA, _camera_cloud),
    GraspCandidates: (topics.CANDIDATES, _candidates),
    GraspAssignment: (topics.PLAN, _plan),
    AgentState: (topics.STATE, _vehicles),
}


# --------------------------------------------------------------------------------------------- colours

Colour = tuple[float, float, float, float]
_WHITE: Colour = (1.0, 1.0, 1.0, 1.0)
_WARN: Colour = (1.0, 0.55, 0.1, 1.0)
_PIPE_COLOUR: Colour = (1.0, 0.85, 0.1, 0.45)  # the painted yellow pipe, see-through so its points show
_PIPE_END_COLOUR: Colour = (1.0, 0.6, 0.0, 0.9)
_COM_COLOUR: Colour = (0.9, 0.1, 0.9, 0.9)
_PALETTE = ((0.2, 0.6, 1.0), (1.0, 0.35, 0.35), (0.3, 0.85, 0.4), (0.75, 0.45, 1.0), (0.1, 0.85, 0.85))


def _vehicle_colour(name: str, alpha: float) -> Colour:
    """A colour per vehicle name, the same in every run (crc32, not the salted ``hash``)."""
    r, g, b = _PALETTE[zlib.crc32(name.encode()) % len(_PALETTE)]
    return (r, g, b, alpha)


def _score_colour(score: float) -> Colour:
    """Red (0) through yellow to green (1)."""
    s = min(max(score, 0.0), 1.0)
    return (min(1.0, 2.0 * (1.0 - s)), min(1.0, 2.0 * s), 0.1, 0.9)


def _with_alpha(c: Colour, alpha: float) -> Colour:
    return (c[0], c[1], c[2], alpha)


# ------------------------------------------------------------------------------------------ primitives

V3 = tuple[float, float, float]  # a point or direction; plain floats: numpy costs more than it saves on 3-vectors
Q4 = tuple[float, float, float, float]  # quaternion x, y, z, w

_ORIGIN: V3 = (0.0, 0.0, 0.0)
_IDENTITY: Q4 = (0.0, 0.0, 0.0, 1.0)
_X: V3 = (1.0, 0.0, 0.0)
_Z: V3 = (0.0, 0.0, 1.0)
_T_WORLD_UP = Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(x=1.0, y=0.0, z=0.0, w=0.0))
"""T_world_world_up: half a turn about north (x), so world_up is x north, y west, z up."""


def _v(v: Vector3) -> V3:
    return (v.x, v.y, v.z)


def _sub(a: V3, b: V3) -> V3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _mid(a: V3, b: V3) -> V3:
    return (0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1]), 0.5 * (a[2] + b[2]))


def _dot(a: V3, b: V3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: V3, b: V3) -> V3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _mean(points: list[V3]) -> V3:
    n = len(points)
    return (sum(p[0] for p in points) / n, sum(p[1] for p in points) / n, sum(p[2] for p in points) / n)


def _norm(a: V3) -> float:
    return math.sqrt(_dot(a, a))


def _unit(v: V3, fallback: V3) -> V3:
    n = _norm(v)
    return (v[0] / n, v[1] / n, v[2] / n) if n > 1e-9 else fallback


def _above(p: V3, height: float) -> V3:
    """``height`` metres above p in a NED frame (up is -z)."""
    return (p[0], p[1], p[2] - height)


def _q_from_to(a: V3, b: V3) -> Q4:
    """The shortest rotation taking unit ``a`` onto unit ``b`` (for nearly opposite ones, a rotation that does)."""
    d = _dot(a, b)
    if d < -0.5:  # nearly opposite, where 1 + d cancels: half a turn about an axis across a, then -a onto b
        x, y, z = _unit(_cross(a, _X if abs(a[0]) < 0.9 else _Z), _Z)
        return _q_mul(_q_from_to((-a[0], -a[1], -a[2]), b), (x, y, z, 0.0))
    x, y, z = _cross(a, b)
    n = math.sqrt(x * x + y * y + z * z + (1.0 + d) ** 2)
    return (x / n, y / n, z / n, (1.0 + d) / n)


def _q_mul(p: Q4, q: Q4) -> Q4:
    """Hamilton product p q of xyzw quaternions (q first, then p)."""
    px, py, pz, pw = p
    qx, qy, qz, qw = q
    return (
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
        pw * qw - px * qx - py * qy - pz * qz,
    )


def _time(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _xyz(v: V3) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _pose(p: V3, q: Q4) -> dict[str, Any]:
    return {"position": _xyz(p), "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}}


def _rgba(c: Colour) -> dict[str, float]:
    return {"r": c[0], "g": c[1], "b": c[2], "a": c[3]}


def _entity(
    entity_id: str, frame_id: str, stamp: int, *, lifetime_ns: int = 0, metadata: list[dict[str, str]] | None = None
) -> dict[str, Any]:
    """A foxglove.SceneEntity with empty primitive lists; lifetime 0 = until replaced or deleted."""
    return {
        "timestamp": _time(stamp),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": _time(lifetime_ns),
        "frame_locked": False,
        "metadata": metadata or [],
        "arrows": [],
        "cubes": [],
        "spheres": [],
        "cylinders": [],
        "lines": [],
        "triangles": [],
        "texts": [],
        "models": [],
    }


def _pairs(**values: object) -> list[dict[str, str]]:
    return [{"key": k, "value": str(v)} for k, v in values.items() if v is not None and v != ""]


def _delete_all(stamp: int) -> dict[str, Any]:
    return {"timestamp": _time(stamp), "type": DELETE_ALL, "id": ""}


def _sphere(centre: V3, diameter: float, colour: Colour) -> dict[str, Any]:
    d = float(diameter)
    return {"pose": _pose(centre, _IDENTITY), "size": {"x": d, "y": d, "z": d}, "color": _rgba(colour)}


def _add_capsule(ent: dict[str, Any], a: V3, b: V3, radius: float, c: Colour, end_caps: bool) -> None:
    """A capsule (or a cylinder without ``end_caps``) from a to b: a cylinder along z plus a sphere per end."""
    axis = _sub(b, a)
    length = _norm(axis)
    d = 2.0 * float(radius)
    if length > 1e-9:
        ent["cylinders"].append(
            {
                "pose": _pose(_mid(a, b), _q_from_to(_Z, _unit(axis, _Z))),
                "size": {"x": d, "y": d, "z": length},
                "bottom_scale": 1.0,
                "top_scale": 1.0,
                "color": _rgba(c),
            }
        )
    if end_caps or length <= 1e-9:
        ent["spheres"].append(_sphere(a, d, c))
        if length > 1e-9:
            ent["spheres"].append(_sphere(b, d, c))


def _add_capsule_msg(ent: dict[str, Any], cap: Capsule, c: Colour) -> None:
    _add_capsule(ent, _v(cap.a), _v(cap.b), cap.radius, c, end_caps=True)


def _arrow(tail: V3, tip: V3, direction: V3, c: Colour, shaft: float) -> dict[str, Any]:
    """An arrow from tail to tip (along ``direction`` when they coincide, then 0.1 m long)."""
    span = _sub(tip, tail)
    length = _norm(span)
    if length <= 1e-9:
        span, length = direction, 0.1
    head = min(0.3 * length, 4.0 * shaft)
    return {
        "pose": _pose(tail, _q_from_to(_X, _unit(span, _unit(direction, _X)))),
        "shaft_length": length - head,
        "shaft_diameter": shaft,
        "head_length": head,
        "head_diameter": 2.5 * shaft,
        "color": _rgba(c),
    }


def _line(points: list[V3], c: Colour, thickness: float) -> dict[str, Any]:
    return {
        "type": LINE_STRIP,
        "pose": _pose(_ORIGIN, _IDENTITY),
        "thickness": thickness,
        "scale_invariant": False,
        "points": [_xyz(p) for p in points],
        "color": _rgba(c),
        "colors": [],
        "indices": [],
    }


def _text(position: V3, text: str, c: Colour, font_px: float = 14.0) -> dict[str, Any]:
    """A label that faces the camera, ``font_px`` screen pixels high."""
    return {
        "pose": _pose(position, _IDENTITY),
        "billboard": True,
        "font_size": font_px,
        "scale_invariant": True,
        "color": _rgba(c),
        "text": text,
    }


def _transform(stamp: int, parent: str, child: str, T_parent_child: Pose) -> dict[str, Any]:
    p: Vector3 = T_parent_child.position
    q = T_parent_child.orientation
    return {
        "timestamp": _time(stamp),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": p.x, "y": p.y, "z": p.z},
        "rotation": {"x": q.x, "y": q.y, "z": q.z, "w": q.w},
    }
