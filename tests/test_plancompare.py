"""The replay regression's plan comparison: every field that could move an arm, within stated tolerances."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from schemas import codec
from schemas.geometry import Pose
from schemas.messages import AssignmentStatus, GraspAssignment
from services import mcapfile
from services.plancompare import TOLERANCES, compare_plans, rotation_angle

RECORDING = Path(__file__).resolve().parents[1] / "recordings" / "clean.mcap"


@pytest.fixture(scope="module")
def plan() -> GraspAssignment:
    plans = [
        codec.decode(m.data, GraspAssignment)
        for m in mcapfile.read_messages(RECORDING)
        if m.schema == "GraspAssignment"
    ]
    return next(p for p in reversed(plans) if p.status == AssignmentStatus.OPTIMAL and len(p.arms) == 2)


def _rotated(pose: Pose, axis: np.ndarray, angle: float) -> Pose:
    T = pose.to_matrix()
    T[:3, :3] = Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix() @ T[:3, :3]
    return Pose.of_matrix(T)


def test_the_same_plan_has_no_differences(plan):
    assert compare_plans(plan, plan) == []
    assert compare_plans(plan, plan.model_copy(update={"solve_seconds": 9.0, "solver": "other"})) == []


def test_the_issues_bad_plan_is_caught_on_every_count(plan):
    """Grasps rotated 90 deg about the pipe, pre-grasp moved 0.5 m, pre-grasp joints +0.8 rad, load 90/10,
    every margin violated: the old comparison (candidate, grasp position, grasp joints, total) passed it."""
    a, b = plan.arms
    axis = a.T_world_grasp.position.to_numpy() - b.T_world_grasp.position.to_numpy()
    arms = []
    for arm, share in ((a, 0.9), (b, 0.1)):
        p = arm.T_world_pregrasp.position
        arms.append(
            arm.model_copy(
                update={
                    "T_world_grasp": _rotated(arm.T_world_grasp, axis, np.pi / 2),
                    "T_world_pregrasp": arm.T_world_pregrasp.model_copy(
                        update={"position": p.model_copy(update={"z": p.z + 0.5})}
                    ),
                    "pregrasp_joints": tuple(q + 0.8 for q in arm.pregrasp_joints),
                    "load_share": share,
                }
            )
        )
    margins = tuple(m.model_copy(update={"value": m.limit - 0.2}) for m in plan.margins)
    bad = plan.model_copy(update={"arms": tuple(arms), "margins": margins})
    diffs = "\n".join(compare_plans(plan, bad))
    for arm in (a, b):
        name = f"{arm.vehicle}/{arm.arm}"
        assert f"{name}: grasp rotated 90.00 deg" in diffs
        assert f"{name}: pre-grasp moved 500.0 mm" in diffs
        assert f"{name}: pre-grasp joints differ by up to 0.8000 rad" in diffs
        assert f"{name}: load share" in diffs
    assert diffs.count("margin ") == len(plan.margins) > 0


def test_differences_within_tolerance_pass_and_just_beyond_fail(plan):
    a = plan.arms[0]
    p = a.T_world_grasp.position
    for dx, same in ((TOLERANCES.position * 0.5, True), (TOLERANCES.position * 2, False)):
        moved = a.model_copy(
            update={
                "T_world_grasp": a.T_world_grasp.model_copy(update={"position": p.model_copy(update={"x": p.x + dx})})
            }
        )
        other = plan.model_copy(update={"arms": (moved, *plan.arms[1:])})
        assert (compare_plans(plan, other) == []) is same
    turned = _rotated(a.T_world_grasp, np.array([0.0, 0.0, 1.0]), 2 * TOLERANCES.angle)
    assert abs(rotation_angle(a.T_world_grasp, turned) - 2 * TOLERANCES.angle) < 1e-6
    other = plan.model_copy(update={"arms": (a.model_copy(update={"T_world_grasp": turned}), *plan.arms[1:])})
    assert any("grasp rotated" in d for d in compare_plans(plan, other))
    assert compare_plans(plan, None) == ["plan missing: recorded True, replayed False"]
    worse = plan.model_copy(
        update={"objective": plan.objective.model_copy(update={"bending": plan.objective.bending - 0.5})}
    )
    assert any("objective bending" in d for d in compare_plans(plan, worse))
