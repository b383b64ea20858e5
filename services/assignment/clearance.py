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

from schemas.geometry import Capsule, segment_distances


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
