"""How k grasps share a rigid pipe's weight, and where k supports bend a uniform pipe least.

Two supports at x1 < xc < x2 (xc the centre of mass) carry the lever-rule shares F1 = W (x2 - xc)/(x2 - x1),
F2 = W (xc - x1)/(x2 - x1) (``reference/vehicle_facts.md``, cooperative transport facts). More than two
supports make the rigid pipe statically indeterminate; we model each grip as an equally stiff spring under a
rigid pipe. The pipe then settles by a rigid motion, so the grip forces are affine in the axial offset d_i from
the CoM, f_i = alpha + beta d_i, and force plus moment balance fix alpha and beta. This is exactly the
minimum-norm solution of the two balance equations, it reduces to the lever rule for k = 2, and it gives equal
shares W/k whenever sum(d_i) = 0, i.e. whenever the moment about the CoM of equal shares vanishes. The
assignment therefore penalises |sum(d_i)| (linear in the choice) and reports the spring-model shares.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


def load_shares(offsets: np.ndarray) -> np.ndarray:
    """Spring-model shares of the weight, (k,) summing to 1, for (k,) axial offsets from the CoM [m].

    A share is negative when that grip has to pull the pipe down (e.g. both supports on one side of the CoM).
    """
    d = np.asarray(offsets, dtype=float)
    k = d.shape[0]
    if k == 0:
        return np.zeros(0)
    s1, s2 = d.sum(), float(d @ d)
    det = k * s2 - s1 * s1
    if det <= 1e-12 * max(k * s2, 1e-12):  # all supports at one axial position: split equally
        return np.full(k, 1.0 / k)
    alpha, beta = s2 / det, -s1 / det
    return alpha + beta * d


def peak_bending(positions: np.ndarray, shares: np.ndarray) -> float:
    """Peak |bending moment| of a uniform unit-length, unit-weight beam on point supports.

    ``positions`` (k,) in [0, 1] as fractions of the length, ``shares`` (k,) of the weight (summing to 1).
    The moment M(x) = sum_{p_i < x} f_i (x - p_i) - x^2 / 2 is piecewise quadratic: its extremes lie at the
    supports or where the shear sum_{p_i < x} f_i - x vanishes inside a span.
    """
    order = np.argsort(positions)
    p = np.asarray(positions, dtype=float)[order]
    f = np.asarray(shares, dtype=float)[order]
    cum = np.concatenate([[0.0], np.cumsum(f)])  # shear just right of support i is cum[i+1] - x
    xs = [0.0, 1.0, *p.tolist()]
    bounds = np.concatenate([[0.0], p, [1.0]])
    for i in range(len(p) + 1):
        x_star = cum[i]
        if bounds[i] <= x_star <= bounds[i + 1]:
            xs.append(float(x_star))
    x = np.array(xs)
    M = (np.clip(x[:, None] - p[None, :], 0.0, None) * f[None, :]).sum(axis=1) - x * x / 2
    return float(np.abs(M).max())


@lru_cache(maxsize=16)
def ideal_support_fractions(k: int) -> tuple[float, ...]:
    """Support positions (fractions of the length from ends[0]) that minimise the peak moment, equal shares.

    Supports are symmetric about the middle (so equal shares are in balance). For k = 2 this is the classical
    (sqrt 2 - 1)/2 = 0.2071 from each end.
    """
    if k <= 0:
        return ()
    if k == 1:
        return (0.5,)
    from scipy.optimize import minimize

    half = k // 2
    shares = np.full(k, 1.0 / k)

    def layout(u: np.ndarray) -> np.ndarray:
        left = np.sort(np.clip(u, 0.0, 0.5))
        mid = [0.5] if k % 2 else []
        return np.concatenate([left, mid, 1.0 - left[::-1]])

    def cost(u: np.ndarray) -> float:
        return peak_bending(layout(u), shares)

    best: tuple[float, np.ndarray] | None = None
    for start in (np.linspace(0.5 / k, 0.5 - 0.5 / k, half), np.linspace(0.1, 0.4, half)):
        res = minimize(cost, start, method="Nelder-Mead", options={"xatol": 1e-9, "fatol": 1e-12, "maxiter": 4000})
        if best is None or res.fun < best[0]:
            best = (float(res.fun), res.x)
    assert best is not None
    return tuple(float(v) for v in layout(best[1]))
