"""Collision shapes of a Girona 500 with Bravo 7 arms: hull capsules and arm link capsules.

Hulls: each hull is a capsule along body x whose overall length (caps included) is the hull length, 1.507 m,
and whose radius is half the diameter, 0.153 m (Stonefish ``girona500auv_full.scn``, via vehicle_facts.md).

Links: one capsule per rigid segment between joint centres of the FK (kinematics.FRAME_NAMES), radius
``ArmConfig.link_radius`` (default 0.05 m: the URDF's own collision cylinders are 0.046 m and 0.0408 m in
radius, so 0.05 m covers them with a few millimetres to spare). The jaw capsule runs from the jaw base to the
tool point; at a grasp it encloses the pipe there, which is intended (it guards the other vehicle, not the
pipe).
"""

from __future__ import annotations

import numpy as np

from agents.vehicle import HullConfig
from schemas.geometry import Capsule, Vector3, segment_distances

# (name, start, end): indices into the FK frames (-1: the mount point on the yaw axis at the mounting face)
LINKS: tuple[tuple[str, int, int], ...] = (
    ("link_base", -1, 0),
    ("link_shoulder", 0, 1),
    ("link_upper_arm", 1, 2),
    ("link_forearm", 2, 4),
    ("link_wrist", 4, 6),
    ("link_jaw", 6, 7),
)
MOUNTED_LINKS = (
    "link_base",
    "link_shoulder",
)  # touch the hull by design at the mount; skipped in self-checks
_MOUNT_POINT = np.array([0.0665, 0.0, 0.0])  # the yaw axis at the mounting face, arm base frame [m]


def hull_segments(hull: HullConfig) -> tuple[np.ndarray, float]:
    """Hull capsule cores in the body frame, (K, 2, 3) [m], and their radius [m]."""
    r = 0.5 * hull.diameter
    half = 0.5 * hull.length - r
    c = np.array(hull.centres, dtype=float)
    dx = np.array([half, 0.0, 0.0])
    return np.stack([c - dx, c + dx], axis=1), r


def transform_points(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(4, 4) x (..., 3) -> (..., 3)."""
    return p @ T[:3, :3].T + T[:3, 3]


def hull_capsules(hull: HullConfig, T_world_vehicle: np.ndarray, prefix: str = "") -> tuple[Capsule, ...]:
    """The hull capsules at a vehicle pose, world frame."""
    seg, r = hull_segments(hull)
    w = transform_points(T_world_vehicle, seg)
    return tuple(
        Capsule(name=f"{prefix}{n}", a=Vector3.of(s[0]), b=Vector3.of(s[1]), radius=r)
        for n, s in zip(hull.names, w, strict=True)
    )


def link_segments(frames: np.ndarray) -> np.ndarray:
    """FK frames (N, 8, 4, 4) in the arm base frame -> link capsule cores (N, L, 2, 3), arm base frame."""
    p = frames[:, :, :3, 3]
    mount = np.broadcast_to(_MOUNT_POINT, (p.shape[0], 3))
    pts = np.concatenate([p, mount[:, None]], axis=1)  # index -1 is the mount point
    a = np.array([i for _, i, _ in LINKS])
    b = np.array([j for _, _, j in LINKS])
    return np.stack([pts[:, a], pts[:, b]], axis=2)


def link_capsules(
    frames: np.ndarray, T_world_armbase: np.ndarray, radius: float, prefix: str = ""
) -> tuple[Capsule, ...]:
    """One configuration's FK frames (8, 4, 4) -> its link capsules in the world frame."""
    seg = transform_points(T_world_armbase, link_segments(frames[None])[0])
    return tuple(
        Capsule(name=f"{prefix}{name}", a=Vector3.of(s[0]), b=Vector3.of(s[1]), radius=radius)
        for (name, _, _), s in zip(LINKS, seg, strict=True)
    )


def capsule_array(capsules: tuple[Capsule, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Capsules -> cores (K, 2, 3) and radii (K,)."""
    seg = np.array([[c.a.to_numpy(), c.b.to_numpy()] for c in capsules]).reshape(-1, 2, 3)
    return seg, np.array([c.radius for c in capsules])


def capsule_clearance(first: tuple[Capsule, ...], second: tuple[Capsule, ...]) -> tuple[float, str, str]:
    """Smallest surface-to-surface distance between two capsule sets (negative: overlap) and the pair [m]."""
    sa, ra = capsule_array(first)
    sb, rb = capsule_array(second)
    if len(ra) == 0 or len(rb) == 0:
        return float("inf"), "", ""
    d = segment_distances(sa[:, None, 0], sa[:, None, 1], sb[None, :, 0], sb[None, :, 1]) - ra[:, None] - rb[None]
    i, j = np.unravel_index(np.argmin(d), d.shape)
    return float(d[i, j]), first[i].name, second[j].name
