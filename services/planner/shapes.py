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

    def text(self, name: str) -> str:
        return f"{name}: inliers {100 * self.inlier_ratio:.0f}%, RMS {1000 * self.rms:.1f} mm"


def _stats(dist: np.ndarray, threshold: float) -> ModelStats:
    inl = np.abs(dist) < threshold
    if not inl.any():
        return ModelStats(0.0, float(threshold))
    return ModelStats(float(inl.mean()), float(np.sqrt(np.mean(dist[inl] ** 2))))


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


def plane_stats(p: np.ndarray, rng: np.random.Generator, threshold: float) -> ModelStats:
    normal, offset, _ = ransac_plane(p, rng, threshold)
    return _stats(p @ normal - offset, threshold)


def sphere_stats(p: np.ndarray, threshold: float) -> ModelStats:
    """Algebraic sphere fit (|p|^2 = 2 c.p + k), refitted twice on its inliers."""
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
    return _stats(dist, threshold)


def box_planes(p: np.ndarray, rng: np.random.Generator, threshold: float) -> tuple[ModelStats, int, float]:
    """Sequential planes on (M, 3) points: (stats of all their inliers, planes found, largest |cos| between
    normals)."""
    remaining = np.ones(p.shape[0], bool)
    normals: list[np.ndarray] = []
    sq: list[np.ndarray] = []
    for _ in range(3):
        if remaining.sum() < max(10, 0.1 * p.shape[0]):
            break
        sub = p[remaining]
        normal, offset, inl = ransac_plane(sub, rng, threshold)
        if inl.sum() < 0.1 * p.shape[0]:
            break
        normals.append(normal)
        sq.append((sub[inl] @ normal - offset) ** 2)
        idx = np.flatnonzero(remaining)
        remaining[idx[inl]] = False
    cos = max((abs(float(a @ b)) for i, a in enumerate(normals) for b in normals[i + 1 :]), default=1.0)
    covered = int(sum(x.size for x in sq))
    rms = float(np.sqrt(np.concatenate(sq).mean())) if covered else float(threshold)
    return ModelStats(covered / p.shape[0], rms), len(normals), cos


def classify(
    p: np.ndarray,
    cylinder: ModelStats | None,
    rng: np.random.Generator,
    threshold: float,
    min_inlier_ratio: float,
    max_residual: float,
    margin: float,
    box_share: float,
) -> tuple[ShapeKind, str]:
    """Decide the shape of (M, 3) sample points, given the cylinder fit's stats (None: no cylinder found)."""
    plane = plane_stats(p, rng, threshold)
    sphere = sphere_stats(p, threshold)
    cyl_text = cylinder.text("cylinder") if cylinder is not None else "cylinder: no valid hypothesis"
    summary = f"{cyl_text}; {plane.text('plane')}; {sphere.text('sphere')}"

    def good(s: ModelStats) -> bool:
        return s.inlier_ratio >= min_inlier_ratio and s.rms <= max_residual

    def box() -> tuple[bool, ModelStats, str]:
        stats, count, cos = box_planes(p, rng, threshold)
        fit = stats.text("box").removeprefix("box: ")
        text = f"{count} planes, {fit}, largest |cos| between normals {cos:.2f}"
        return count >= 2 and cos < 0.26 and stats.inlier_ratio >= box_share, stats, text

    if cylinder is not None and good(cylinder):
        for kind, s in ((ShapeKind.PLANE, plane), (ShapeKind.SPHERE, sphere)):
            if s.inlier_ratio >= cylinder.inlier_ratio - 0.02 and s.rms <= margin * cylinder.rms:
                return kind, f"a {kind.value} explains the points as well as the cylinder: {summary}"
        if plane.inlier_ratio >= 0.2 and plane.rms <= margin * cylinder.rms:  # flat faces: try a box
            is_box, bs, box_text = box()  # a box has more parameters: it must do clearly better
            if is_box and bs.inlier_ratio >= cylinder.inlier_ratio - 0.02 and 1.1 * bs.rms <= cylinder.rms:
                return ShapeKind.BOX, f"faces of a box explain the points better ({box_text}): {summary}"
        return ShapeKind.CYLINDER, summary
    if good(plane):
        return ShapeKind.PLANE, f"the points are one plane: {summary}"
    if good(sphere):
        return ShapeKind.SPHERE, f"the points are a sphere: {summary}"
    is_box, _, box_text = box()
    if is_box:
        return ShapeKind.BOX, f"the points are faces of a box ({box_text}): {summary}"
    why = []
    if cylinder is not None:
        if cylinder.inlier_ratio < min_inlier_ratio:
            why.append(f"cylinder inliers {100 * cylinder.inlier_ratio:.0f}% < {100 * min_inlier_ratio:.0f}%")
        if cylinder.rms > max_residual:
            why.append(f"cylinder RMS {1000 * cylinder.rms:.1f} mm > {1000 * max_residual:.1f} mm")
    return ShapeKind.UNKNOWN, f"no model fits ({', '.join(why) or 'no cylinder'}; {box_text}): {summary}"
