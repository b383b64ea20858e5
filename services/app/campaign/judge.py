"""Execution judged against the simulator's ground truth, not against the plan.

Each arm of the plan moves from its pre-grasp to its grasp joints along the same joint path the agents follow
(``agents.reach.joint_path``: straight in joint space, continuous joints the short way), here at the *true*
geometry: the vehicle where it hovers, the arm on its true mount. A grasp succeeds when, with the jaw at the
grasp joints,

- the true axis lies between the fingers: its closest point to the tool point is within half the jaw's widest
  opening across the jaw (along the closing direction, ``planner.jaw_max_opening / 2``) and within
  ``FINGER_SPAN / 2`` of the tool point along the approach; the pipe fits the jaw (diameter + clearance <= the
  opening); the closing direction is within ``MAX_APPROACH_DEG`` of perpendicular to the true axis; the tool
  point's foot on the axis is at least half a finger width inside the pipe's ends;
- the approach is within ``MAX_APPROACH_DEG`` (15 deg) of a true surface normal (every normal of a cylinder is
  perpendicular to its axis: the approach's tilt out of the plane perpendicular to the true axis);
- along the whole path no link capsule (the jaw's own capsule, which encloses the pipe at a grasp, excepted for
  the pipe) and no hull of either vehicle touches the true pipe, a bar, a rope or a post, and no link or hull
  touches the other vehicle's hull or its arm's links anywhere on that arm's path (swept: every pair of steps);

and the two grasps' feet on the true axis are at least ``min_grasp_separation`` apart.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np

from agents.body import LINKS, hull_segments, link_segments, transform_points
from agents.kinematics import from_reported
from agents.reach import joint_path
from agents.vehicle import VehicleConfig
from schemas.geometry import segment_distances
from schemas.messages import ArmAssignment, GraspAssignment
from services.app.campaign.truth import TruePipe, Truth

MAX_APPROACH_DEG = 15.0
FINGER_SPAN = 0.05  # the axis must lie within +-2.5 cm of the tool point along the approach [m]
PATH_STEPS = 20  # agents.process.AgentOptions.execution_steps
JAW = LINKS.index(next(link for link in LINKS if link[0] == "link_jaw"))


@dataclass
class ArmVerdict:
    vehicle: str
    arm: str
    ok: bool
    reasons: list[str] = field(default_factory=list)
    kinds: list[str] = field(default_factory=list)  # short failure keys for the reasons table
    axis_offset: float = float("nan")  # tool point to the true axis [m]
    approach_deg: float = float("nan")
    foot: float = float("nan")  # foot of the tool point on the true axis, from the first end [m]
    T_world_tool: np.ndarray | None = None


@dataclass
class Verdict:
    ok: bool
    arms: list[ArmVerdict]
    reasons: list[str]
    kinds: list[str]
    separation: float = float("nan")


def _vehicle(vehicles: tuple[VehicleConfig, ...], name: str) -> VehicleConfig:
    return next(v for v in vehicles if v.name == name)


@dataclass
class _Swept:
    segs: np.ndarray  # (S, L, 2, 3) world link cores along the path
    radius: float
    hull: np.ndarray  # (H, 2, 3)
    hull_radius: float
    T_world_tool: np.ndarray  # at the grasp


def _swept(vehicle: VehicleConfig, a: ArmAssignment, steps: int) -> _Swept:
    arm = next(x for x in vehicle.arms if x.name == a.arm)
    kin = arm.kinematics()
    q_pre = from_reported(np.asarray(a.pregrasp_joints, dtype=float), arm.zero_offsets, kin)
    q_grasp = from_reported(np.asarray(a.grasp_joints, dtype=float), arm.zero_offsets, kin)
    Q = np.vstack([q_pre[None], joint_path(kin, q_pre, q_grasp, steps)])
    T_base = vehicle.T_world_vehicle @ arm.mount.matrix()
    frames = kin.frames_batch(Q)
    segs = transform_points(T_base, link_segments(frames))
    hull, hr = hull_segments(vehicle.hull)
    return _Swept(segs, arm.link_radius, transform_points(vehicle.T_world_vehicle, hull), hr, T_base @ frames[-1, -1])


def _min_dist(segs: np.ndarray, r: float, a: np.ndarray, b: np.ndarray, rb: float) -> float:
    """Smallest surface distance of capsules (..., 2, 3) radius r to the capsule a-b radius rb [m]."""
    if segs.size == 0:
        return float("inf")
    return float(segment_distances(segs[..., 0, :], segs[..., 1, :], a, b).min() - r - rb)


def _pair_dist(s1: np.ndarray, r1: float, s2: np.ndarray, r2: float) -> float:
    a = s1.reshape(-1, 2, 3)
    b = s2.reshape(-1, 2, 3)
    d = segment_distances(a[:, None, 0], a[:, None, 1], b[None, :, 0], b[None, :, 1])
    return float(d.min() - r1 - r2)


def approach_angle(T_world_tool: np.ndarray, pipe: TruePipe) -> float:
    """Angle between the approach and the nearest surface normal of the true cylinder [deg]: every normal is
    perpendicular to the axis, so this is the approach's tilt out of the plane perpendicular to the true axis
    (an offset of the jaw across the axis is the fingers' check, not this one)."""
    z = T_world_tool[:3, 2]
    return float(np.degrees(np.arcsin(min(1.0, abs(float(z @ pipe.axis)) / float(np.linalg.norm(z))))))


def judge(plan: GraspAssignment, truth: Truth, jaw_max_opening: float, jaw_clearance: float,
          finger_width: float, min_separation: float, steps: int = PATH_STEPS) -> Verdict:  # fmt: skip
    """Whether the plan, carried out at the true geometry, grasps the true pipe with every arm."""
    pipe = truth.pipe
    if pipe is None:
        return Verdict(False, [], ["a grasp was attempted in a tank without a pipe"], ["no_pipe"])
    swept = {(a.vehicle, a.arm): _swept(_vehicle(truth.true, a.vehicle), a, steps) for a in plan.arms}
    e0, e1 = pipe.ends
    out: list[ArmVerdict] = []
    for a in plan.arms:
        v = ArmVerdict(a.vehicle, a.arm, True)
        s = swept[(a.vehicle, a.arm)]
        T = s.T_world_tool
        v.T_world_tool = T
        o = T[:3, 3]
        foot = float((o - e0) @ pipe.axis)
        v.foot = foot
        p = e0 + foot * pipe.axis
        local = T[:3, :3].T @ (p - o)
        v.axis_offset = float(np.linalg.norm(p - o))
        v.approach_deg = approach_angle(T, pipe)

        def fail(kind: str, why: str, v: ArmVerdict = v) -> None:
            v.ok = False
            v.kinds.append(kind)
            v.reasons.append(f"{v.vehicle}/{v.arm}: {why}")

        half = jaw_max_opening / 2
        if 2 * pipe.radius + jaw_clearance > jaw_max_opening:
            fail("pipe_too_wide", f"pipe {2e3 * pipe.radius:.1f} mm across does not fit the "
                 f"{jaw_max_opening * 1e3:.0f} mm jaw")  # fmt: skip
        if abs(local[1]) >= half:
            fail("axis_outside_jaw", f"true axis {abs(local[1]) * 1e3:.1f} mm across the jaw "
                 f"(fingers at {half * 1e3:.0f} mm)")  # fmt: skip
        if abs(local[2]) > FINGER_SPAN / 2:
            fail("axis_outside_jaw", f"true axis {local[2] * 1e3:+.1f} mm along the approach from the tool point "
                 f"(limit {FINGER_SPAN / 2 * 1e3:.0f} mm)")  # fmt: skip
        tilt = float(np.degrees(np.arcsin(min(1.0, abs(T[:3, 1] @ pipe.axis)))))
        if tilt > MAX_APPROACH_DEG:
            fail("jaw_rolled", f"closing direction {tilt:.1f} deg off perpendicular to the true axis")
        if not (finger_width / 2 <= foot <= pipe.length - finger_width / 2):
            fail("off_pipe_end", f"jaw at {foot:.3f} m along a {pipe.length:.3f} m pipe")
        if v.approach_deg > MAX_APPROACH_DEG:
            fail("approach_angle", f"approach {v.approach_deg:.1f} deg from the true surface normal "
                 f"(limit {MAX_APPROACH_DEG:g})")  # fmt: skip
        not_jaw = np.delete(s.segs, JAW, axis=1)
        d = _min_dist(not_jaw, s.radius, e0, e1, pipe.radius)
        if d <= 0:
            fail("link_hits_pipe", f"a link touches the true pipe on the way in ({d * 1e3:.1f} mm)")
        d = _min_dist(s.hull, s.hull_radius, e0, e1, pipe.radius)
        if d <= 0:
            fail("hull_hits_pipe", f"the hull touches the true pipe ({d * 1e3:.1f} mm)")
        for name, oa, ob, r in truth.obstacles:
            d = _min_dist(s.segs, s.radius, oa, ob, r)
            dh = _min_dist(s.hull, s.hull_radius, oa, ob, r)
            kind = "hits_post" if name.startswith("post") else "hits_bar"
            if d <= 0:
                fail(kind, f"a link touches {name} on the way in ({d * 1e3:.1f} mm)")
            if dh <= 0:
                fail(kind, f"the hull touches {name} ({dh * 1e3:.1f} mm)")
        for (ov, _), other in swept.items():
            if ov == a.vehicle:
                continue
            d = min(_pair_dist(s.segs, s.radius, other.segs, other.radius),
                    _pair_dist(s.segs, s.radius, other.hull, other.hull_radius))  # fmt: skip
            if d <= 0:
                fail("hits_vehicle", f"links touch vehicle {ov} ({d * 1e3:.1f} mm)")
        if not any(o.vehicle == a.vehicle for o in out):
            for ov in {o for o, _ in swept if o != a.vehicle}:
                hv = _vehicle(truth.true, ov)
                other_hull = transform_points(hv.T_world_vehicle, hull_segments(hv.hull)[0])
                d = _pair_dist(s.hull, s.hull_radius, other_hull, s.hull_radius)
                if d <= 0:
                    fail("hits_vehicle", f"hull touches vehicle {ov}'s hull ({d * 1e3:.1f} mm)")
        out.append(v)
    reasons = [r for v in out for r in v.reasons]
    kinds = [k for v in out for k in v.kinds]
    sep = float("nan")
    if len(out) >= 2:
        feet = sorted(v.foot for v in out)
        sep = float(min(b - a for a, b in pairwise(feet)))
        if sep < min_separation:
            reasons.append(f"grasps {sep:.3f} m apart on the true pipe (need {min_separation:g} m)")
            kinds.append("separation")
    return Verdict(not reasons, out, reasons, kinds, sep)
