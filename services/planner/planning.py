"""fit + candidates: the planner's whole pure core, one call per segmented cloud."""

from __future__ import annotations

import time

import numpy as np

from schemas.candidates import CandidateArrays, PackedCandidates
from schemas.messages import GraspCandidates, ShapeKind
from services.planner.candidates import candidate_set
from services.planner.config import PlannerConfig
from services.planner.fit import Method, fit_detailed


def plan(
    points: np.ndarray,
    config: PlannerConfig,
    method: Method = "fit",
    frame_id: str = "world",
    stamp: int = 0,
    seq: int = 0,
    pipe_stamp: int = 0,
    viewpoint: np.ndarray | None = None,
    origins: np.ndarray | None = None,
    baselines: np.ndarray | float | None = None,
) -> GraspCandidates:
    """Fit the pipe to (N, 3) points [m, ``frame_id``] and generate its grasp candidates.

    An empty, small, degenerate or non-cylindrical cloud, or a pipe the jaw cannot take, gives a
    GraspCandidates with no candidates and the reason in ``note`` (and in ``pipe.note``). Only a malformed
    array (not (N, 3) numbers) or a bad ``method`` raises
    (:class:`~services.planner.errors.PointArrayError`).
    ``viewpoint`` (3,) is the camera position in the same frame, if known (see :mod:`.candidates`);
    ``origins`` ((3,) or (N, 3)) where each point's camera ray started, for the fit along the rays;
    ``baselines`` (one or (N,)) the stereo baseline of each point's camera [m], 0 for other sensors.
    """
    t0 = time.perf_counter()
    pipe, detail = fit_detailed(points, config, method, origins, baselines)
    candidates: CandidateArrays
    if detail is None or pipe.shape != ShapeKind.CYLINDER:
        candidates, note = (
            CandidateArrays.empty(),
            f"not a pipe: {pipe.note}" if pipe.note else f"not a pipe (shape {pipe.shape.value})",
        )
    else:
        candidates, note = candidate_set(detail.points, pipe, config, viewpoint, detail)
    packed = PackedCandidates.of(candidates)
    return GraspCandidates(
        stamp=stamp,
        seq=seq,
        frame_id=frame_id,
        pipe=pipe,
        candidates=packed,
        pipe_stamp=pipe_stamp,
        seconds=time.perf_counter() - t0,
        note=note,
    )
