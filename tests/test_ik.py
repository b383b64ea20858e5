"""IK round trips on poses the arm is known to reach (FK of random joints), limits, flips, failure reasons."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.ik import R_FLIP, IKOptions, pose_errors, rotvec_batch, solve_ik, solve_ik_batch
from agents.kinematics import Bravo7Kinematics

KIN = Bravo7Kinematics()
POS_TOL, ORI_TOL = 1e-3, np.deg2rad(0.5)


def _check(results: list, T: np.ndarray, kin: Bravo7Kinematics = KIN) -> np.ndarray:
    """Every success is within tolerance of its target (or of the flipped target when flipped), within limits."""
    ok = np.array([r.success for r in results])
    for r, Tt in zip(results, T, strict=True):
        if not r.success:
            assert r.joints is None and r.reason
            continue
        target = Tt @ R_FLIP if r.flipped else Tt
        pe, oe = pose_errors(target[None], kin.fk(r.joints)[None])
        assert pe[0] <= POS_TOL and oe[0] <= ORI_TOL
        assert abs(pe[0] - r.position_error) < 1e-9
        assert kin.within_limits(r.joints)[0]
        assert r.manipulability >= 0.0
    return ok


def test_round_trip_batch_of_random_reachable_poses() -> None:
    """FK(IK(pose)) within 1 mm and 0.5 deg on 100 seeded random poses the arm reaches by construction."""
    q_true = KIN.random_joints(np.random.default_rng(11), 100)
    T = KIN.fk_batch(q_true)
    results = solve_ik_batch(KIN, T)
    ok = _check(results, T)
    assert ok.mean() >= 0.98, f"success rate {ok.mean():.2f}"


@pytest.mark.slow
@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_round_trip_property(seed: int) -> None:
    q = KIN.random_joints(np.random.default_rng(seed), 1)[0]
    T = KIN.fk(q)
    r = solve_ik(KIN, T)
    _check([r], T[None])
    assert r.success, r.reason


def test_previous_solution_seed_is_kept() -> None:
    """Seeded with a nearby solution, IK returns the solution next to it (continuity), not another branch."""
    q = np.array([2.0, 1.3, 1.9, 3.0, 1.4, 2.0])
    r = solve_ik(KIN, KIN.fk(q), seeds=(q + 0.05)[None])
    assert r.success and not r.flipped
    assert np.allclose(r.joints, q, atol=1e-3)


def test_unreachable_pose_says_how_far() -> None:
    T = np.eye(4)
    T[:3, 3] = [1.2, 0.0, 0.3]
    r = solve_ik(KIN, T)
    assert not r.success and r.joints is None
    assert "from the shoulder, reach 0.79 m" in r.reason


def test_wrong_orientation_reports_orientation_error() -> None:
    """A point the tool reaches, with the approach pointing back at the base through the arm: no solution."""
    q = np.array([1.0, 1.5, 1.5, 3.0, 1.5, 0.0])
    T = KIN.fk(q)
    p = T[:3, 3]
    z = -(p - np.array([0.0665, 0.0, 0.1442]))
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    r = solve_ik(KIN, T)
    assert not r.success
    assert r.reason.startswith("orientation error ") and " deg at best" in r.reason
    assert r.orientation_error > np.deg2rad(10)


def test_symmetric_grasp_uses_flip_when_roll_is_limited() -> None:
    """With the wrist roll limited to [0, 1], a pose needing roll + pi is only reached as the flipped grasp."""
    lower, upper = KIN.lower.copy(), KIN.upper.copy()
    lower[5], upper[5] = 0.0, 1.0
    kin = Bravo7Kinematics(lower, upper)
    q = np.array([2.0, 1.3, 1.9, 3.0, 1.4, 0.5])
    T_flipped = kin.fk(q) @ R_FLIP  # needs roll 0.5 + pi, outside [0, 1]
    plain = solve_ik(kin, T_flipped, opt=IKOptions(symmetric=False))
    assert not plain.success
    sym = solve_ik(kin, T_flipped, opt=IKOptions(symmetric=True))
    assert sym.success and sym.flipped
    _check([sym], T_flipped[None], kin)


def test_continuous_roll_is_wrapped() -> None:
    q = np.array([2.0, 1.3, 1.9, 3.0, 1.4, 5.9])
    r = solve_ik(KIN, KIN.fk(q), seeds=(q + np.array([0, 0, 0, 0, 0, 0.6]))[None])
    assert r.success and 0.0 <= r.joints[5] < 2 * np.pi


def test_continuous_roll_flip_follows_the_seed() -> None:
    """With a continuous roll both grasp orientations are solvable; the one whose roll is nearer the seed wins."""
    q = np.array([2.0, 1.3, 1.9, 3.0, 1.4, 1.0])
    T = KIN.fk(q)
    seed = q.copy()
    seed[5] += np.pi - 0.2
    r = solve_ik(KIN, T, seeds=seed[None])
    assert r.success and r.flipped
    _check([r], T[None])
    assert abs(((r.joints[5] - seed[5]) + np.pi) % (2 * np.pi) - np.pi) < 0.5


def test_rotation_vectors_match_scipy_from_zero_to_pi() -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    axes = rng.normal(size=(3000, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([
        rng.uniform(0, np.pi, 1000), rng.uniform(0, 1e-7, 500), np.pi - rng.uniform(0, 1e-7, 500),
        np.full(500, np.radians(150.0)), np.full(500, np.pi),
    ])  # fmt: skip
    want = axes * angles[:, None]
    got = rotvec_batch(Rotation.from_rotvec(want).as_matrix())
    # the same rotation (at exactly pi, v and -v are); the same vector wherever it is unique
    assert np.all((Rotation.from_rotvec(got).inv() * Rotation.from_rotvec(want)).magnitude() < 1e-12)
    unique = angles < np.pi - 1e-6
    assert np.allclose(got[unique], want[unique], atol=1e-9)
    assert np.allclose(rotvec_batch(np.eye(3)[None]), 0.0)
