"""Numerical inverse kinematics of the Bravo 7 for full 6-DoF tool poses, within joint limits.

Method: batched damped least squares (Levenberg–Marquardt with the error-dependent damping of Sugihara 2011,
A = JᵀWJ + (E + b)·I), every target and every seed solved at once in numpy, joint limits enforced by projecting
each step onto the limit box. The wrist roll (axis_b) is continuous and is wrapped to [0, 2pi) at the end.
Every seed first gets its wrist roll turned so that the tool x axis lines up with the target's (the tool point
lies on the roll axis, so this changes no position).

A parallel-jaw grasp rotated 180 deg about its approach (tool z) is the same grasp; with ``symmetric=True`` the
solver tries the flipped target for whatever the original did not solve and says which one it used.

All poses are T_base_tool in the arm base frame; joints are in the URDF convention (see kinematics.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from agents.kinematics import Bravo7Kinematics, wrap_2pi

R_FLIP = np.diag([-1.0, -1.0, 1.0, 1.0])  # (4, 4) rotation by pi about the tool z (approach)


@dataclass(frozen=True)
class IKOptions:
    """Solver settings; tolerances are the success criteria."""

    position_tolerance: float = 1e-3  # [m]
    orientation_tolerance: float = float(np.deg2rad(0.5))  # [rad]
    max_iterations: int = 60
    orientation_weight: float = 0.3  # [m/rad], scales orientation residuals against position ones
    damping_bias: float = 1e-5  # b in the LM damping
    max_step: float = 0.5  # largest joint step per iteration [rad]
    stall_iterations: int = 8  # give a seed up after this many iterations without 2 % progress
    symmetric: bool = True  # also try the grasp rotated by pi about its approach
    random_seeds: int = 32  # extra random seeds for targets the given seeds did not solve
    canned: bool = True  # also try the canned seeds for those
    rng_seed: int = 0


@dataclass(frozen=True)
class IKResult:
    """Outcome of one IK solve; ``joints`` is None when ``success`` is False (best effort in ``best_joints``)."""

    success: bool
    joints: np.ndarray | None  # (6,) URDF convention [rad]
    best_joints: np.ndarray  # (6,) the closest solution found, even when failing
    position_error: float  # [m]
    orientation_error: float  # [rad]
    manipulability: float  # Yoshikawa measure at best_joints
    flipped: bool  # the solution reaches the target rotated by pi about its approach
    reason: str  # why not, with numbers; empty on success


def pose_errors(T_target: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4, 4) x (N, 4, 4) -> position error (N,) [m] and rotation angle between them (N,) [rad]."""
    dp = np.linalg.norm(T_target[:, :3, 3] - T[:, :3, 3], axis=1)
    R = np.einsum("nji,njk->nik", T_target[:, :3, :3], T[:, :3, :3])
    ang = np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
    return dp, ang


