"""Reach Bravo 7 forward kinematics, geometric Jacobian and manipulability.

The joint chain is the URDF of ``reference/vehicle_facts.md`` (``bravo_7_example_with_camera.urdf``): each
joint's origin is given in its parent link, rotations are R = Rz(yaw)·Ry(pitch)·Rx(roll), and a revolute joint
turns its child link about ``axis`` after the origin transform. The numbers below are the file's numbers
verbatim, including its 3.14159 for pi and 1.5707 for pi/2 (the differences from true pi are below 1e-4 rad,
0.02 mm at the tool), so our frames agree with a ROS TF tree built from the same file.

All joint angles here are in the URDF convention. The arm's reported convention (the real arm reports joints in
[0, 2pi) with per-joint zero offsets) is handled by :func:`to_reported` / :func:`from_reported`.

Tool frame: origin 0.10 m from the jaw base link along its x (the jaw's pointing direction, which is also the
wrist-roll axis), z_tool = x_jaw (approach), y_tool = y_jaw (closing, an assumption: the facts do not say which
jaw-base axis the fingers close along; since the wrist roll is continuous and spins about the approach, that
choice only shifts the wrist-roll angle by a constant), x_tool = y_tool x z_tool. This matches the grasp frame of
the candidates (``schemas.candidates``). The tool point lies on the wrist-roll axis (to 0.02 mm, the 1.5707).

Derived lengths (tests/test_kinematics.py): shoulder 0.046 m off the yaw axis and 0.144 m above the mounting
face, upper arm 0.290 m, elbow to wrist pitch 0.158 m (forearm roll at 0), wrist pitch to jaw base 0.224 m.
The facts' "largest distance from the shoulder, 0.784 m to the jaw base and 0.883 m to the tool point" are
reproduced as distances from the shoulder's position at yaw 0, a fixed point, over all configurations; within
one configuration the shoulder-to-jaw-base distance is at most 0.692 m and shoulder-to-tool 0.791 m (the yaw
swings the shoulder round its 0.046 m circle: 0.784 - 0.692 = 2 x 0.046).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

PI_FILE = 3.14159  # the URDF's pi
HALF_PI_FILE = 1.5707  # the URDF's pi/2

JOINT_NAMES = ("axis_g", "axis_f", "axis_e", "axis_d", "axis_c", "axis_b")
FRAME_NAMES = (*JOINT_NAMES, "jaw_base", "tool")
"""Frames returned by the FK, in order: the six joint (child link) frames, the jaw base link, the tool point."""

TOOL_OFFSET = 0.10  # tool point from the jaw base link along its x [m]


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(3, 3) R = Rz(yaw)·Ry(pitch)·Rx(roll), the URDF convention."""
    cr, sr, cp, sp, cy, sy = (
        np.cos(roll),
        np.sin(roll),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(yaw),
        np.sin(yaw),
    )
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def rpy_of_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a rotation matrix, the inverse of :func:`rpy_matrix` with pitch in [-pi/2, pi/2].
    At pitch +-pi/2 only yaw -+ roll is defined: roll is then 0 and yaw takes the whole turn."""
    R = np.asarray(R, dtype=float)
    pitch = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    if np.hypot(R[0, 0], R[1, 0]) < 1e-9:  # gimbal lock
        return 0.0, pitch, float(np.arctan2(-R[0, 1], R[1, 1]))
    return float(np.arctan2(R[2, 1], R[2, 2])), pitch, float(np.arctan2(R[1, 0], R[0, 0]))


def transform(xyz: tuple[float, float, float], rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """(4, 4) homogeneous transform T(xyz; rpy)."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(*rpy)
    T[:3, 3] = xyz
    return T


@dataclass(frozen=True)
class JointSpec:
    """One revolute joint: origin in the parent link, axis in the child link, limits, fixed transform after."""

    name: str
    origin: np.ndarray  # (4, 4) T_parent_joint
    axis: np.ndarray  # (3,) unit axis
    lower: float  # [rad], -inf when continuous
    upper: float  # [rad], +inf when continuous
    after: np.ndarray  # (4, 4) child link -> next joint's parent link

    @property
    def continuous(self) -> bool:
        return not (np.isfinite(self.lower) and np.isfinite(self.upper))


