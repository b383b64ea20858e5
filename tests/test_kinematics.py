"""Bravo 7 forward kinematics against the derived facts of reference/vehicle_facts.md, Jacobian, conventions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from agents.kinematics import Bravo7Kinematics, from_reported, rpy_matrix, rpy_of_matrix, to_reported

KIN = Bravo7Kinematics()
LO = np.where(KIN.continuous, 0.0, KIN.lower)
HI = np.where(KIN.continuous, 2 * np.pi, KIN.upper)
joints = st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6).map(lambda u: LO + np.array(u) * (HI - LO))


def _max_distance(frame: int, ref: np.ndarray | None) -> float:
    return _argmax_distance(frame, ref)[0]


def _argmax_distance(frame: int, ref: np.ndarray | None) -> tuple[float, np.ndarray]:
    """Largest distance from ref (fixed point) or from the same configuration's shoulder (ref None), and where."""

    def neg(q: np.ndarray) -> float:
        F = KIN.frames(q)
        r = F[1, :3, 3] if ref is None else ref
        return -float(np.linalg.norm(F[frame, :3, 3] - r))

    starts = np.random.default_rng(1).uniform(LO, HI, size=(8, 6))
    best = min((minimize(neg, s, bounds=list(zip(LO, HI, strict=True))) for s in starts), key=lambda r: r.fun)
    return -float(best.fun), best.x


def test_rpy_is_urdf_convention() -> None:
    r, p, y = 0.3, -0.7, 1.9
    expected = Rotation.from_euler("ZYX", [y, p, r]).as_matrix()
    assert np.allclose(rpy_matrix(r, p, y), expected)


def test_shoulder_offset_and_height() -> None:
    q = KIN.random_joints(np.random.default_rng(0), 200)
    F = KIN.frames_batch(q)
    c, axis = KIN.yaw_axis()
    assert np.allclose(axis, [0, 0, 1]) or np.allclose(axis, [0, 0, -1])
    sh = F[:, 1, :3, 3]
    assert np.allclose(np.hypot(*(sh - c)[:, :2].T), 0.046, atol=5e-4)  # 0.046 m off the yaw axis
    assert np.allclose(sh[:, 2], 0.144, atol=5e-4)  # 0.144 m above the mounting face


def test_segment_lengths() -> None:
    q = KIN.random_joints(np.random.default_rng(1), 200)
    F = KIN.frames_batch(q)
    assert np.allclose(np.linalg.norm(F[:, 2, :3, 3] - F[:, 1, :3, 3], axis=1), 0.290, atol=5e-4)
    assert np.allclose(np.linalg.norm(F[:, 6, :3, 3] - F[:, 4, :3, 3], axis=1), 0.224, atol=5e-4)
    assert np.allclose(np.linalg.norm(F[:, 7, :3, 3] - F[:, 6, :3, 3], axis=1), 0.10, atol=1e-9)
    q[:, 3] = 0.0  # elbow to wrist pitch is 0.158 m with the forearm roll at its URDF zero
    F = KIN.frames_batch(q)
    assert np.allclose(np.linalg.norm(F[:, 4, :3, 3] - F[:, 2, :3, 3], axis=1), 0.158, atol=5e-4)


@pytest.mark.slow
def test_largest_distances_match_facts() -> None:
    """The facts' 0.784 m / 0.883 m are distances from the shoulder's position at yaw 0 (a fixed point) over all
    configurations; in one configuration the shoulder-to-jaw-base distance is at most 0.692 m (0.791 m to the
    tool point), since the yaw also swings the shoulder round its 0.046 m circle (0.784 - 0.692 = 2 x 0.046)."""
    s0 = KIN.shoulder()
    assert _max_distance(6, s0) == pytest.approx(0.784, abs=1.5e-3)
    assert _max_distance(7, s0) == pytest.approx(0.883, abs=1.5e-3)
    assert _max_distance(6, None) == pytest.approx(0.692, abs=1.5e-3)
    assert _max_distance(7, None) == pytest.approx(0.791, abs=1.5e-3)


