"""Geometric value types shared by every message: vectors, quaternions, poses, capsules.

Conventions: poses are named ``T_parent_child`` (the pose of *child* expressed in *parent*); quaternions are
stored ``x, y, z, w``; lengths are metres. The world frame ``world`` is NED, vehicle body frames are FRD.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

_VALUE = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class Vector3(BaseModel):
    """A 3-vector; its unit and frame are given by the field that holds it."""

    model_config = _VALUE

    x: float = Field(description="x component")
    y: float = Field(description="y component")
    z: float = Field(description="z component")

    @classmethod
    def of(cls, v: np.ndarray | list[float] | tuple[float, ...]) -> Vector3:
        a = np.asarray(v, dtype=float).reshape(3)
        return cls(x=float(a[0]), y=float(a[1]), z=float(a[2]))

    def to_numpy(self) -> np.ndarray:
        """(3,) float64."""
        return np.array([self.x, self.y, self.z])


class Quaternion(BaseModel):
    """A unit rotation quaternion stored x, y, z, w (Hamilton convention)."""

    model_config = _VALUE

    x: float = Field(description="vector part, x")
    y: float = Field(description="vector part, y")
    z: float = Field(description="vector part, z")
    w: float = Field(description="scalar part")

    @model_validator(mode="after")
    def _unit(self) -> Quaternion:
        n = (self.x**2 + self.y**2 + self.z**2 + self.w**2) ** 0.5
        if abs(n - 1.0) > 1e-3:
            raise ValueError(f"quaternion must have unit norm, got norm {n:.6f}")
        return self

    @classmethod
    def identity(cls) -> Quaternion:
        return cls(x=0.0, y=0.0, z=0.0, w=1.0)

    @classmethod
    def of_xyzw(cls, q_xyzw: np.ndarray | list[float]) -> Quaternion:
        q = np.asarray(q_xyzw, dtype=float).reshape(4)
        q = q / np.linalg.norm(q)
        return cls(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    @classmethod
    def of_matrix(cls, R: np.ndarray) -> Quaternion:
        return cls.of_xyzw(matrix_to_xyzw(R))

    def to_xyzw(self) -> np.ndarray:
        """(4,) float64, x y z w."""
        return np.array([self.x, self.y, self.z, self.w])

    def to_matrix(self) -> np.ndarray:
        """(3, 3) rotation matrix."""
        return xyzw_to_matrix(self.to_xyzw())


class Pose(BaseModel):
    """A rigid transform T_parent_child: the child frame's origin and orientation in the parent frame."""

    model_config = _VALUE

    position: Vector3 = Field(description="origin of the child frame in the parent frame [m]")
    orientation: Quaternion = Field(description="orientation of the child frame in the parent frame (xyzw)")

    @classmethod
    def identity(cls) -> Pose:
        return cls(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion.identity())

    @classmethod
    def of_matrix(cls, T: np.ndarray) -> Pose:
        """From a (4, 4) homogeneous transform."""
        T = np.asarray(T, dtype=float)
        return cls(position=Vector3.of(T[:3, 3]), orientation=Quaternion.of_matrix(T[:3, :3]))

    def to_matrix(self) -> np.ndarray:
        """(4, 4) homogeneous transform."""
        T = np.eye(4)
        T[:3, :3] = self.orientation.to_matrix()
        T[:3, 3] = self.position.to_numpy()
        return T


class Capsule(BaseModel):
    """A collision capsule: the set of points within ``radius`` of the segment a-b (world frame)."""

    model_config = _VALUE

    name: str = Field(description="which body part this capsule covers, e.g. 'hull_bottom' or 'link_3'")
    a: Vector3 = Field(description="first end of the core segment, world frame [m]")
    b: Vector3 = Field(description="second end of the core segment, world frame [m]")
    radius: float = Field(ge=0.0, description="capsule radius [m]")