def bravo7_chain() -> tuple[JointSpec, ...]:
    """The Bravo 7 joint chain, base to tip, from the facts table (URDF numbers verbatim)."""
    z_neg, y_neg = np.array([0.0, 0.0, -1.0]), np.array([0.0, -1.0, 0.0])
    forearm_after = transform((0.0408, 0.0, -0.09385), (PI_FILE, 0.0, 0.0))
    return (
        JointSpec("axis_g", transform((0.0665, 0.0, 0.08), (0.0, 0.0, PI_FILE)), z_neg, 0.0, 6.3, np.eye(4)),
        JointSpec(
            "axis_f",
            transform((0.046, 0.0, 0.0642)),
            y_neg,
            0.0,
            3.2,
            transform((0.046, 0.0, -0.05055), (PI_FILE, 0.0, PI_FILE)) @ transform((0.0, 0.0, 0.182)),
        ),
        JointSpec("axis_e", transform((0.042, 0.0, 0.0578)), y_neg, 0.0, 3.2, forearm_after),
        JointSpec(
            "axis_d",
            transform((0.0, 0.0, 0.0005)),
            z_neg,
            0.0,
            6.2,
            transform((0.0, 0.0, 0.0056), (0, 0, PI_FILE)),
        ),
        JointSpec("axis_c", transform((0.042, 0.0, 0.0578)), y_neg, 0.0, 3.2, forearm_after),
        JointSpec(
            "axis_b",
            transform((0.0, 0.0, 0.0005)),
            z_neg,
            -np.inf,
            np.inf,
            transform((0.0, 0.0, 0.0056), (0.0, 0.0, -HALF_PI_FILE))
            @ transform((0.0, 0.0, 0.120), (-HALF_PI_FILE, -HALF_PI_FILE, 0.0)),
        ),
    )


def _T_jaw_tool() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # columns: x, y, z of the tool
    T[0, 3] = TOOL_OFFSET
    return T


def _matmul(R: np.ndarray, M: np.ndarray) -> np.ndarray:
    """(N, 3, 3) @ (3, 3)."""
    return np.matmul(R, M)