def test_tool_frame_matches_grasp_convention() -> None:
    F = KIN.frames(KIN.random_joints(np.random.default_rng(2), 1)[0])
    roll_axis = F[5, :3, :3] @ KIN.axes[5]
    tool = F[7]
    assert np.allclose(np.abs(tool[:3, 2] @ roll_axis), 1.0)  # approach along the wrist roll axis
    assert np.allclose(tool[:3, 2], F[6, :3, 0])  # approach = jaw base x
    # tool point on the roll axis, to 0.05 mm (the file's 1.5707 for pi/2 tilts it by 1e-4 rad)
    assert np.allclose(np.cross(tool[:3, 3] - F[5, :3, 3], roll_axis), 0.0, atol=5e-5)
    assert np.allclose(tool[:3, :3].T @ tool[:3, :3], np.eye(3)) and np.linalg.det(tool[:3, :3]) > 0


def test_batch_and_lean_fk_agree_with_single() -> None:
    q = KIN.random_joints(np.random.default_rng(3), 7)
    F = KIN.frames_batch(q)
    p, R = KIN.tool_batch(q)
    for i in range(7):
        assert np.allclose(F[i], KIN.frames(q[i]))
    assert np.allclose(p, F[:, 7, :3, 3]) and np.allclose(R, F[:, 7, :3, :3])


@settings(max_examples=25, deadline=None)
@given(joints)
def test_jacobian_matches_finite_differences(q: np.ndarray) -> None:
    J = KIN.jacobian(q)
    T0 = KIN.fk(q)
    eps = 1e-6
    for i in range(6):
        dq = q.copy()
        dq[i] += eps
        T1 = KIN.fk(dq)
        assert np.allclose((T1[:3, 3] - T0[:3, 3]) / eps, J[:3, i], atol=1e-5)
        w = Rotation.from_matrix(T1[:3, :3] @ T0[:3, :3].T).as_rotvec() / eps
        assert np.allclose(w, J[3:, i], atol=1e-5)
    assert KIN.manipulability(q) == pytest.approx(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)), rel=1e-9, abs=1e-12)


def test_manipulability_vanishes_at_full_stretch() -> None:
    """At the largest shoulder-to-tool distance the tool cannot move outwards: J loses rank."""
    _, q_stretch = _argmax_distance(7, None)
    typical = np.median(KIN.manipulability_batch(KIN.random_joints(np.random.default_rng(4), 500)))
    assert KIN.manipulability(q_stretch) < 0.02 * typical


@settings(max_examples=50, deadline=None)
@given(joints, st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6))
def test_reported_round_trip(q: np.ndarray, offsets: list[float]) -> None:
    rep = to_reported(q, np.array(offsets))
    assert np.all((rep >= 0) & (rep < 2 * np.pi))
    back = from_reported(rep, np.array(offsets), KIN)
    assert np.allclose(KIN.fk(back), KIN.fk(q), atol=1e-9)


def test_rpy_of_matrix_inverts_rpy_matrix_and_matches_scipy_at_and_near_gimbal_lock() -> None:
    rng = np.random.default_rng(4)
    angles = rng.uniform([-np.pi, -np.pi / 2, -np.pi], [np.pi, np.pi / 2, np.pi], size=(200, 3))
    angles[:4, 1] = [np.pi / 2, -np.pi / 2, np.pi / 2 - 1e-7, -np.pi / 2 + 1e-7]
    for roll, pitch, yaw in angles:
        R = rpy_matrix(roll, pitch, yaw)
        got = rpy_of_matrix(R)
        assert np.allclose(rpy_matrix(*got), R, atol=1e-9)
        assert abs(got[1] - pitch) < 1e-6
        if abs(abs(pitch) - np.pi / 2) > 1e-3:  # away from the lock the angles themselves agree with scipy's
            assert np.allclose(got, Rotation.from_matrix(R).as_euler("ZYX")[::-1], atol=1e-9)
