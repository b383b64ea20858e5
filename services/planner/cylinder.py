"""Cylinder geometry on numpy arrays: kNN normals, RANSAC from point-normal pairs, Gauss-Newton refinement.

A cylinder is (c, d, r): a point c on the axis, the unit axis direction d, the radius r. The signed surface
residual of a point p is ``|(p - c) - ((p - c).d) d| - r``.

RANSAC (as PCL's SACMODEL_CYLINDER): two points with normals n_i, n_j give the axis direction d = n_i x n_j
(both normals are perpendicular to the axis); in the plane perpendicular to d the two normal lines meet on the
axis. Hypotheses are scored all at once as an (H, M) array with an MSAC cost (truncated squared residual), a
point counting as an inlier only when its normal also points away from the axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

PARALLEL_QUERIES = 1000  # [points] from this many query points on, a kNN query runs on every core


def knn_query(tree: cKDTree, p: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``tree.query(p, k=k)``, split over every core when ``p`` holds many points: the same answers (12.1 against
    19.2 ms for the outlier stage's 15k voxels of a turbid frame on two cores, benchmarks/RESULTS.md)."""
    return tree.query(p, k=k, workers=-1 if p.shape[0] >= PARALLEL_QUERIES else 1)


@dataclass(frozen=True)
class Cylinder:
    c: np.ndarray  # (3,) a point on the axis
    d: np.ndarray  # (3,) unit axis direction
    r: float  # radius [m]

    def residuals(self, p: np.ndarray) -> np.ndarray:
        """(N,) signed distance of (N, 3) points to the surface [m] (positive outside)."""
        return radial_distance(p, self.c, self.d) - self.r

    def coordinates(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N,) axial coordinate from c along d and (N,) signed surface residual of (N, 3) points [m]."""
        w = p - self.c
        along = w @ self.d
        rho2 = np.einsum("ij,ij->i", w, w) - along * along
        return along, np.sqrt(np.maximum(rho2, 0.0)) - self.r


def radial_distance(p: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N,) distance of (N, 3) points to the line through c along unit d.

    Computed from the points' two coordinates across the axis (one (N, 3) x (3, 2) product): numpy's
    element-wise loops over rows of three, as in ``w - (w @ d)[:, None] * d``, cost ~10x more."""
    q = across(p, c, d)
    return np.hypot(q[:, 0], q[:, 1])


def across(p: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N, 2) coordinates of (N, 3) points ``p`` relative to c along (e1, e2) of :func:`basis_perpendicular`."""
    e1, e2 = basis_perpendicular(d)
    B = np.column_stack([e1, e2])
    return p @ B - c @ B


def basis_perpendicular(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (e1, e2) with (e1, e2, d) right-handed and orthonormal."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = helper - (helper @ d) * d
    e1 /= np.sqrt(e1 @ e1)
    return e1, cross3(d, e1)


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two (3,) vectors (np.cross costs ~20x more on single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def smallest_eigenvectors(cov: np.ndarray) -> np.ndarray:
    """(M, 3) unit eigenvectors of the smallest eigenvalue of (M, 3, 3) symmetric matrices, in closed form
    (see :func:`smallest_eigen`)."""
    return smallest_eigen(cov)[1]


def smallest_eigen(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M,) smallest eigenvalues and (M, 3) their unit eigenvectors of (M, 3, 3) symmetric matrices.

    Eigenvalue by the trigonometric solution of the characteristic cubic; eigenvector as the largest cross
    product of two rows of (A - lambda I). Isotropic matrices give an arbitrary unit vector.
    """
    a00, a11, a22 = cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2]
    a01, a02, a12 = cov[:, 0, 1], cov[:, 0, 2], cov[:, 1, 2]
    q = (a00 + a11 + a22) / 3.0
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    p2 = (a00 - q) ** 2 + (a11 - q) ** 2 + (a22 - q) ** 2 + 2.0 * p1
    pp = np.sqrt(p2 / 6.0)
    inv = np.divide(1.0, pp, out=np.zeros_like(pp), where=pp > 1e-30)
    b00, b11, b22 = (a00 - q) * inv, (a11 - q) * inv, (a22 - q) * inv
    b01, b02, b12 = a01 * inv, a02 * inv, a12 * inv
    det = b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02)
    phi = np.arccos(np.clip(det / 2.0, -1.0, 1.0)) / 3.0
    lam = q + 2.0 * pp * np.cos(phi + 2.0 * np.pi / 3.0)
    r0 = np.stack([a00 - lam, a01, a02], axis=1)
    r1 = np.stack([a01, a11 - lam, a12], axis=1)
    r2 = np.stack([a02, a12, a22 - lam], axis=1)
    cands = np.stack([np.cross(r0, r1), np.cross(r0, r2), np.cross(r1, r2)], axis=1)  # (M, 3, 3)
    norms = np.linalg.norm(cands, axis=2)
    best = np.argmax(norms, axis=1)
    rows = np.arange(cov.shape[0])
    v = cands[rows, best]
    n = norms[rows, best]
    v = np.where(n[:, None] > 1e-30, v / np.maximum(n, 1e-300)[:, None], np.array([0.0, 0.0, 1.0]))
    return np.maximum(lam, 0.0), v


