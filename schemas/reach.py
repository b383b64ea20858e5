"""An arm's reach answers packed as arrays: one little-endian record per candidate asked about.

A vehicle answers every reach query with one answer per candidate and arm, hundreds per message at the
camera's rate. As separate models each answer cost a validated object on both ends (the assignment's decode of
the reports was a seventh of its time on a 15 Hz stream); packed, a report carries one base64 string per arm
and the assignment reads numpy columns. :class:`PackedReach` is the wire side, :class:`ReachArrays` the numpy
side, and :class:`CandidateReach` a plain view of one answer for the places that want one (the vehicle building
its answer, the command path's check, tools and tests).

Record fields: candidate_id uint32; reachable uint8 (1: grasp and pre-grasp both solved within joint limits);
manipulability (Yoshikawa measure at the grasp solution) and position_error (IK residual at the grasp [m])
float64; grasp_q0 .. grasp_q{J-1} and pregrasp_q0 .. pregrasp_q{J-1}, the joint solutions at the grasp and at
the pre-grasp [rad], float64, zero where the answer is not reachable. J, the arm's reported joint count, is the
number of grasp_q fields (0 when no answer was reachable).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from pydantic import PrivateAttr, model_validator

from schemas.arrays import ColumnsCache, NumericType, PackedPoints, check_field_types

_FIXED = {
    "candidate_id": NumericType.UINT32,
    "reachable": NumericType.UINT8,
    "manipulability": NumericType.FLOAT64,
    "position_error": NumericType.FLOAT64,
}
_JOINT = re.compile(r"(grasp|pregrasp)_q(\d+)")


@dataclass(frozen=True)
class CandidateReach:
    """Whether one arm reaches one candidate (its body there is in ``ArmReach.links``)."""

    candidate_id: int
    reachable: bool
    grasp_joints: tuple[float, ...] = ()  # joint solution at the grasp [rad] (reachable answers only)
    pregrasp_joints: tuple[float, ...] = ()  # joint solution at the pre-grasp [rad]
    manipulability: float = 0.0  # Yoshikawa measure at the grasp solution
    position_error: float = 0.0  # IK residual at the grasp [m]
    reason: str = ""  # when not reachable: why, with numbers


def reach_dtype(joints: int) -> np.dtype:
    """The record of an arm with ``joints`` reported joints."""
    return np.dtype(
        [("candidate_id", "<u4"), ("reachable", "u1"), ("manipulability", "<f8"), ("position_error", "<f8")]
        + [(f"grasp_q{j}", "<f8") for j in range(joints)]
        + [(f"pregrasp_q{j}", "<f8") for j in range(joints)]
    )


@dataclass(frozen=True)
class ReachArrays:
    """One arm's answers as columns, row r the r-th candidate asked about."""

    candidate_id: np.ndarray  # (R,) int64
    reachable: np.ndarray  # (R,) bool
    manipulability: np.ndarray  # (R,)
    position_error: np.ndarray  # (R,) [m]
    grasp_joints: np.ndarray  # (R, J) [rad], zero where not reachable
    pregrasp_joints: np.ndarray  # (R, J) [rad]

    def __len__(self) -> int:
        return int(self.candidate_id.size)

    @property
    def joints(self) -> int:
        return int(self.grasp_joints.shape[1])

    @classmethod
    def of_records(cls, rec: np.ndarray, joints: int) -> ReachArrays:
        def q(phase: str) -> np.ndarray:
            if not joints:
                return np.zeros((rec.size, 0))
            return np.stack([rec[f"{phase}_q{j}"].astype(np.float64) for j in range(joints)], axis=1)

        return cls(
            rec["candidate_id"].astype(np.int64),
            rec["reachable"].astype(bool),
            rec["manipulability"].astype(np.float64),
            rec["position_error"].astype(np.float64),
            q("grasp"),
            q("pregrasp"),
        )

    def at(self, r: int, reason: str = "") -> CandidateReach:
        """Row ``r`` as a CandidateReach (joints only on a reachable answer)."""
        ok = bool(self.reachable[r])
        return CandidateReach(
            candidate_id=int(self.candidate_id[r]),
            reachable=ok,
            grasp_joints=tuple(self.grasp_joints[r].tolist()) if ok else (),
            pregrasp_joints=tuple(self.pregrasp_joints[r].tolist()) if ok else (),
            manipulability=float(self.manipulability[r]),
            position_error=float(self.position_error[r]),
            reason=reason,
        )