def xyzw_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """Quaternions x y z w (4,) or (..., 4) -> rotation matrices (3, 3) or (..., 3, 3)."""
    q = np.asarray(q_xyzw, dtype=float)
    x, y, z, w = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    R = np.empty((*q.shape[:-1], 3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)
    return R


def pose_array(poses: Sequence[Pose]) -> np.ndarray:
    """Poses -> (N, 7) rows x y z qx qy qz qw."""
    return np.array(
        [(p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)
         for p in poses],
        dtype=float,
    ).reshape(-1, 7)  # fmt: skip


def matrices_of(a: np.ndarray) -> np.ndarray:
    """(N, 7) rows x y z qx qy qz qw -> (N, 4, 4) homogeneous transforms."""
    T = np.zeros((a.shape[0], 4, 4))
    T[:, :3, :3] = xyzw_to_matrix(a[:, 3:])
    T[:, :3, 3] = a[:, :3]
    T[:, 3, 3] = 1.0
    return T


def matrix_to_xyzw(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix -> (4,) quaternion x y z w with w >= 0."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s])
    q = q / np.linalg.norm(q)
    return q if q[3] >= 0 else -q


_POINT_EPS = 1e-18  # squared length below which a segment is a point [m^2]


def segment_distances(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Distance between segments p1-q1 and p2-q2; inputs (..., 3) broadcastable, output (...) float64.

    Closest points of two segments as in Ericson, Real-Time Collision Detection (2005), section 5.1.9,
    vectorised; (nearly) parallel pairs take the best of the four end-to-segment distances instead."""
    p1, q1, p2, q2 = (np.asarray(v, dtype=float) for v in (p1, q1, p2, q2))
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = np.einsum("...i,...i->...", d1, d1)
    e = np.einsum("...i,...i->...", d2, d2)
    f = np.einsum("...i,...i->...", d2, r)
    c = np.einsum("...i,...i->...", d1, r)
    b = np.einsum("...i,...i->...", d1, d2)
    a, e, f, c, b = np.broadcast_arrays(a, e, f, c, b)
    a_ok = a > _POINT_EPS
    e_ok = e > _POINT_EPS
    safe_a = np.where(a_ok, a, 1.0)
    safe_e = np.where(e_ok, e, 1.0)
    denom = a * e - b * b
    # General case: closest points of the infinite lines, s clamped (parallel lines: s = 0) ...
    parallel = denom <= 1e-12 * np.maximum(a * e, _POINT_EPS)
    s = np.clip(np.where(parallel, 0.0, (b * f - c * e) / np.where(parallel, 1.0, denom)), 0.0, 1.0)
    t = (b * s + f) / safe_e
    # ... then t out of [0, 1]: clamp t and recompute s for the clamped t.
    s = np.where(t < 0.0, np.clip(-c / safe_a, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / safe_a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # Degenerate segments (points): first a point, second a point, both points.
    s = np.where(~a_ok, 0.0, np.where(~e_ok, np.clip(-c / safe_a, 0.0, 1.0), s))
    t = np.where(~e_ok, 0.0, np.where(~a_ok, np.clip(f / safe_e, 0.0, 1.0), t))
    c1 = p1 + d1 * s[..., None]
    c2 = p2 + d2 * t[..., None]
    dist = np.linalg.norm(c1 - c2, axis=-1)
    if parallel.any():
        # (Nearly) parallel: the line solution is ill-conditioned, and s = 0 misses segments that converge on a
        # shared end. The closest pair then has an end of one segment in it: take the best of the four.
        ends = np.minimum(
            np.minimum(_to_segment(p1, p2, d2, safe_e), _to_segment(q1, p2, d2, safe_e)),
            np.minimum(_to_segment(p2, p1, d1, safe_a), _to_segment(q2, p1, d1, safe_a)),
        )
        dist = np.where(parallel & a_ok & e_ok, np.minimum(dist, ends), dist)
    return dist


def _to_segment(x: np.ndarray, p: np.ndarray, d: np.ndarray, dd: np.ndarray) -> np.ndarray:
    """Distance from points x to the segments p + t d, t in [0, 1] (``dd`` = d . d, nonzero)."""
    t = np.clip(np.einsum("...i,...i->...", x - p, d) / dd, 0.0, 1.0)
    return np.linalg.norm(x - (p + d * t[..., None]), axis=-1)