def knn_normals(p: np.ndarray, k: int, pool: np.ndarray | None = None, tree: cKDTree | None = None) -> np.ndarray:
    """(M, 3) unit normals (unoriented) of (M, 3) points by PCA of their k nearest neighbours in ``pool``
    (``tree`` over it, if built). A pool denser than the points keeps neighbourhoods small next to the radius.
    """
    return knn_pca(p, k, pool, tree)[1]


def knn_pca(
    p: np.ndarray, k: int, pool: np.ndarray | None = None, tree: cKDTree | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(M,) spread [m] about their best plane and (M, 3) unit normals of (M, 3) points, by PCA of their k
    nearest neighbours in ``pool``: the spread is the root of the smallest covariance eigenvalue corrected
    for the k - 3 degrees of freedom left. On a curved surface the curvature adds to it, so as a noise
    estimate it errs on the large side (a wider inlier band, not a narrower)."""
    pool = p if pool is None else pool
    k = min(k, pool.shape[0])
    _, idx = knn_query(tree if tree is not None else cKDTree(pool), p, k)
    nb = pool[idx]  # (M, k, 3)
    nb = nb - nb.mean(axis=1, keepdims=True)
    lam, v = smallest_eigen(nb.transpose(0, 2, 1) @ nb)
    return np.sqrt(lam / max(k - 3, 1)), v


def msac_cost(
    p: np.ndarray,
    c: np.ndarray,
    d: np.ndarray,
    r: np.ndarray,
    threshold: float,
    normals: np.ndarray | None = None,
    cos_normal: float = 0.0,
) -> np.ndarray:
    """(H,) truncated squared residual summed over (S, 3) points for H cylinders c (H, 3), d (H, 3), r (H,).

    With ``normals`` (S, 3), a point whose normal is more than acos(cos_normal) off radial is an outlier.
    """
    wq = p[None, :, :] - c[:, None, :]  # (H, S, 3)
    along = np.einsum("hsi,hi->hs", wq, d)
    q = wq - along[:, :, None] * d[:, None, :]
    rho = np.sqrt(np.einsum("hsi,hsi->hs", q, q))
    e = rho - r[:, None]
    inlier = np.abs(e) < threshold
    if normals is not None:
        inlier &= np.abs(np.einsum("hsi,si->hs", q, normals)) > cos_normal * np.maximum(rho, 1e-12)
    return np.where(inlier, e * e, threshold * threshold).sum(axis=1)


def circle_hypothesis(p: np.ndarray, d: np.ndarray, threshold: float) -> Cylinder | None:
    """A cylinder along ``d`` (e.g. the PCA axis) from an algebraic (Kasa) circle fit of the points projected
    on the plane perpendicular to it, refitted twice on its inliers; None when the fit is degenerate."""
    e1, e2 = basis_perpendicular(d)
    x, y = p @ e1, p @ e2
    use = np.ones(x.size, bool)
    cyl = None
    for _ in range(3):
        if use.sum() < 3:
            break
        A = np.column_stack([2 * x[use], 2 * y[use], np.ones(int(use.sum()))])
        sol, *_ = np.linalg.lstsq(A, x[use] ** 2 + y[use] ** 2, rcond=None)
        r2 = sol[2] + sol[0] ** 2 + sol[1] ** 2
        if not np.isfinite(r2) or r2 <= 0:
            break
        r = float(np.sqrt(r2))
        cyl = Cylinder(sol[0] * e1 + sol[1] * e2 + float(np.mean(p @ d)) * d, d, r)
        use = np.abs(np.hypot(x - sol[0], y - sol[1]) - r) < threshold
    return cyl


def ransac_cylinder(
    p: np.ndarray,
    n: np.ndarray,
    rng: np.random.Generator,
    hypotheses: int,
    score_points: int,
    threshold: float,
    cos_normal: float,
    r_range: tuple[float, float],
    extra: tuple[Cylinder, ...] = (),
    top: int = 2,
) -> list[Cylinder]:
    """The ``top`` best cylinders of (M, 3) points with (M, 3) normals, best first (may be empty).

    Hypotheses come from random point-normal pairs, plus ``extra`` ones; all are scored on the same random
    ``score_points`` with :func:`msac_cost`.
    """
    m = p.shape[0]
    i = rng.integers(0, m, size=hypotheses)
    j = rng.integers(0, m, size=hypotheses)
    ni, nj = n[i], n[j]
    d = np.cross(ni, nj)
    sin = np.linalg.norm(d, axis=1)
    ok = sin > np.sin(np.radians(10.0))
    d = d[ok] / sin[ok, None]
    pi, pj, ni, nj = p[i[ok]], p[j[ok]], ni[ok], nj[ok]
    # Intersect p_i + t n_i and p_j' + u n_j in the plane through p_i perpendicular to d.
    w = pj - pi
    w -= np.einsum("hi,hi->h", w, d)[:, None] * d
    b = np.einsum("hi,hi->h", ni, nj)
    wi = np.einsum("hi,hi->h", w, ni)
    wj = np.einsum("hi,hi->h", w, nj)
    den = 1.0 - b * b
    t = (wi - b * wj) / den
    u = (b * wi - wj) / den
    c = pi + t[:, None] * ni
    r = 0.5 * (np.abs(t) + np.abs(u))
    ok = (r >= r_range[0]) & (r <= r_range[1]) & (np.abs(np.abs(t) - np.abs(u)) <= 0.2 * r + threshold)
    c, d, r = c[ok], d[ok], r[ok]
    keep = [x for x in extra if r_range[0] <= x.r <= r_range[1]]
    if keep:
        c = np.vstack([c, [x.c for x in keep]])
        d = np.vstack([d, [x.d for x in keep]])
        r = np.concatenate([r, [x.r for x in keep]])
    if r.size == 0:
        return []
    s = rng.choice(m, size=min(score_points, m), replace=False)
    cost = msac_cost(p[s], c, d, r, threshold, n[s], cos_normal)
    best = np.argsort(cost, kind="stable")[:top]
    return [Cylinder(c[k], d[k], float(r[k])) for k in best]


def refine_cylinder(p: np.ndarray, cyl: Cylinder, iterations: int, huber: float) -> Cylinder:
    """Geometric least squares of the radial residual over (N, 3) points, Gauss-Newton with Huber weights.

    Parameters per step: axis tilt (a, b) along (e1, e2), axis shift (u, v) along (e1, e2), radius change;
    the basis is rebuilt around the current axis every step, so the Jacobian at zero is exact.
    """
    c, d, r = cyl.c.copy(), cyl.d.copy(), cyl.r
    J = np.empty((p.shape[0], 5))
    J[:, 4] = -1.0
    for _ in range(iterations):
        e1, e2 = basis_perpendicular(d)
        X = (p - c) @ np.column_stack([e1, e2, d])  # (N, 3) local coordinates
        along = X[:, 2]
        c = c + float(along.mean()) * d  # keep the pivot of the tilt in the middle of the points
        along = along - along.mean()
        rho = np.maximum(np.hypot(X[:, 0], X[:, 1]), 1e-12)
        res = rho - r
        J[:, 2] = -X[:, 0] / rho
        J[:, 3] = -X[:, 1] / rho
        J[:, 0] = along * J[:, 2]
        J[:, 1] = along * J[:, 3]
        a = np.abs(res)
        wgt = np.where(a <= huber, 1.0, huber / np.maximum(a, 1e-12))
        JW = J.T * wgt  # (5, N)
        A = JW @ J
        A += (1e-9 + 1e-12 * float(np.trace(A))) * np.eye(5)
        if not np.isfinite(A).all():
            break
        try:
            step = np.linalg.solve(A, -(JW @ res))
        except np.linalg.LinAlgError:
            break
        d = d + step[0] * e1 + step[1] * e2
        d /= np.linalg.norm(d)
        c = c + step[2] * e1 + step[3] * e2
        r = r + step[4]
        if np.abs(step).max() < 1e-6:
            break
    return Cylinder(c, d, float(abs(r)))