class PackedReach(PackedPoints):
    """One arm's reach answers, one packed record per candidate asked about (fields in the module docstring)."""

    _columns: ColumnsCache[ReachArrays] = PrivateAttr(default_factory=ColumnsCache)

    @model_validator(mode="after")
    def _check_answers(self) -> PackedReach:
        have = {f.name: f.type for f in self.fields}
        joint_fields = {n for n in have if n not in _FIXED}
        unknown = sorted(n for n in joint_fields if not _JOINT.fullmatch(n))
        if unknown:
            raise ValueError(f"reach records have unknown fields {unknown}")
        check_field_types("reach", have, {**_FIXED, **dict.fromkeys(sorted(joint_fields), NumericType.FLOAT64)})
        joints = self.joints
        if joint_fields != {f"{p}_q{j}" for p in ("grasp", "pregrasp") for j in range(joints)}:
            raise ValueError(
                f"reach records' joint fields must be grasp_q0..q{joints - 1} and pregrasp_q0..q{joints - 1}, "
                f"got {sorted(joint_fields)}"
            )
        a = self.arrays()
        if (self.to_records()["reachable"] > 1).any():
            raise ValueError("reach records' reachable must be 0 or 1")
        values = np.column_stack([a.manipulability, a.position_error, a.grasp_joints, a.pregrasp_joints])
        if not np.isfinite(values).all():
            raise ValueError("reach records hold a value that is not finite")
        if (a.manipulability < 0).any() or (a.position_error < 0).any():
            raise ValueError("reach records hold a negative manipulability or position error")
        return self

    @property
    def joints(self) -> int:
        """The arm's reported joint count."""
        return sum(1 for f in self.fields if f.name.startswith("grasp_q"))

    def arrays(self) -> ReachArrays:
        """The answers as numpy columns (decoded once)."""
        return self._columns.get(self.data, lambda: ReachArrays.of_records(self.to_records(), self.joints))

    def __len__(self) -> int:
        return self.count

    @classmethod
    def of(cls, answers: Sequence[CandidateReach], joints: int | None = None) -> PackedReach:
        """Pack answers; ``joints`` defaults to the joint count of the reachable answers (0 without one).

        ValueError when a reachable answer's joints are not ``joints`` long, or an unreachable one carries
        joints (a solution is reported only where both poses solved)."""
        if joints is None:
            joints = next((len(r.grasp_joints) for r in answers if r.reachable), 0)
        rec = np.zeros(len(answers), dtype=reach_dtype(joints))
        grasp = np.zeros((len(answers), joints))
        pre = np.zeros((len(answers), joints))
        for k, r in enumerate(answers):
            if r.reachable:
                if len(r.grasp_joints) != joints or len(r.pregrasp_joints) != joints:
                    raise ValueError(
                        f"candidate {r.candidate_id}: a reachable answer needs {joints} grasp and pre-grasp joints, "
                        f"got {len(r.grasp_joints)} and {len(r.pregrasp_joints)}"
                    )
                grasp[k], pre[k] = r.grasp_joints, r.pregrasp_joints
            elif r.grasp_joints or r.pregrasp_joints:
                raise ValueError(f"candidate {r.candidate_id}: an unreachable answer carries joints")
        rec["candidate_id"] = [r.candidate_id for r in answers]
        rec["reachable"] = [r.reachable for r in answers]
        rec["manipulability"] = [r.manipulability for r in answers]
        rec["position_error"] = [r.position_error for r in answers]
        for j in range(joints):
            rec[f"grasp_q{j}"], rec[f"pregrasp_q{j}"] = grasp[:, j], pre[:, j]
        packed = PackedPoints.of_records(rec)
        return cls(point_stride=packed.point_stride, fields=packed.fields, data=packed.data)


# ------------------------------------------------------------------------------------------- older versions

_ANSWER_KEYS = {f.name for f in fields(CandidateReach)}


def _arm_from_v1(arm: dict[str, Any]) -> dict[str, Any]:
    results = arm.get("results")
    if not isinstance(results, list):
        raise ValueError(f"arm {arm.get('arm')!r}: 'results' must be a list of answers, got {type(results).__name__}")
    answers = []
    for k, r in enumerate(results):
        unknown = sorted(set(r) - _ANSWER_KEYS) if isinstance(r, dict) else None
        if unknown is None or unknown:
            raise ValueError(f"arm {arm.get('arm')!r} answer {k}: not an answer of version 1 ({unknown or r!r})")
        joints = {key: tuple(r.get(key, ())) for key in ("grasp_joints", "pregrasp_joints")}
        answers.append(CandidateReach(**{**r, **joints}))
    reasons = tuple(a.reason for a in answers)
    out = {key: value for key, value in arm.items() if key != "results"}
    return {**out, "answers": PackedReach.of(answers), "reasons": reasons if any(reasons) else ()}


def reach_report_from_v1(obj: dict[str, Any]) -> dict[str, Any]:
    """A ReachReport of version 1 (each arm's answers a list of objects) as version 2."""
    arms = obj.get("arms")
    if not isinstance(arms, list) or not all(isinstance(a, dict) for a in arms):
        raise ValueError("ReachReport version 1: 'arms' must be a list of objects")
    return {**obj, "schema_version": 2, "arms": [_arm_from_v1(a) for a in arms]}


def solve_request_from_v2(obj: dict[str, Any]) -> dict[str, Any]:
    """A SolveRequest of version 2 (its reports ReachReport version 1) as version 3."""
    reports = obj.get("reports")
    if isinstance(reports, list):
        reports = [
            reach_report_from_v1(r) if isinstance(r, dict) and r.get("schema_version", 1) == 1 else r for r in reports
        ]
    return {**obj, "schema_version": 3, "reports": reports}
