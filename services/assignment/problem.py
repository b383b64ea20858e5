"""The arm x candidate tables of one assignment, built from a GraspCandidates message and ReachReports.

Everything here is about the data, not the optimisation: which (arm, candidate) pairs are feasible on their own,
what each is worth, and the capsule distances between arms of different vehicles (computed on demand, a row
at a time, because most pairs never matter to the optimum).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from schemas.messages import ArmReach, CandidateReach, GraspCandidates, ObjectiveTerms, ReachReport
from services.assignment import InputError
from services.assignment.clearance import CapsuleArray, segment_distances, set_distances
from services.assignment.config import AssignmentConfig
from services.assignment.loads import ideal_support_fractions

TOL = 1e-9  # [m] slack allowed on every geometric limit


@dataclass(frozen=True)
class ArmInfo:
    """One arm of one vehicle as seen by the assignment."""

    vehicle: str
    arm: str
    vehicle_index: int
    shoulder: np.ndarray  # (3,) world [m]
    reach: float  # [m]

    @property
    def label(self) -> str:
        return f"{self.vehicle}/{self.arm}"


@dataclass
class ArmLinks:
    """Link capsules of one arm at every candidate: grasp and pre-grasp capsules together, padded to M."""

    a: np.ndarray  # (N, M, 3) world [m]
    b: np.ndarray  # (N, M, 3)
    r: np.ndarray  # (N, M) [m]
    valid: np.ndarray  # (N, M) bool

    def at(self, c: int) -> CapsuleArray:
        v = self.valid[c]
        return CapsuleArray(self.a[c][v], self.b[c][v], self.r[c][v])


@dataclass
class Problem:
    """Tables over k arms and N candidates. Rows follow ``arms``, columns the candidates' rows."""

    candidates: GraspCandidates
    config: AssignmentConfig
    arms: tuple[ArmInfo, ...]
    vehicles: tuple[str, ...]
    length: float  # visible pipe length [m]
    com_axial: float  # CoM position along the axis from ends[0] [m]
    axial: np.ndarray  # (N,) [m]
    score: np.ndarray  # (N,) in [0, 1]
    grasp_xyz: np.ndarray  # (N, 3) world [m]
    pregrasp_xyz: np.ndarray  # (N, 3) world [m]
    answers: list[ArmReach]  # [k] each arm's answers as reported
    answer_row: np.ndarray  # (k, N) int: the row of candidate n in arm k's answers, -1 where it has none
    reachable: np.ndarray  # (k, N) bool: reported reachable
    residual_ok: np.ndarray  # (k, N) bool: IK residual within max_position_error
    position_error: np.ndarray  # (k, N) [m]
    manipulability: np.ndarray  # (k, N)
    links: list[ArmLinks]  # [k]
    hulls: list[CapsuleArray]  # [V]
    unary: np.ndarray  # (k, V, N): arm links at a candidate to vehicle w's hull [m], +inf for its own vehicle
    hull_hull: np.ndarray  # (V, V) [m], +inf on the diagonal
    _rows: dict[tuple[int, int, int], np.ndarray] = field(default_factory=dict, repr=False)

    def answer(self, i: int, c: int) -> CandidateReach | None:
        """Arm i's answer for the candidate of row c, None when it gave none."""
        r = int(self.answer_row[i, c])
        return self.answers[i].answer(r) if r >= 0 else None

    @property
    def k(self) -> int:
        return len(self.arms)

    @property
    def n(self) -> int:
        return int(self.axial.shape[0])

    @property
    def offset(self) -> np.ndarray:
        """(N,) axial offset of each candidate from the centre of mass [m]."""
        return self.axial - self.com_axial

    @cached_property
    def bending(self) -> np.ndarray:
        """(N,) distance to the nearest of the k ideal support positions, as a fraction of the length."""
        ideal = np.asarray(ideal_support_fractions(self.k)) * self.length
        return np.abs(self.axial[:, None] - ideal[None, :]).min(axis=1) / max(self.length, 1e-9)

    @property
    def unary_ok(self) -> np.ndarray:
        """(k, N) bool: the arm's links at the candidate clear every other vehicle's hull."""
        return self.unary.min(axis=1) >= self.config.min_clearance - TOL

    @cached_property
    def feasible(self) -> np.ndarray:
        """(k, N) bool: the arm may take the candidate as far as it alone is concerned."""
        return self.reachable & self.residual_ok & self.unary_ok

    @cached_property
    def manipulability_norm(self) -> np.ndarray:
        """(k, N): manipulability over the arm's best among its reachable candidates, in [0, 1]."""
        m = np.where(self.reachable, self.manipulability, 0.0)
        best = m.max(axis=1, keepdims=True) if self.n else np.zeros((self.k, 1))
        return np.divide(m, best, out=np.zeros_like(m), where=best > 0)

    def utility(self) -> np.ndarray:
        """(k, N) the separable part of the objective: weighted quality + manipulability - bending."""
        w = self.config.weights
        return (
            w.quality * self.score[None, :]
            + w.manipulability * self.manipulability_norm
            - w.bending * self.bending[None, :]
        )

    def link_row(self, i: int, c: int, j: int) -> np.ndarray:
        """(N,) distance between arm i's links at candidate c and arm j's links at each feasible candidate [m].

        +inf where arm j cannot take the candidate anyway.
        """
        key = (i, c, j)
        row = self._rows.get(key)
        if row is None:
            cols = np.nonzero(self.feasible[j])[0]
            Lj = self.links[j]
            row = np.full(self.n, np.inf)
            row[cols] = set_distances(Lj.a[cols], Lj.b[cols], Lj.r[cols], self.links[i].at(c), Lj.valid[cols])
            self._rows[key] = row
        return row

    def link_table(self, i: int, cands_i: np.ndarray, j: int, cands_j: np.ndarray) -> np.ndarray:
        """(len(cands_i), len(cands_j)) link-to-link distances between arm i and arm j at those candidates [m]."""
        Li, Lj = self.links[i], self.links[j]
        a, b = np.asarray(cands_i, dtype=int), np.asarray(cands_j, dtype=int)
        d = segment_distances(
            Li.a[a][:, None, :, None], Li.b[a][:, None, :, None], Lj.a[b][None, :, None], Lj.b[b][None, :, None]
        )
        d = d - Li.r[a][:, None, :, None] - Lj.r[b][None, :, None, :]
        valid = Li.valid[a][:, None, :, None] & Lj.valid[b][None, :, None, :]
        return np.where(valid, d, np.inf).min(axis=(2, 3), initial=np.inf)

    def link_pairs(self, i: int, cands_i: np.ndarray, j: int, cands_j: np.ndarray) -> np.ndarray:
        """(B,) link-to-link distance of arm i at cands_i[b] and arm j at cands_j[b], pair by pair [m]."""
        Li, Lj = self.links[i], self.links[j]
        a, b = np.asarray(cands_i, dtype=int), np.asarray(cands_j, dtype=int)
        d = segment_distances(Li.a[a][:, :, None], Li.b[a][:, :, None], Lj.a[b][:, None], Lj.b[b][:, None])
        d = d - Li.r[a][:, :, None] - Lj.r[b][:, None, :]
        valid = Li.valid[a][:, :, None] & Lj.valid[b][:, None, :]
        return np.where(valid, d, np.inf).min(axis=(1, 2), initial=np.inf)

    def terms(self, choice: dict[int, int]) -> ObjectiveTerms:
        """The objective of a choice {arm index: candidate index}, term by term (see ``milp.py``)."""
        w = self.config.weights
        arms = sorted(choice)
        cands = np.array([choice[i] for i in arms], dtype=int)
        quality = w.quality * float(self.score[cands].sum())
        manip = w.manipulability * float(self.manipulability_norm[arms, cands].sum())
        bending = -w.bending * float(self.bending[cands].sum())
        load = -w.load_sharing * abs(float(self.offset[cands].sum())) / max(self.length, 1e-9)
        return ObjectiveTerms(
            quality=quality,
            load_sharing=load,
            bending=bending,
            manipulability=manip,
            total=quality + manip + bending + load,
        )

    def vehicle_clearance(self, v: int, w: int, choice: dict[int, int]) -> float:
        """Distance between vehicles v and w (hulls and links) for a choice {arm index: candidate index} [m]."""
        d = float(self.hull_hull[v, w])
        for i, c in choice.items():
            vi = self.arms[i].vehicle_index
            if vi == v:
                d = min(d, float(self.unary[i, w, c]))
            elif vi == w:
                d = min(d, float(self.unary[i, v, c]))
        for i, c in choice.items():
            for j, b in choice.items():
                if self.arms[i].vehicle_index == v and self.arms[j].vehicle_index == w:
                    d = min(d, float(self.link_pairs(i, np.array([c]), j, np.array([b]))[0]))
        return d


