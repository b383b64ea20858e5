"""Grasp candidates along a straight pipe, built directly (no planner), for the vehicle-model tests.

Grasp frame as in ``schemas.messages.GraspCandidate``: origin on the pipe axis, z = approach (towards the
pipe), y = jaw closing direction, x = y x z along the pipe axis. Approach angle 0 is "from above": the approach
is world +z (NED down) projected perpendicular to the axis; positive angles turn it about the axis direction.
"""

from __future__ import annotations

import numpy as np

from schemas.geometry import Pose, Vector3
from schemas.messages import GraspCandidate, GraspCandidates, GraspScores, PipeModel, ShapeKind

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
    cands = []
    for i, s in enumerate(np.linspace(end_margin, length - end_margin, n_axial)):
        for j, ang in enumerate(angles):
            T = grasp_matrix(e0 + s * a, a, ang)
            app = T[:3, 2]
            Tp = T.copy()
            Tp[:3, 3] -= standoff * app
            com = 1.0 - abs(s - 0.5 * length) / (0.5 * length)
            cands.append(
                GraspCandidate(
                    id=i * len(angles) + j,
                    T_frame_grasp=Pose.of_matrix(T),
                    approach=Vector3.of(app),
                    closing=Vector3.of(T[:3, 1]),
                    T_frame_pregrasp=Pose.of_matrix(Tp),
                    axial=float(s),
                    angle=float(ang),
                    width=2 * radius + 0.01,
                    scores=GraspScores(support=1.0, fit=1.0, com=com, normal=1.0, total=0.5 + 0.5 * com),
                )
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
    return GraspCandidates(frame_id=frame_id, seq=seq, pipe=pipe, candidates=tuple(cands))


def moved_candidates(cands: GraspCandidates, dx: float) -> GraspCandidates:
    """The same candidate ids with every grasp and pre-grasp moved ``dx`` along world x (next seq)."""

    def shift(p: Pose) -> Pose:
        T = p.to_matrix()
        T[0, 3] += dx
        return Pose.of_matrix(T)

    moved = tuple(
        c.model_copy(update={"T_frame_grasp": shift(c.T_frame_grasp), "T_frame_pregrasp": shift(c.T_frame_pregrasp)})
        for c in cands.candidates
    )
    return cands.model_copy(update={"candidates": moved, "seq": cands.seq + 1})