def _matvec(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, 3, 3) @ (3,) -> (N, 3)."""
    return R[:, :, 0] * v[0] + R[:, :, 1] * v[1] + R[:, :, 2] * v[2]


def _rotate_columns(R: np.ndarray, k: int, theta: np.ndarray) -> np.ndarray:
    """(N, 3, 3) R -> R · Rot(e_k, theta) for angles theta (N,), by mixing the two columns other than k."""
    i, j = (k + 1) % 3, (k + 2) % 3
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    out = np.empty_like(R)
    out[:, :, k] = R[:, :, k]
    out[:, :, i] = c * R[:, :, i] + s * R[:, :, j]
    out[:, :, j] = c * R[:, :, j] - s * R[:, :, i]
    return out


class Bravo7Kinematics:
    """Forward kinematics of one Bravo 7 with given joint limits (URDF convention, radians)."""

    n_joints = 6

    def __init__(self, lower: np.ndarray | None = None, upper: np.ndarray | None = None) -> None:
        self.chain = bravo7_chain()
        self.lower = np.array([j.lower for j in self.chain]) if lower is None else np.asarray(lower, float)
        self.upper = np.array([j.upper for j in self.chain]) if upper is None else np.asarray(upper, float)
        if self.lower.shape != (6,) or self.upper.shape != (6,) or np.any(self.lower > self.upper):
            raise ValueError(f"joint limits must be 6 pairs with lower <= upper, got {self.lower}, {self.upper}")
        self.axes = np.stack([j.axis for j in self.chain])  # (6, 3), in each joint's child frame
        # pre[i]: constant transform from joint i-1's child frame to joint i's frame (before its rotation)
        self._pre = [self.chain[0].origin] + [
            self.chain[i - 1].after @ self.chain[i].origin for i in range(1, len(self.chain))
        ]
        self._T_b_tool = self.chain[-1].after @ _T_jaw_tool()
        self._T_b_jaw = self.chain[-1].after
        self._axis_index = [int(np.argmax(np.abs(a))) for a in self.axes]
        self._axis_sign = [float(np.sign(a[k])) for a, k in zip(self.axes, self._axis_index, strict=True)]
        if not all(abs(abs(a[k]) - 1.0) < 1e-12 for a, k in zip(self.axes, self._axis_index, strict=True)):
            raise ValueError("joint axes must be coordinate axes")

    @property
    def continuous(self) -> np.ndarray:
        """(6,) bool, joints without finite limits."""
        return ~(np.isfinite(self.lower) & np.isfinite(self.upper))

    def frames_batch(self, q: np.ndarray) -> np.ndarray:
        """Joint vectors (N, 6) -> (N, 8, 4, 4) frames in the arm base frame, ordered as FRAME_NAMES."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        n = q.shape[0]
        out = np.zeros((n, len(FRAME_NAMES), 4, 4))
        out[:, :, 3, 3] = 1.0
        R = np.tile(np.eye(3), (n, 1, 1))
        p = np.zeros((n, 3))
        for i in range(self.n_joints):
            pre = self._pre[i]
            p = p + _matvec(R, pre[:3, 3])
            R = _rotate_columns(_matmul(R, pre[:3, :3]), self._axis_index[i], self._axis_sign[i] * q[:, i])
            out[:, i, :3, :3] = R
            out[:, i, :3, 3] = p
        for slot, T_b in ((6, self._T_b_jaw), (7, self._T_b_tool)):
            out[:, slot, :3, :3] = _matmul(R, T_b[:3, :3])
            out[:, slot, :3, 3] = p + _matvec(R, T_b[:3, 3])
        return out

    def tool_batch(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 6) -> tool positions (N, 3) and rotations (N, 3, 3), base frame; leaner than frames_batch."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        R = np.tile(np.eye(3), (q.shape[0], 1, 1))
        p = np.zeros((q.shape[0], 3))
        for i in range(self.n_joints):
            p = p + _matvec(R, self._pre[i][:3, 3])
            R = _rotate_columns(_matmul(R, self._pre[i][:3, :3]), self._axis_index[i], self._axis_sign[i] * q[:, i])
        return p + _matvec(R, self._T_b_tool[:3, 3]), _matmul(R, self._T_b_tool[:3, :3])

    def frames(self, q: np.ndarray) -> np.ndarray:
        """One joint vector (6,) -> (8, 4, 4) frames in the arm base frame (scalar path, fewer numpy calls)."""
        q = np.asarray(q, dtype=float).reshape(6)
        out = np.empty((len(FRAME_NAMES), 4, 4))
        T = np.eye(4)
        for i in range(self.n_joints):
            c, s = np.cos(self._axis_sign[i] * q[i]), np.sin(self._axis_sign[i] * q[i])
            k = self._axis_index[i]
            a, b = (k + 1) % 3, (k + 2) % 3
            rot = np.eye(4)
            rot[a, a], rot[a, b], rot[b, a], rot[b, b] = c, -s, s, c
            T = T @ self._pre[i] @ rot
            out[i] = T
        out[6] = T @ self._T_b_jaw
        out[7] = T @ self._T_b_tool
        return out

    def fk(self, q: np.ndarray) -> np.ndarray:
        """(6,) -> (4, 4) T_base_tool."""
        return self.frames(q)[7]

    def fk_batch(self, q: np.ndarray) -> np.ndarray:
        """(N, 6) -> (N, 4, 4) T_base_tool."""
        return self.frames_batch(q)[:, 7]

    def jacobian_batch(self, q: np.ndarray, frames: np.ndarray | None = None) -> np.ndarray:
        """(N, 6) -> (N, 6, 6) geometric Jacobian at the tool point in the base frame, rows [v; omega]."""
        F = self.frames_batch(q) if frames is None else frames
        w = np.einsum("nijk,ik->nij", F[:, :6, :3, :3], self.axes)  # (N, 6, 3) joint axes, base frame
        r = F[:, 7, None, :3, 3] - F[:, :6, :3, 3]  # (N, 6, 3) joint -> tool
        J = np.empty((F.shape[0], 6, 6))
        J[:, :3, :] = np.cross(w, r).transpose(0, 2, 1)
        J[:, 3:, :] = w.transpose(0, 2, 1)
        return J

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """(6,) -> (6, 6) geometric Jacobian."""
        return self.jacobian_batch(np.asarray(q, dtype=float).reshape(1, 6))[0]

    def manipulability_batch(self, q: np.ndarray, frames: np.ndarray | None = None) -> np.ndarray:
        """(N, 6) -> (N,) Yoshikawa measure sqrt(det(J J^T)) (= |det J| for this square J)."""
        J = self.jacobian_batch(q, frames)
        return np.sqrt(np.clip(np.linalg.det(J @ J.transpose(0, 2, 1)), 0.0, None))

    def manipulability(self, q: np.ndarray) -> float:
        return float(self.manipulability_batch(np.asarray(q, dtype=float).reshape(1, 6))[0])

    def shoulder(self) -> np.ndarray:
        """(3,) shoulder (axis_f) centre in the base frame at yaw 0; it moves on a circle with the yaw."""
        return self.frames(self.clip(np.zeros(6)))[1, :3, 3]

    def yaw_axis(self) -> tuple[np.ndarray, np.ndarray]:
        """A point (3,) on the base-yaw axis and its unit direction (3,), base frame."""
        T = self.frames(self.clip(np.zeros(6)))[0]
        return T[:3, 3].copy(), T[:3, :3] @ self.axes[0]

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """(N, 6) or (6,) -> bool per vector."""
        q = np.atleast_2d(q)
        return np.all((q >= self.lower - tol) & (q <= self.upper + tol), axis=-1)

    def clip(self, q: np.ndarray) -> np.ndarray:
        return np.clip(q, self.lower, self.upper)

    def project(self, q: np.ndarray) -> np.ndarray:
        """Joint vectors (N, 6) or (6,) -> the physically nearest vectors within the limits.

        Like ``clip``, but an angle past one limit may be closer (modulo 2pi) to the other one: a forearm roll
        of 6.25 rad (limits 0 … 6.2) is 0.03 rad from 0 and 0.05 rad from 6.2, so it goes to 0.
        """
        q = np.asarray(q, dtype=float)
        direct = np.clip(q, self.lower, self.upper)
        best, best_d = direct, np.abs(_wrap_pi(direct - q))
        for k in (-1.0, 1.0):
            alt = np.clip(q + 2 * np.pi * k, self.lower, self.upper)
            d = np.abs(_wrap_pi(alt - q))
            better = d < best_d - 1e-12
            best, best_d = np.where(better, alt, best), np.where(better, d, best_d)
        return best

    def random_joints(self, rng: np.random.Generator, n: int, roll_range: float = 2 * np.pi) -> np.ndarray:
        """(n, 6) uniform joint vectors within the limits (continuous joints in [0, roll_range))."""
        lo = np.where(self.continuous, 0.0, self.lower)
        hi = np.where(self.continuous, roll_range, self.upper)
        return rng.uniform(lo, hi, size=(n, 6))