def _xyz(v: object) -> list[float]:
    return [v.x, v.y, v.z]  # type: ignore[attr-defined]


def build_problem(candidates: GraspCandidates, reports: Sequence[ReachReport], config: AssignmentConfig) -> Problem:
    """Tables for ``reports`` (already restricted to the vehicles taking part). Raises InputError."""
    if candidates.frame_id != "world":
        raise InputError(
            f"candidates are in frame {candidates.frame_id!r}; the assignment needs 'world' (reach reports are)"
        )
    try:
        cand = candidates.arrays()  # validated when decoded; a model made without validation fails here
    except ValueError as exc:
        raise InputError(f"candidates: {exc}") from None
    names = [r.vehicle for r in reports]
    if len(set(names)) != len(names):
        raise InputError(f"more than one reach report for a vehicle: {sorted(names)}")
    pipe = candidates.pipe
    e0 = np.array(_xyz(pipe.ends[0]))
    u = np.array(_xyz(pipe.axis_direction))
    com_axial = float((np.array(_xyz(pipe.center_of_mass)) - e0) @ u)
    n = len(cand)
    index = _Index(cand.ids)
    arms: list[ArmInfo] = []
    answers: list[ArmReach] = []
    answer_rows: list[np.ndarray] = []
    links: list[ArmLinks] = []
    reachable_rows: list[np.ndarray] = []
    error_rows: list[np.ndarray] = []
    manip_rows: list[np.ndarray] = []
    for v, rep in enumerate(reports):
        arm_names = [a.arm for a in rep.arms]
        if len(set(arm_names)) != len(arm_names):
            raise InputError(f"vehicle {rep.vehicle} reports arm names twice: {arm_names}")
        for a in rep.arms:
            arms.append(ArmInfo(rep.vehicle, a.arm, v, np.array(_xyz(a.shoulder)), float(a.reach)))
            got = a.answers.arrays()
            cols = index.rows(got.candidate_id)
            known = cols >= 0
            row = np.full(n, -1, dtype=np.int64)
            row[cols[known]] = np.flatnonzero(known)
            answers.append(a)
            answer_rows.append(row)
            reachable_rows.append(_gather(got.reachable, row, False).astype(bool))
            error_rows.append(_gather(got.position_error, row, np.inf))
            manip_rows.append(_gather(got.manipulability, row, 0.0))
            links.append(_links(a, reachable_rows[-1], index))
    k = len(arms)
    reachable = np.array(reachable_rows, dtype=bool).reshape(k, n)
    err = np.array(error_rows, dtype=float).reshape(k, n)
    manip = np.array(manip_rows, dtype=float).reshape(k, n)
    hulls = [CapsuleArray.of(r.hull) for r in reports]
    nv = len(reports)
    hull_hull = np.full((nv, nv), np.inf)
    for v in range(nv):
        for w in range(v + 1, nv):
            hull_hull[v, w] = hull_hull[w, v] = _min_pair(hulls[v], hulls[w])
    residual_ok = err <= config.max_position_error + TOL
    unary = np.full((k, nv, n), np.inf)
    for i, arm in enumerate(arms):
        cols = np.nonzero(reachable[i] & residual_ok[i])[0]
        L = links[i]
        for w in range(nv):
            if w != arm.vehicle_index:
                unary[i, w, cols] = set_distances(L.a[cols], L.b[cols], L.r[cols], hulls[w], L.valid[cols])
    return Problem(
        candidates=candidates,
        config=config,
        arms=tuple(arms),
        vehicles=tuple(names),
        length=float(pipe.length),
        com_axial=com_axial,
        axial=cand.axial,
        score=cand.total,
        grasp_xyz=cand.grasp_xyz,
        pregrasp_xyz=cand.pregrasp_xyz,
        answers=answers,
        answer_row=np.array(answer_rows, dtype=np.int64).reshape(k, n),
        reachable=reachable,
        residual_ok=residual_ok,
        position_error=err,
        manipulability=manip,
        links=links,
        hulls=hulls,
        unary=unary,
        hull_hull=hull_hull,
    )


