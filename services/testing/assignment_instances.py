"""Synthetic assignment instances: a pipe, grasp candidates along it and fake-but-consistent ReachReports.

Pure data for tests and benchmarks; no kinematics of the real arm. The pipe lies along world x (NED) at
``depth``; every vehicle faces east (yaw 90 deg) with its bow over the pipe. Each arm is a planar two-link
chain (upper arm, forearm) plus a jaw along the approach: a candidate is reachable when the two-link chain
reaches the wrist at both grasp and pre-grasp; manipulability is the two-link Yoshikawa measure l1 l2 |sin q2|.
Hulls are the three Girona 500 hull capsules (1.507 m x 0.306 m, Stonefish layout).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from schemas.candidates import CandidateArrays, PackedCandidates
from schemas.geometry import Capsule, Pose, Vector3, matrix_to_xyzw
from schemas.messages import (
    GRASP,
    PREGRASP,
    ArmReach,
    CandidateReach,
    GraspCandidates,
    PipeModel,
    ReachReport,
    ShapeKind,
    pack_links,
)

UPPER_ARM = 0.29  # [m] shoulder to elbow
FOREARM = 0.37  # [m] elbow to wrist
JAW = 0.22  # [m] wrist to tool point, along the approach
STANDOFF = 0.15  # [m] pre-grasp back-off along -approach
HULLS_BODY = ((-0.049, 0.0, 0.361), (-0.049, -0.35, -0.339), (-0.049, 0.35, -0.339))  # FRD [m]
HULL_CORE = 1.507 - 0.306  # [m] core segment length of a 1.507 m capsule of radius 0.153
HULL_RADIUS = 0.153


def make_candidates(
    rng: np.random.Generator, n: int, length: float, depth: float = 2.0, max_angle: float = 1.0, seq: int = 0
) -> GraspCandidates:
    """``n`` candidates at random axial positions in [0.03 L, 0.97 L] and approach angles within ``max_angle``."""
    axial = np.sort(rng.uniform(0.03 * length, 0.97 * length, n))
    angle = rng.uniform(-max_angle, max_angle, n)
    radius = 0.04
    grasp = np.column_stack([axial, np.zeros(n), np.full(n, depth)])
    approach = np.column_stack([np.zeros(n), -np.sin(angle), np.cos(angle)])  # towards the pipe, from above at 0
    x_axis = np.tile([1.0, 0.0, 0.0], (n, 1))
    R = np.stack([x_axis, np.cross(approach, x_axis), approach], axis=2)  # columns x, y = closing, z = approach
    q = np.array([matrix_to_xyzw(r) for r in R]).reshape(n, 4)
    sc = rng.uniform(0.2, 1.0, (n, 4))
    cands = CandidateArrays.of(
        ids=np.arange(n),
        grasp_xyz=grasp,
        grasp_q_xyzw=q,
        pregrasp_xyz=grasp - STANDOFF * approach,
        pregrasp_q_xyzw=q,
        axial=axial,
        angle=angle,
        width=np.full(n, 2 * radius + 0.01),
        support=sc[:, 0],
        fit=sc[:, 1],
        com=sc[:, 2],
        normal=sc[:, 3],
        total=np.clip(sc.mean(axis=1), 0, 1),
    )
    end0, end1 = np.array([0.0, 0.0, depth]), np.array([length, 0.0, depth])
    pipe = PipeModel(
        shape=ShapeKind.CYLINDER,
        method="fit",
        axis_point=Vector3.of((end0 + end1) / 2),
        axis_direction=Vector3(x=1.0, y=0.0, z=0.0),
        radius=radius,
        length=length,
        ends=(Vector3.of(end0), Vector3.of(end1)),
        center_of_mass=Vector3.of((end0 + end1) / 2),
        visible_arc=np.pi,
        residual=0.001,
        inlier_ratio=0.95,
        point_count=1000,
    )
    return GraspCandidates(seq=seq, pipe=pipe, candidates=PackedCandidates.of(cands))


def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _capsule(name: str, a: np.ndarray, b: np.ndarray, r: float) -> Capsule:
    return Capsule(name=name, a=Vector3.of(a), b=Vector3.of(b), radius=r)


def _chain(shoulder: np.ndarray, tool: np.ndarray, approach: np.ndarray) -> tuple[np.ndarray, float, float] | None:
    """Elbow (3,), two-link q2 and the wrist distance for a tool point, or None if the wrist is out of reach."""
    wrist = tool - JAW * approach
    v = wrist - shoulder
    dist = float(np.linalg.norm(v))
    if dist > UPPER_ARM + FOREARM or dist < abs(UPPER_ARM - FOREARM) or dist < 1e-9:
        return None
    cos_q2 = (dist**2 - UPPER_ARM**2 - FOREARM**2) / (2 * UPPER_ARM * FOREARM)
    q2 = float(np.arccos(np.clip(cos_q2, -1.0, 1.0)))
    along = (dist**2 + UPPER_ARM**2 - FOREARM**2) / (2 * dist)
    up = np.array([0.0, 0.0, -1.0])  # elbow bends upwards (NED: -z)
    perp = up - v * (up @ v) / dist**2
    norm = np.linalg.norm(perp)
    perp = perp / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])
    elbow = shoulder + v / dist * along + perp * np.sqrt(max(UPPER_ARM**2 - along**2, 0.0))
    return elbow, q2, dist


def make_report(
    vehicle: str,
    position: Sequence[float],
    candidates: GraspCandidates,
    arms: int = 1,
    rng: np.random.Generator | None = None,
    dropout: float = 0.0,
    link_radius: float = 0.06,
) -> ReachReport:
    """A ReachReport for a vehicle at ``position`` (world NED) facing east, with ``arms`` arms under its bow."""
    R = _rot_z(np.pi / 2)
    p_v = np.asarray(position, dtype=float)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p_v
    hull = tuple(
        _capsule(
            f"hull_{k}",
            p_v + R @ (np.asarray(c) - np.array([HULL_CORE / 2, 0.0, 0.0])),
            p_v + R @ (np.asarray(c) + np.array([HULL_CORE / 2, 0.0, 0.0])),
            HULL_RADIUS,
        )
        for k, c in enumerate(HULLS_BODY)
    )
    offsets = [0.0] if arms == 1 else list(np.linspace(-0.3, 0.3, arms))
    arm_reports = []
    for k, off in enumerate(offsets):
        shoulder = p_v + R @ np.array([0.74, off, 0.55])
        results = []
        links: list[tuple[int, int, int, np.ndarray, np.ndarray, float]] = []
        cand = candidates.arrays()
        approach = cand.approach()
        for c in range(len(cand)):
            cid, angle = int(cand.ids[c]), float(cand.angle[c])
            g, pg, ap = cand.grasp_xyz[c], cand.pregrasp_xyz[c], approach[c]
            at_grasp = _chain(shoulder, g, ap)
            at_pre = _chain(shoulder, pg, ap)
            dropped = rng is not None and dropout > 0 and rng.uniform() < dropout
            if at_grasp is None or at_pre is None or dropped:
                results.append(CandidateReach(candidate_id=cid, reachable=False, reason="wrist out of reach"))
                continue
            for phase, tool, (elbow, _q2, _) in ((GRASP, g, at_grasp), (PREGRASP, pg, at_pre)):
                wrist = tool - JAW * ap
                for link, (a, b, r) in enumerate(
                    ((shoulder, elbow, link_radius), (elbow, wrist, link_radius), (wrist, tool, link_radius * 0.8))
                ):
                    links.append((cid, phase, link, a, b, r))
            d = g - shoulder
            joints = (float(np.arctan2(d[1], d[0])), 0.5, float(at_grasp[1]), 0.0, 0.3, angle)
            pre_joints = (joints[0], 0.5, float(at_pre[1]), 0.0, 0.3, angle)
            results.append(
                CandidateReach(
                    candidate_id=cid,
                    reachable=True,
                    grasp_joints=joints,
                    pregrasp_joints=pre_joints,
                    manipulability=float(UPPER_ARM * FOREARM * abs(np.sin(at_grasp[1]))),
                    position_error=0.0,
                )
            )
        arm_reports.append(
            ArmReach.of(
                arm=f"arm{k}" if arms > 1 else "bravo",
                shoulder=Vector3.of(shoulder),
                reach=UPPER_ARM + FOREARM + JAW,
                results=results,
                joints=6,
                link_names=("upper", "fore", "jaw"),
                links=pack_links(
                    np.array([x[0] for x in links]),
                    np.array([x[1] for x in links]),
                    np.array([x[2] for x in links]),
                    np.array([x[3] for x in links]).reshape(-1, 3),
                    np.array([x[4] for x in links]).reshape(-1, 3),
                    np.array([x[5] for x in links]),
                ),
            )
        )
    return ReachReport(
        vehicle=vehicle,
        candidates_seq=candidates.seq,
        T_world_vehicle=Pose.of_matrix(T),
        hull=hull,
        arms=tuple(arm_reports),
    )


def make_instance(
    seed: int,
    n: int,
    arms_per_vehicle: Sequence[int] = (1, 1),
    length: float = 3.0,
    spacing: float | None = None,
    dropout: float = 0.1,
    max_angle: float = 1.0,
    link_radius: float = 0.06,
) -> tuple[GraspCandidates, list[ReachReport]]:
    """A pipe of ``length`` with ``n`` candidates and one vehicle per entry of ``arms_per_vehicle``.

    Vehicles hover 0.7 m south of the pipe at x spread evenly over the pipe (or ``spacing`` apart), their
    shoulders 0.55 m below the body origin, the body 1.0 m above the pipe axis.
    """
    rng = np.random.default_rng(seed)
    cands = make_candidates(rng, n, length, max_angle=max_angle)
    v = len(arms_per_vehicle)
    if spacing is None:
        xs = [length * (i + 0.5) / v for i in range(v)]
    else:
        xs = [length / 2 + spacing * (i - (v - 1) / 2) for i in range(v)]
    names = ["alpha", "beta", "gamma", "delta", "epsilon", "zeta"]
    reports = [
        make_report(names[i], (xs[i], -0.74, 1.0), cands, arms=a, rng=rng, dropout=dropout, link_radius=link_radius)
        for i, a in enumerate(arms_per_vehicle)
    ]
    return cands, reports