def _wrap_pi(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def wrap_2pi(q: np.ndarray) -> np.ndarray:
    """Angles -> [0, 2pi) (np.mod alone can return 2pi for tiny negative inputs)."""
    r = np.mod(q, 2 * np.pi)
    return np.where(r >= 2 * np.pi, 0.0, r)


def to_reported(q_urdf: ArrayLike, zero_offsets: ArrayLike) -> np.ndarray:
    """URDF joints -> the arm's reported convention, [0, 2pi): q_reported = wrap(q_urdf + offset)."""
    return wrap_2pi(np.asarray(q_urdf, dtype=float) + np.asarray(zero_offsets, dtype=float))


def from_reported(q_reported: ArrayLike, zero_offsets: ArrayLike, kin: Bravo7Kinematics) -> np.ndarray:
    """Reported joints -> URDF joints, choosing per joint the 2pi-equivalent angle inside the limits."""
    q = np.asarray(q_reported, dtype=float) - np.asarray(zero_offsets, dtype=float)
    out = q.copy()
    for k in (-1, 1, -2, 2):
        cand = q + 2 * np.pi * k
        bad = (out < kin.lower) | (out > kin.upper)
        good = (cand >= kin.lower) & (cand <= kin.upper)
        out = np.where(bad & good, cand, out)
    return out