def _min_pair(A: CapsuleArray, B: CapsuleArray) -> float:
    if len(A) == 0 or len(B) == 0:
        return float("inf")
    d = segment_distances(A.a[:, None], A.b[:, None], B.a[None], B.b[None]) - A.r[:, None] - B.r[None]
    return float(d.min())


class _Index:
    """Candidate id -> row, vectorised (ids distinct)."""

    def __init__(self, ids: np.ndarray) -> None:
        self.order = np.argsort(ids, kind="stable")
        self.sorted = ids[self.order]

    def rows(self, ids: np.ndarray) -> np.ndarray:
        """(M,) rows of ``ids``, -1 where an id is not a candidate."""
        if self.sorted.size == 0:
            return np.full(ids.shape, -1, dtype=np.int64)
        pos = np.clip(np.searchsorted(self.sorted, ids), 0, self.sorted.size - 1)
        return np.where(self.sorted[pos] == ids, self.order[pos], -1)


def _gather(values: np.ndarray, row: np.ndarray, missing: float) -> np.ndarray:
    """``values[row]`` as float, ``missing`` where row is -1 (no answer)."""
    out = np.full(row.shape, missing, dtype=float)
    has = row >= 0
    out[has] = values[row[has]]
    return out


def _links(arm: ArmReach, reachable: np.ndarray, index: _Index) -> ArmLinks:
    """The grasp + pre-grasp link capsules of every reachable candidate as padded (N, 2L) arrays."""
    n, n_links = reachable.shape[0], len(arm.link_names)
    m = 2 * n_links
    a = np.zeros((n, m, 3))
    b = np.zeros((n, m, 3))
    rad = np.zeros((n, m))
    valid = np.zeros((n, m), dtype=bool)
    if arm.links is not None and arm.links.count:
        rec = arm.links.to_records()
        ci = index.rows(rec["candidate_id"].astype(np.int64))
        keep = ci >= 0
        keep[keep] = reachable[ci[keep]]
        rows, slots = ci[keep], (rec["phase"][keep].astype(int) * n_links + rec["link"][keep].astype(int))
        a[rows, slots] = np.column_stack([rec["ax"][keep], rec["ay"][keep], rec["az"][keep]])
        b[rows, slots] = np.column_stack([rec["bx"][keep], rec["by"][keep], rec["bz"][keep]])
        rad[rows, slots] = rec["radius"][keep]
        valid[rows, slots] = True
    return ArmLinks(a, b, rad, valid)
