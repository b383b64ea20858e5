"""Is it a pipe? Plane, sphere and box models compared with the cylinder fit.

A simpler model that explains the points as well as the cylinder wins (a plane patch is also a cylinder of
very large radius; a sphere cap is fitted badly by a cylinder). When the cylinder does not explain them at
all, the points are tried as one plane, a sphere, and two or three near-perpendicular planes (a box).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.messages import ShapeKind


@dataclass(frozen=True)
class ModelStats:
    """How well one model explains a set of points."""

    inlier_ratio: float  # share of points within the inlier threshold
    rms: float  # RMS distance of the inliers to the model [m]
    cost: float = 0.0  # truncated squared residuals summed, in units of sigma**2 (see _stats)

    def text(self, name: str) -> str:
        return f"{name}: inliers {100 * self.inlier_ratio:.0f}%, RMS {1000 * self.rms:.1f} mm"


def _stats(dist: np.ndarray, threshold: float, sigma: float | None = None) -> ModelStats:
    """Inlier share, inlier RMS and the MSAC cost sum(min(e, threshold)**2) / sigma**2 of (M,) distances."""
    inl = np.abs(dist) < threshold
    s2 = (sigma if sigma is not None else threshold / 3.0) ** 2
    cost = float(np.minimum(dist * dist, threshold * threshold).sum() / s2) if dist.size else 0.0
    if not inl.any():
        return ModelStats(0.0, float(threshold), cost)
    return ModelStats(float(inl.mean()), float(np.sqrt(np.mean(dist[inl] ** 2))), cost)


def ransac_plane(
    p: np.ndarray, rng: np.random.Generator, threshold: float, hypotheses: int = 64
) -> tuple[np.ndarray, float, np.ndarray]:
    """Best plane n.x = off of (M, 3) points: (unit normal, offset, (M,) inlier mask), refined by PCA."""
    m = p.shape[0]
    idx = rng.integers(0, m, size=(hypotheses, 3))
    a, b, c = p[idx[:, 0]], p[idx[:, 1]], p[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12
    if not ok.any():
        return np.array([0.0, 0.0, 1.0]), 0.0, np.zeros(m, bool)
    n = n[ok] / norm[ok, None]
    off = np.einsum("hi,hi->h", n, a[ok])
    dist = np.abs(p @ n.T - off)  # (M, H)
    best = int(np.argmax((dist < threshold).sum(axis=0)))
    inl = dist[:, best] < threshold
    centre = p[inl].mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((p[inl] - centre).T))
    normal = vecs[:, 0]
    offset = float(normal @ centre)
    return normal, offset, np.abs(p @ normal - offset) < threshold


def sphere_distances(p: np.ndarray, threshold: float) -> np.ndarray:
    """(M,) distances of (M, 3) points to their algebraic sphere fit (|p|^2 = 2 c.p + k), refitted twice on
    its inliers (inf when no sphere fits)."""
    use = np.ones(p.shape[0], bool)
    dist = np.full(p.shape[0], np.inf)
    for _ in range(3):
        if use.sum() < 4:
            break
        A = np.column_stack([2 * p[use], np.ones(use.sum())])
        sol, *_ = np.linalg.lstsq(A, np.einsum("ij,ij->i", p[use], p[use]), rcond=None)
        centre, k = sol[:3], sol[3]
        r2 = k + centre @ centre
        if r2 <= 0:
            break
        dist = np.linalg.norm(p - centre, axis=1) - np.sqrt(r2)
        use = np.abs(dist) < threshold
    return dist


def box_distances(
    p: np.ndarray, rng: np.random.Generator, threshold: float, rays: np.ndarray | None = None
) -> tuple[np.ndarray, int, float]:
    """Sequential planes on (M, 3) points: ((M,) distance of each point to the nearest of them, along its
    ray when ``rays`` (M, 3) are given; planes found; largest |cos| between their normals)."""
    remaining = np.ones(p.shape[0], bool)
    normals: list[np.ndarray] = []
    dist = np.full(p.shape[0], np.inf)
    for _ in range(3):
        if remaining.sum() < max(10, 0.1 * p.shape[0]):
            break
        sub = p[remaining]
        normal, offset, inl = ransac_plane(sub, rng, threshold)
        if inl.sum() < 0.1 * p.shape[0]:
            break
        normals.append(normal)
        gap = np.abs(p @ normal - offset)
        dist = np.minimum(dist, gap if rays is None else gap / np.maximum(np.abs(rays @ normal), 0.25))
        idx = np.flatnonzero(remaining)
        remaining[idx[inl]] = False
    cos = max((abs(float(a @ b)) for i, a in enumerate(normals) for b in normals[i + 1 :]), default=1.0)
    return dist, len(normals), cos


_PARAMETERS = {ShapeKind.CYLINDER: 5, ShapeKind.PLANE: 3, ShapeKind.SPHERE: 4}


def classify(
    p: np.ndarray,
    cylinder: np.ndarray | None,
    rng: np.random.Generator,
    threshold: float,
    sigma: float,
    min_inlier_ratio: float,
    max_residual: float | None,
    penalty: float,
    box_share: float,
    rays: np.ndarray | None = None,
) -> tuple[ShapeKind, str]:
    """Decide the shape of (M, 3) sample points given their (M,) distances to the fitted cylinder (None: no
    cylinder found), on the noise scale of the data: ``threshold`` is the inlier band, ``sigma`` the noise.

    Every model explaining at least ``min_inlier_ratio`` of the points competes on its noise-normalised
    truncated cost plus ``penalty * ln(M)`` per parameter (BIC for penalty 1): a cylinder must explain the
    points clearly better than a plane (two parameters fewer) or a sphere, and the faces of a box (two or
    three near-perpendicular planes, six or nine parameters) must do clearly better than the cylinder.

    With ``rays`` ((M, 3) unit directions from the camera to each point) the noise lies along the rays and
    the cylinder's distances are range residuals; plane and box distances are then taken along the rays too
    (distance / |cos| of the ray to the normal), so that every model is measured the same way."""
    m = max(p.shape[0], 2)
    plane_n, plane_off, _ = ransac_plane(p, rng, threshold)
    plane = p @ plane_n - plane_off
    if rays is not None:
        plane = plane / np.maximum(np.abs(rays @ plane_n), 0.25)
    models: dict[ShapeKind, ModelStats] = {
        ShapeKind.PLANE: _stats(plane, threshold, sigma),
        ShapeKind.SPHERE: _stats(sphere_distances(p, threshold), threshold, sigma),
    }
    params = dict(_PARAMETERS)
    if cylinder is not None:
        models[ShapeKind.CYLINDER] = _stats(cylinder, threshold, sigma)
    box_dist, n_planes, cos = box_distances(p, rng, threshold, rays)
    box = _stats(box_dist, threshold, sigma)
    box_text = (
        f"box: {n_planes} planes, inliers {100 * box.inlier_ratio:.0f}%, RMS {1000 * box.rms:.1f} mm, "
        f"largest |cos| between normals {cos:.2f}"
    )
    if n_planes >= 2 and cos < 0.26 and box.inlier_ratio >= box_share:
        models[ShapeKind.BOX] = box
        params[ShapeKind.BOX] = 3 * n_planes
    names = {ShapeKind.CYLINDER: "cylinder", ShapeKind.PLANE: "plane", ShapeKind.SPHERE: "sphere"}
    parts = [models[k].text(names[k]) for k in (ShapeKind.CYLINDER, ShapeKind.PLANE, ShapeKind.SPHERE) if k in models]
    if cylinder is None:
        parts.insert(0, "cylinder: no valid hypothesis")
    summary = "; ".join([*parts, box_text]) + f" (band {1000 * threshold:.1f} mm, sigma {1000 * sigma:.1f} mm)"

    def ok(kind: ShapeKind) -> bool:
        s = models[kind]
        rms_ok = max_residual is None or kind != ShapeKind.CYLINDER or s.rms <= max_residual
        return s.inlier_ratio >= min_inlier_ratio and rms_ok

    score = {k: s.cost + penalty * params[k] * float(np.log(m)) for k, s in models.items() if ok(k)}
    if score:
        best = min(score, key=lambda k: score[k])
        if best == ShapeKind.CYLINDER:
            return best, summary
        if ShapeKind.CYLINDER in score:
            gain = models[best].cost - models[ShapeKind.CYLINDER].cost  # > 0: the cylinder fits better
            extra = params[ShapeKind.CYLINDER] - params[best]
            price = penalty * extra * float(np.log(m))
            effect = (
                f"the cylinder lowers the cost by {gain:.0f} sigma^2, not worth its {extra:+d} parameters "
                f"({price:.0f})"
                if gain > 0
                else f"the cylinder raises the cost by {-gain:.0f} sigma^2"
            )
            return best, f"a {best.value} explains the points at least as well as the cylinder ({effect}): {summary}"
        return best, f"the points are a {best.value}: {summary}"
    why = []
    if cylinder is not None:
        c = models[ShapeKind.CYLINDER]
        if c.inlier_ratio < min_inlier_ratio:
            why.append(f"cylinder inliers {100 * c.inlier_ratio:.0f}% < {100 * min_inlier_ratio:.0f}%")
        if max_residual is not None and c.rms > max_residual:
            why.append(f"cylinder RMS {1000 * c.rms:.1f} mm > {1000 * max_residual:.1f} mm")
    return ShapeKind.UNKNOWN, f"no model fits ({', '.join(why) or 'no cylinder'}): {summary}"
