"""Grasp candidates along a straight pipe, built directly (no planner), for the vehicle-model tests.

Grasp frame as in ``schemas.candidates``: origin on the pipe axis, z = approach (towards the
pipe), y = jaw closing direction, x = y x z along the pipe axis. Approach angle 0 is "from above": the approach
is world +z (NED down) projected perpendicular to the axis; positive angles turn it about the axis direction.
"""

from __future__ import annotations

import numpy as np

from schemas.candidates import Candidate, CandidateArrays, PackedCandidates
from schemas.geometry import Vector3, matrix_to_xyzw
from schemas.messages import GraspCandidates, PipeModel, ShapeKind

DEFAULT_PIPE_CENTRE = (2.0, 0.0, 3.0)  # NED world [m], the simulated scene's default
DEFAULT_PIPE_AXIS = (0.0, 1.0, 0.0)  # along world y (east)
DEFAULT_PIPE_LENGTH = 2.5  # [m]
DEFAULT_PIPE_RADIUS = 0.0375  # [m], 0.075 m diameter


def grasp_matrix(p_axis: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """(4, 4) T_frame_grasp at a point on the axis (3,), axis unit (3,), approach angle about the axis [rad]."""
    x = axis / np.linalg.norm(axis)
    down = np.array([0.0, 0.0, 1.0])
    u = down - x * (x @ down)
    if np.linalg.norm(u) < 1e-6:  # vertical pipe: use world x as the reference
        u = np.array([1.0, 0.0, 0.0]) - x * x[0]
    u /= np.linalg.norm(u)
    v = np.cross(x, u)
    z = np.cos(angle) * u + np.sin(angle) * v
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = p_axis
    return T


def pipe_candidates(
    centre: tuple[float, float, float] = DEFAULT_PIPE_CENTRE,
    axis: tuple[float, float, float] = DEFAULT_PIPE_AXIS,
    length: float = DEFAULT_PIPE_LENGTH,
    radius: float = DEFAULT_PIPE_RADIUS,
    n_axial: int = 21,
    angles: tuple[float, ...] = (0.0, -0.5, 0.5, -1.0, 1.0),
    end_margin: float = 0.1,
    standoff: float = 0.15,
    frame_id: str = "world",
    seq: int = 0,
) -> GraspCandidates:
    """n_axial x len(angles) candidates spread evenly along the pipe, ``end_margin`` from each end."""
    c = np.asarray(centre, dtype=float)
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    e0, e1 = c - 0.5 * length * a, c + 0.5 * length * a
    ids, grasp, q, pregrasp, axial, angle, com = [], [], [], [], [], [], []
    for i, s in enumerate(np.linspace(end_margin, length - end_margin, n_axial)):
        for j, ang in enumerate(angles):
            T = grasp_matrix(e0 + s * a, a, ang)
            ids.append(i * len(angles) + j)
            grasp.append(T[:3, 3])
            q.append(matrix_to_xyzw(T[:3, :3]))
            pregrasp.append(T[:3, 3] - standoff * T[:3, 2])
            axial.append(float(s))
            angle.append(float(ang))
            com.append(1.0 - abs(s - 0.5 * length) / (0.5 * length))
    n = len(ids)
    cands = CandidateArrays.of(
        ids=ids,
        grasp_xyz=np.reshape(grasp, (n, 3)),
        grasp_q_xyzw=np.reshape(q, (n, 4)),
        pregrasp_xyz=np.reshape(pregrasp, (n, 3)),
        pregrasp_q_xyzw=np.reshape(q, (n, 4)),
        axial=axial,
        angle=angle,
        width=np.full(n, 2 * radius + 0.01),
        support=np.ones(n),
        fit=np.ones(n),
        com=com,
        normal=np.ones(n),
        total=0.5 + 0.5 * np.asarray(com),
    )
    pipe = PipeModel(
        shape=ShapeKind.CYLINDER,
        method="fit",
        axis_point=Vector3.of(c),
        axis_direction=Vector3.of(a),
        radius=radius,
        length=length,
        ends=(Vector3.of(e0), Vector3.of(e1)),
        center_of_mass=Vector3.of(c),
        visible_arc=np.pi,
        residual=0.0,
        inlier_ratio=1.0,
        point_count=1000,
    )
    return GraspCandidates(frame_id=frame_id, seq=seq, pipe=pipe, candidates=PackedCandidates.of(cands))


def moved_candidates(cands: GraspCandidates, dx: float) -> GraspCandidates:
    """The same candidate ids with every grasp and pre-grasp moved ``dx`` along world x (next seq)."""

    a = cands.arrays()
    step = np.array([dx, 0.0, 0.0])
    moved = a.replace(grasp_xyz=a.grasp_xyz + step, pregrasp_xyz=a.pregrasp_xyz + step)
    return cands.model_copy(update={"candidates": PackedCandidates.of(moved), "seq": cands.seq + 1})


def candidate(cands: GraspCandidates, candidate_id: int) -> Candidate:
    """The candidate with that id, as a view."""
    a = cands.arrays()
    return a.at(a.row(candidate_id))


def views(cands: GraspCandidates) -> list[Candidate]:
    """Every candidate, as views, in order."""
    a = cands.arrays()
    return [a.at(i) for i in range(len(a))]


def with_rows(cands: GraspCandidates, rows: slice | list[int] | np.ndarray) -> GraspCandidates:
    """The same message holding only the candidates at ``rows``."""
    a = cands.arrays()
    picked = a.take(np.arange(len(a))[rows])
    return cands.model_copy(update={"candidates": PackedCandidates.of(picked)})
