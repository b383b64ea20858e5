"""Whether two cooperative plans are the same plan: every field that could move an arm, within stated tolerances.

Used by ``twingrasp replay --through-services`` to compare a replayed plan with the recorded one. Compared:
status, reasons, vehicles and missing vehicles; per arm the candidate, grasp and pre-grasp poses (position and
orientation), both joint solutions, axial position, load share, manipulability and score; every margin (the
same constraints, each value and limit); every objective term. Timings and the solver name are not compared.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from schemas.geometry import Pose
from schemas.messages import ArmAssignment, GraspAssignment


@dataclass(frozen=True)
class Tolerances:
    position: float = 1e-3  # m, grasp and pre-grasp origins
    angle: float = 1e-2  # rad, rotation between the grasp (pre-grasp) orientations
    joint: float = 1e-3  # rad, largest joint difference
    axial: float = 1e-3  # m
    share: float = 1e-3  # load share (0..1)
    margin: float = 1e-3  # m, each margin's value and limit
    value: float = 1e-3  # manipulability, score and each objective term: absolute, plus the same relative


TOLERANCES = Tolerances()


def rotation_angle(a: Pose, b: Pose) -> float:
    """Angle of the rotation taking a's orientation to b's [rad]."""
    qa = np.array([a.orientation.x, a.orientation.y, a.orientation.z, a.orientation.w])
    qb = np.array([b.orientation.x, b.orientation.y, b.orientation.z, b.orientation.w])
    dot = abs(float(qa @ qb)) / (float(np.linalg.norm(qa) * np.linalg.norm(qb)) or 1.0)
    return 2.0 * math.acos(min(1.0, dot))


def _close(a: float, b: float, tol: float) -> bool:
    return abs(a - b) <= tol * (1.0 + max(abs(a), abs(b)))


def _joints(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    if len(a) != len(b):
        return math.inf
    return float(np.max(np.abs(np.subtract(a, b)))) if a else 0.0


def _arm(name: str, a: ArmAssignment, b: ArmAssignment, tol: Tolerances) -> list[str]:
    diffs = []
    if a.candidate_id != b.candidate_id:
        diffs.append(f"{name}: candidate {a.candidate_id} -> {b.candidate_id}")
    for what, pa, pb in (
        ("grasp", a.T_world_grasp, b.T_world_grasp),
        ("pre-grasp", a.T_world_pregrasp, b.T_world_pregrasp),
    ):
        dp = float(np.linalg.norm(pa.position.to_numpy() - pb.position.to_numpy()))
        if dp > tol.position:
            diffs.append(f"{name}: {what} moved {dp * 1e3:.1f} mm (tolerance {tol.position * 1e3:g} mm)")
        da = rotation_angle(pa, pb)
        if da > tol.angle:
            diffs.append(f"{name}: {what} rotated {math.degrees(da):.2f} deg (tolerance {math.degrees(tol.angle):.2f})")
    for what, ja, jb in (
        ("grasp", a.grasp_joints, b.grasp_joints),
        ("pre-grasp", a.pregrasp_joints, b.pregrasp_joints),
    ):
        dq = _joints(ja, jb)
        if dq > tol.joint:
            diffs.append(f"{name}: {what} joints differ by up to {dq:.4f} rad (tolerance {tol.joint:g})")
    if abs(a.axial - b.axial) > tol.axial:
        diffs.append(f"{name}: axial position {a.axial:.4f} -> {b.axial:.4f} m")
    if abs(a.load_share - b.load_share) > tol.share:
        diffs.append(f"{name}: load share {a.load_share:.3f} -> {b.load_share:.3f}")
    for what in ("manipulability", "score"):
        va, vb = getattr(a, what), getattr(b, what)
        if not _close(va, vb, tol.value):
            diffs.append(f"{name}: {what} {va:.6f} -> {vb:.6f}")
    return diffs


def compare_plans(old: GraspAssignment | None, new: GraspAssignment | None, tol: Tolerances = TOLERANCES) -> list[str]:
    """Every difference between two plans that matters, one line each ([] when they are the same plan)."""
    if old is None or new is None:
        return [f"plan missing: recorded {old is not None}, replayed {new is not None}"]
    diffs = []
    if old.status != new.status:
        diffs.append(f"status {old.status.value} -> {new.status.value}")
    for what in ("reasons", "vehicles", "missing"):
        if getattr(old, what) != getattr(new, what):
            diffs.append(f"{what} {list(getattr(old, what))} -> {list(getattr(new, what))}")
    a_old = {(a.vehicle, a.arm): a for a in old.arms}
    a_new = {(a.vehicle, a.arm): a for a in new.arms}
    for key in sorted(set(a_old) | set(a_new)):
        a, b = a_old.get(key), a_new.get(key)
        name = f"{key[0]}/{key[1]}"
        if a is None or b is None:
            diffs.append(f"{name}: assigned {a is not None} -> {b is not None}")
        else:
            diffs.extend(_arm(name, a, b, tol))
    m_old = {m.constraint: m for m in old.margins}
    m_new = {m.constraint: m for m in new.margins}
    for c in sorted(set(m_old) | set(m_new)):
        ma, mb = m_old.get(c), m_new.get(c)
        if ma is None or mb is None:
            diffs.append(f"margin {c!r}: present {ma is not None} -> {mb is not None}")
        elif abs(ma.value - mb.value) > tol.margin or abs(ma.limit - mb.limit) > tol.margin:
            diffs.append(
                f"margin {c!r}: {ma.value:.4f} (limit {ma.limit:.4f}) -> {mb.value:.4f} (limit {mb.limit:.4f})"
            )
    if (old.objective is None) != (new.objective is None):
        diffs.append(f"objective present {old.objective is not None} -> {new.objective is not None}")
    elif old.objective is not None and new.objective is not None:
        for term in ("quality", "load_sharing", "bending", "manipulability", "total"):
            va, vb = getattr(old.objective, term), getattr(new.objective, term)
            if not _close(va, vb, tol.value):
                diffs.append(f"objective {term} {va:.6f} -> {vb:.6f}")
    return diffs
