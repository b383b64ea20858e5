"""Capsule–capsule distances, vectorised: segment–segment distance minus the two radii.

A capsule is the set of points within ``radius`` of a core segment a-b. The distance between two capsules is
the distance between their core segments minus both radii (negative when they overlap). The closest points of
two segments follow the clamped parametric solution of Ericson, *Real-Time Collision Detection* (2005),
§5.1.9, written here for whole arrays at once.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas.geometry import Capsule

_EPS = 1e-18  # squared length below which a segment is a point [m^2]


@dataclass(frozen=True)
class CapsuleArray:
    """M capsules as arrays: ``a``, ``b`` (M, 3) float64 segment ends [m, world], ``r`` (M,) radii [m]."""

    a: np.ndarray
    b: np.ndarray
    r: np.ndarray

    @classmethod
    def of(cls, capsules: Sequence[Capsule]) -> CapsuleArray:
        if not capsules:
            return cls.empty()
        a = np.array([[c.a.x, c.a.y, c.a.z] for c in capsules], dtype=float)
        b = np.array([[c.b.x, c.b.y, c.b.z] for c in capsules], dtype=float)
        r = np.array([c.radius for c in capsules], dtype=float)
        return cls(a, b, r)

    @classmethod
    def empty(cls) -> CapsuleArray:
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))

    def __len__(self) -> int:
        return int(self.r.shape[0])

    def concat(self, other: CapsuleArray) -> CapsuleArray:
        return CapsuleArray(
            np.concatenate([self.a, other.a]),
            np.concatenate([self.b, other.b]),
            np.concatenate([self.r, other.r]),
        )


def segment_distances(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Distance between segments p1-q1 and p2-q2; inputs (..., 3) broadcastable, output (...) float64."""
    p1, q1, p2, q2 = (np.asarray(v, dtype=float) for v in (p1, q1, p2, q2))
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = np.einsum("...i,...i->...", d1, d1)
    e = np.einsum("...i,...i->...", d2, d2)
    f = np.einsum("...i,...i->...", d2, r)
    c = np.einsum("...i,...i->...", d1, r)
    b = np.einsum("...i,...i->...", d1, d2)
    a, e, f, c, b = np.broadcast_arrays(a, e, f, c, b)
    a_ok = a > _EPS
    e_ok = e > _EPS
    safe_a = np.where(a_ok, a, 1.0)
    safe_e = np.where(e_ok, e, 1.0)
    denom = a * e - b * b
    # General case: closest points of the infinite lines, s clamped (parallel lines: s = 0) ...
    parallel = denom <= 1e-12 * np.maximum(a * e, _EPS)
    s = np.clip(np.where(parallel, 0.0, (b * f - c * e) / np.where(parallel, 1.0, denom)), 0.0, 1.0)
    t = (b * s + f) / safe_e
    # ... then t out of [0, 1]: clamp t and recompute s for the clamped t.
    s = np.where(t < 0.0, np.clip(-c / safe_a, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / safe_a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # Degenerate segments (points): first a point, second a point, both points.
    s = np.where(~a_ok, 0.0, np.where(~e_ok, np.clip(-c / safe_a, 0.0, 1.0), s))
    t = np.where(~e_ok, 0.0, np.where(~a_ok, np.clip(f / safe_e, 0.0, 1.0), t))
    c1 = p1 + d1 * s[..., None]
    c2 = p2 + d2 * t[..., None]
    return np.linalg.norm(c1 - c2, axis=-1)


def pairwise_distances(A: CapsuleArray, B: CapsuleArray) -> np.ndarray:
    """(len(A), len(B)) surface distances between every capsule of A and every capsule of B [m]."""
    if len(A) == 0 or len(B) == 0:
        return np.full((len(A), len(B)), np.inf)
    d = segment_distances(A.a[:, None, :], A.b[:, None, :], B.a[None, :, :], B.b[None, :, :])
    return d - A.r[:, None] - B.r[None, :]


def min_distance(A: CapsuleArray, B: CapsuleArray) -> float:
    """Smallest surface distance between any capsule of A and any of B; +inf if either is empty."""
    if len(A) == 0 or len(B) == 0:
        return float("inf")
    return float(pairwise_distances(A, B).min())


def set_distances(
    a: np.ndarray, b: np.ndarray, r: np.ndarray, A: CapsuleArray, valid: np.ndarray | None = None
) -> np.ndarray:
    """Distance from each of N capsule *sets* to the set A.

    ``a``, ``b`` (N, M, 3) and ``r`` (N, M) hold N sets of M capsules; ``valid`` (N, M) bool marks the real
    ones when sets are padded. Returns (N,) float64, +inf for an empty set.
    """
    n, m = r.shape
    if n == 0:
        return np.zeros(0)
    if len(A) == 0 or m == 0:
        return np.full(n, np.inf)
    d = segment_distances(a[:, :, None, :], b[:, :, None, :], A.a[None, None], A.b[None, None])
    d = d - r[:, :, None] - A.r[None, None, :]
    if valid is not None:
        d = np.where(valid[:, :, None], d, np.inf)
    return d.min(axis=(1, 2))
