"""Capsule distances: segment-segment distance against brute force, degenerate cases, set distances."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas.geometry import Capsule, Vector3
from services.assignment.clearance import (
    CapsuleArray,
    min_distance,
    pairwise_distances,
    segment_distances,
    set_distances,
)

coord = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
point = st.tuples(coord, coord, coord).map(np.array)


def brute(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray, n: int = 301) -> float:
    """Distance by dense sampling of both segments, refined by a local grid around the best sample pair."""
    s = np.linspace(0.0, 1.0, n)
    A = p1 + (q1 - p1) * s[:, None]
    B = p2 + (q2 - p2) * s[:, None]
    d = np.linalg.norm(A[:, None] - B[None], axis=-1)
    i, j = np.unravel_index(int(d.argmin()), d.shape)
    fine_a = np.clip(s[i] + np.linspace(-1, 1, 201) / (n - 1), 0, 1)
    fine_b = np.clip(s[j] + np.linspace(-1, 1, 201) / (n - 1), 0, 1)
    A = p1 + (q1 - p1) * fine_a[:, None]
    B = p2 + (q2 - p2) * fine_b[:, None]
    return float(min(d.min(), np.linalg.norm(A[:, None] - B[None], axis=-1).min()))


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(point, point, point, point, st.sampled_from(["general", "point1", "point2", "parallel", "both"]))
def test_segment_distance_matches_brute_force(p1, q1, p2, q2, kind):
    if kind in ("point1", "both"):
        q1 = p1.copy()
    if kind in ("point2", "both"):
        q2 = p2.copy()
    if kind == "parallel":
        q2 = p2 + 0.7 * (q1 - p1)
    d = float(segment_distances(p1, q1, p2, q2))
    ref = brute(p1, q1, p2, q2)
    assert d <= ref + 1e-8  # the exact distance is never above any sampled pair
    assert ref - d < 2e-4  # and the sampled minimum is close to it
    assert d == pytest.approx(float(segment_distances(p2, q2, p1, q1)), abs=1e-12)


def test_known_cases():
    z = np.zeros(3)
    ex, ey, ez = np.eye(3)
    # nearly parallel segments meeting at an end (found by the property test): 0, either way round
    tilt = np.array([0.0, 0.0, 1.192092896e-07])
    assert segment_distances(z, ex, tilt, ex) == 0.0 and segment_distances(tilt, ex, z, ex) == 0.0
    assert segment_distances(ex, z, tilt, ex) == 0.0
    # parallel, offset 1 along y, overlapping in x
    assert segment_distances(z, ex, ey, ey + ex) == pytest.approx(1.0)
    # crossing at the middle
    assert segment_distances(-ex, ex, -ey, ey) == pytest.approx(0.0)
    # skew: x axis and a y-parallel segment 2 above
    assert segment_distances(-ex, ex, 2 * ez - ey, 2 * ez + ey) == pytest.approx(2.0)
    # collinear, end to end with a gap of 0.5
    assert segment_distances(z, ex, 1.5 * ex, 3 * ex) == pytest.approx(0.5)
    # point to segment
    assert segment_distances(ey, ey, -ex, ex) == pytest.approx(1.0)
    assert segment_distances(2 * ex + ey, 2 * ex + ey, -ex, ex) == pytest.approx(np.sqrt(2))


def _cap(a, b, r, name="c"):
    return Capsule(name=name, a=Vector3.of(a), b=Vector3.of(b), radius=r)


def test_capsule_distance_subtracts_radii_and_goes_negative_on_overlap():
    A = CapsuleArray.of([_cap([0, 0, 0], [1, 0, 0], 0.1)])
    B = CapsuleArray.of([_cap([0, 1, 0], [1, 1, 0], 0.2), _cap([0, 0.2, 0], [1, 0.2, 0], 0.15)])
    d = pairwise_distances(A, B)
    assert d.shape == (1, 2)
    assert d[0, 0] == pytest.approx(0.7)
    assert d[0, 1] == pytest.approx(-0.05)
    assert min_distance(A, B) == pytest.approx(-0.05)
    assert min_distance(A, CapsuleArray.empty()) == np.inf


def test_set_distances_equal_a_loop_over_sets():
    rng = np.random.default_rng(3)
    n, m = 7, 4
    a = rng.normal(size=(n, m, 3))
    b = a + rng.normal(scale=0.3, size=(n, m, 3))
    r = rng.uniform(0.01, 0.1, (n, m))
    valid = rng.uniform(size=(n, m)) < 0.7
    valid[0] = False  # an empty set
    A = CapsuleArray(rng.normal(size=(3, 3)), rng.normal(size=(3, 3)), rng.uniform(0.0, 0.2, 3))
    got = set_distances(a, b, r, A, valid)
    for i in range(n):
        ref = min_distance(CapsuleArray(a[i][valid[i]], b[i][valid[i]], r[i][valid[i]]), A)
        assert got[i] == pytest.approx(ref) if np.isfinite(ref) else got[i] == np.inf