def rotvec_batch(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices -> (N, 3) rotation vectors (axis x angle, angle in [0, pi]).

    Below 150 deg the vector is the skew part scaled by angle / sin(angle) (well conditioned there); above, the
    axis comes from the symmetric part, through the unit quaternion with the largest component divided by
    (Shepperd's choice). The matrices must be orthonormal (products of the chain's rotations are):
    none of scipy's re-orthonormalisation is needed, which made it the IK loop's costliest call.
    """
    R = np.asarray(R, dtype=float)
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    skew = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    cos = np.clip(0.5 * (tr - 1.0), -1.0, 1.0)
    angle = np.arccos(cos)
    sin = np.sqrt(np.maximum(0.0, 1.0 - cos * cos))
    scale = np.where(angle < 1e-6, 0.5 + angle * angle / 12.0, 0.5 * angle / np.maximum(sin, 1e-300))
    out = skew * scale[:, None]
    wide = np.flatnonzero(cos < np.cos(np.radians(150.0)))
    if wide.size:
        out[wide] = _rotvec_wide(R[wide], tr[wide])
    return out


def _rotvec_wide(R: np.ndarray, tr: np.ndarray) -> np.ndarray:
    """Rotation vectors of large rotations via the quaternion (Shepperd's choice of the largest component)."""
    diag = np.stack([R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    k = np.argmax(diag, axis=1)
    rows = np.arange(R.shape[0])
    i, j, m = k, (k + 1) % 3, (k + 2) % 3
    t = 1.0 + 2.0 * diag[rows, i] - tr  # 4 q_i^2
    q = np.empty((R.shape[0], 4))  # x, y, z, w
    q[rows, i] = t
    q[rows, j] = R[rows, j, i] + R[rows, i, j]
    q[rows, m] = R[rows, m, i] + R[rows, i, m]
    q[:, 3] = R[rows, m, j] - R[rows, j, m]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0  # w >= 0: the angle in [0, pi]
    v = np.linalg.norm(q[:, :3], axis=1)
    return q[:, :3] * (2.0 * np.arctan2(v, q[:, 3]) / v)[:, None]


def align_roll(kin: Bravo7Kinematics, q: np.ndarray, T_target: np.ndarray) -> np.ndarray:
    """(N, 6) seeds -> seeds with the continuous wrist roll turned to match the target's tool x axis (N, 4, 4)."""
    q = np.array(q, dtype=float)
    F = kin.frames_batch(q)
    w = F[:, 5, :3, :3] @ kin.axes[5]  # roll axis, base frame
    x0, xt = F[:, 7, :3, 0], T_target[:, :3, 0]
    xt = xt - w * np.sum(xt * w, axis=1, keepdims=True)  # project onto the plane normal to the axis
    angle = np.arctan2(np.sum(w * np.cross(x0, xt), axis=1), np.sum(x0 * xt, axis=1))
    q[:, 5] = q[:, 5] + angle
    return q


def dls_batch(
    kin: Bravo7Kinematics, T_target: np.ndarray, q0: np.ndarray, opt: IKOptions
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve (N, 4, 4) targets from (N, 6) seeds; returns joints (N, 6), position and orientation errors (N,)."""
    q = kin.clip(np.array(q0, dtype=float))
    n = q.shape[0]
    pos_err, ori_err = np.full(n, np.inf), np.full(n, np.inf)
    best_cost, stall = np.full(n, np.inf), np.zeros(n, dtype=int)
    active = np.ones(n, dtype=bool)
    w2 = np.array([1.0, 1.0, 1.0, *([opt.orientation_weight**2] * 3)])
    for _ in range(opt.max_iterations + 1):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        F = kin.frames_batch(q[idx])
        T, Tt = F[:, 7], T_target[idx]
        e = np.empty((idx.size, 6))
        e[:, :3] = Tt[:, :3, 3] - T[:, :3, 3]
        e[:, 3:] = rotvec_batch(Tt[:, :3, :3] @ T[:, :3, :3].transpose(0, 2, 1))
        pos_err[idx] = np.linalg.norm(e[:, :3], axis=1)
        ori_err[idx] = np.linalg.norm(e[:, 3:], axis=1)
        E = 0.5 * np.sum(e * e * w2, axis=1)
        improved = 0.98 * best_cost[idx] > E
        best_cost[idx] = np.where(improved, E, best_cost[idx])
        stall[idx] = np.where(improved, 0, stall[idx] + 1)
        done = (pos_err[idx] < 0.2 * opt.position_tolerance) & (ori_err[idx] < 0.2 * opt.orientation_tolerance)
        done |= stall[idx] >= opt.stall_iterations
        active[idx[done]] = False
        keep = ~done
        idx, e, F, E = idx[keep], e[keep], F[keep], E[keep]
        if idx.size == 0:
            break
        J = kin.jacobian_batch(q[idx], F)
        JtW = J.transpose(0, 2, 1) * w2[None, None, :]
        A = JtW @ J + (E + opt.damping_bias)[:, None, None] * np.eye(6)
        dq = np.linalg.solve(A, (JtW @ e[:, :, None]))[:, :, 0]
        big = np.max(np.abs(dq), axis=1, keepdims=True)
        dq *= np.minimum(1.0, opt.max_step / np.maximum(big, 1e-12))
        q[idx] = kin.project(q[idx] + dq)
    if active.any():  # stopped by max_iterations after a step: measure the joints returned, not the ones before
        pos_err[active], ori_err[active] = pose_errors(T_target[active], kin.fk_batch(q[active]))
    return q, pos_err, ori_err


@lru_cache(maxsize=8)
def _max_reach(lower: tuple[float, ...], upper: tuple[float, ...]) -> float:
    """Sampled, then refined by a compass search in the limit box: each round tries a step of h up and down every
    joint from each of the best three configurations, keeps what reaches further and halves h when nothing does."""
    kin = Bravo7Kinematics(np.array(lower), np.array(upper))
    lo = np.where(kin.continuous, 0.0, kin.lower)
    hi = np.where(kin.continuous, 2 * np.pi, kin.upper)

    def reach(q: np.ndarray) -> np.ndarray:
        F = kin.frames_batch(q)
        return np.linalg.norm(F[:, 7, :3, 3] - F[:, 1, :3, 3], axis=1)

    q = np.random.default_rng(0).uniform(lo, hi, size=(20000, 6))
    d = reach(q)
    best = np.argsort(d)[-3:]
    q, d = q[best], d[best]
    steps = np.concatenate([np.eye(6), -np.eye(6)])  # (12, 6)
    h = 0.05 * (hi - lo)
    while h.max() > 1e-7:
        trial = np.clip(q[:, None, :] + steps[None] * h, lo, hi).reshape(-1, 6)
        dt = reach(trial).reshape(len(q), len(steps))
        k = dt.argmax(axis=1)
        better = dt[np.arange(len(q)), k] > d
        if not better.any():
            h = h / 2
            continue
        q[better] = trial.reshape(len(q), len(steps), 6)[better, k[better]]
        d[better] = dt[better, k[better]]
    return float(d.max())


def max_reach(kin: Bravo7Kinematics) -> float:
    """Largest shoulder-to-tool-point distance in one configuration within the limits [m] (cached)."""
    return float(_max_reach(tuple(kin.lower), tuple(kin.upper)))


def shoulder_distance(kin: Bravo7Kinematics, p_base: np.ndarray) -> np.ndarray:
    """(N, 3) points -> (N,) distance to the nearest shoulder position (a circle about the yaw axis) [m]."""
    c, _ = kin.yaw_axis()
    s = kin.shoulder()
    r_s = np.hypot(*(s - c)[:2])
    d = np.atleast_2d(p_base) - c
    return np.hypot(np.hypot(d[:, 0], d[:, 1]) - r_s, d[:, 2] - (s[2] - c[2]))


def canned_seeds(kin: Bravo7Kinematics) -> np.ndarray:
    """(K, 6) a few spread configurations used when no better seed is known."""
    mid = np.where(kin.continuous, np.pi, 0.5 * (np.nan_to_num(kin.lower) + np.nan_to_num(kin.upper)))
    seeds = [mid]
    for yaw in (0.5 * np.pi, np.pi, 1.5 * np.pi, 0.0):
        for f, e in ((1.2, 1.8), (2.0, 1.2)):
            seeds.append(np.array([yaw, f, e, np.pi, 1.6, np.pi]))
    return kin.clip(np.array(seeds))


def _attempt(
    kin: Bravo7Kinematics, T_target: np.ndarray, seeds: np.ndarray, opt: IKOptions
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Targets (N, 4, 4), seeds (N, S, 6) -> best joints (N, 6), pos/ori errors (N,), success (N,) bool.

    Among the seeds that succeed, the solution closest to seed 0 wins (continuity with the previous solution).
    """
    n, s = seeds.shape[:2]
    T_rep = np.repeat(T_target, s, axis=0)
    q0 = align_roll(kin, seeds.reshape(n * s, 6), T_rep)
    q, pe, oe = dls_batch(kin, T_rep, q0, opt)
    q, pe, oe = q.reshape(n, s, 6), pe.reshape(n, s), oe.reshape(n, s)
    ok = (pe <= opt.position_tolerance) & (oe <= opt.orientation_tolerance)
    dist = np.linalg.norm(_wrap_pi(q - seeds[:, :1]), axis=2)
    cost = np.where(ok, dist, 1e6 + pe / opt.position_tolerance + oe / opt.orientation_tolerance)
    best = np.argmin(cost, axis=1)
    rows = np.arange(n)
    return q[rows, best], pe[rows, best], oe[rows, best], ok[rows, best]


def _wrap_pi(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def solve_ik_batch(
    kin: Bravo7Kinematics,
    T_base_target: np.ndarray,
    seeds: np.ndarray | None = None,
    opt: IKOptions | None = None,
) -> list[IKResult]:
    """Solve N tool poses (N, 4, 4) in the arm base frame; ``seeds`` (N, S, 6) or (S, 6), best first.

    Rounds, each only for the targets still unsolved: the given seeds; the flipped grasp with the same seeds
    (when symmetric); canned and random seeds for both.
    """
    opt = opt or IKOptions()
    T = np.asarray(T_base_target, dtype=float).reshape(-1, 4, 4)
    n = T.shape[0]
    given_seeds = seeds is not None
    if seeds is None:
        seeds = canned_seeds(kin)
    seeds = np.asarray(seeds, dtype=float)
    if seeds.ndim == 2:
        seeds = np.broadcast_to(seeds, (n, *seeds.shape))
    T_flip = T @ R_FLIP
    q, pe, oe, ok = _attempt(kin, T, seeds, opt)
    flipped = np.zeros(n, dtype=bool)
    # With a continuous wrist roll the flipped grasp is the same solve with the roll turned by pi: no extra
    # rounds, just pick the roll nearer the first seed below. With a limited roll, solve the flipped target too.
    limited_roll = not bool(kin.continuous[5])
    rng = np.random.default_rng(opt.rng_seed)
    extra = np.concatenate([canned_seeds(kin)[: 99 if opt.canned else 0], kin.random_joints(rng, opt.random_seeds)])
    fallback = np.concatenate([seeds[:, :1], np.broadcast_to(extra, (n, *extra.shape))], axis=1)
    rounds = [(T_flip, seeds, True)] if opt.symmetric and limited_roll else []
    if extra.shape[0]:
        rounds.append((T, fallback, False))
        if opt.symmetric and limited_roll:
            rounds.append((T_flip, fallback, True))
    for targets, seed_set, is_flip in rounds:
        todo = np.flatnonzero(~ok)
        if todo.size == 0:
            break
        q2, pe2, oe2, ok2 = _attempt(kin, targets[todo], seed_set[todo], opt)
        score_old = pe[todo] / opt.position_tolerance + oe[todo] / opt.orientation_tolerance
        better = ok2 | (pe2 / opt.position_tolerance + oe2 / opt.orientation_tolerance < score_old)
        sel = todo[better]
        q[sel], pe[sel], oe[sel] = q2[better], pe2[better], oe2[better]
        ok[sel], flipped[sel] = ok2[better], is_flip
    if opt.symmetric and not limited_roll and given_seeds:
        turned = _wrap_pi(q[:, 5] + np.pi - seeds[:, 0, 5])
        use = np.flatnonzero(ok & (np.abs(turned) < np.abs(_wrap_pi(q[:, 5] - seeds[:, 0, 5]))))
        q[use, 5] += np.pi
        flipped[use] = True
        # the tool point sits 0.02 mm off the roll axis (the file's 1.5707): re-measure against the flipped grasp
        pe[use], oe[use] = pose_errors(T_flip[use], kin.fk_batch(q[use]))
    q[:, kin.continuous] = wrap_2pi(q[:, kin.continuous])
    manip = kin.manipulability_batch(q)
    reasons = _reasons(kin, T, pe, oe, ok, opt)
    return [
        IKResult(
            success=bool(ok[i]),
            joints=q[i].copy() if ok[i] else None,
            best_joints=q[i].copy(),
            position_error=float(pe[i]),
            orientation_error=float(oe[i]),
            manipulability=float(manip[i]),
            flipped=bool(flipped[i]),
            reason=reasons[i],
        )
        for i in range(n)
    ]


def _reasons(
    kin: Bravo7Kinematics, T: np.ndarray, pe: np.ndarray, oe: np.ndarray, ok: np.ndarray, opt: IKOptions
) -> list[str]:
    out = [""] * len(ok)
    bad = np.flatnonzero(~ok)
    if bad.size == 0:
        return out
    reach = max_reach(kin)
    dist = shoulder_distance(kin, T[bad, :3, 3])
    for i, d in zip(bad, dist, strict=True):
        if d > reach:
            out[i] = f"pose {d:.2f} m from the shoulder, reach {reach:.2f} m"
        elif oe[i] > opt.orientation_tolerance:
            out[i] = (
                f"orientation error {np.rad2deg(oe[i]):.1f} deg at best (position error {pe[i] * 1e3:.1f} mm, "
                f"{d:.2f} m from the shoulder) within the joint limits"
            )
        else:
            out[i] = f"position error {pe[i] * 1e3:.1f} mm at best ({d:.2f} m from the shoulder)"
    return out


def solve_ik(
    kin: Bravo7Kinematics,
    T_base_target: np.ndarray,
    seeds: np.ndarray | None = None,
    opt: IKOptions | None = None,
) -> IKResult:
    """One tool pose (4, 4) in the arm base frame; ``seeds`` (S, 6), e.g. the previous solution first."""
    s = None if seeds is None else np.asarray(seeds, dtype=float).reshape(1, -1, 6)
    return solve_ik_batch(kin, np.asarray(T_base_target).reshape(1, 4, 4), s, opt)[0]
