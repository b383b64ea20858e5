"""The radius a cylinder shows its cameras across their lines of sight: its silhouette.

A camera measures where each pixel's ray points far better than how far it goes. Seen from outside, a
cylinder's points lie across each line of sight (along axis x ray) within its radius of the axis, and the
pixels sample that width evenly, so their lateral coordinates are close to uniform on [-r, r] whatever the
depth noise: r = sqrt(3) x their standard deviation. The deviation is taken about each camera's own mean, so
an axis shifted sideways does not change it; only the axis direction matters.

What it misses: grazing rays that the sensor drops thin out the edges (the estimate runs a few percent short:
about 8 % on the simulator's fast camera at 4 m); a stereo matcher's fattened edges widen it; a pipe hidden
along one side by something in front shows a narrower silhouette, off-centre about the axis. So it is a check
on the depth fit, used when the two disagree by far more than either's error and the silhouette is centred on
the fitted axis (see :func:`services.planner.fit.fit_detailed`); for a stereo matcher's points (their baseline
known) beyond the range where its depth relief is surer than its outline, it is the radius whenever it is
centred (:func:`services.planner.fit.outline_first`); and, in perception, to refuse an object
wider than any the priors allow (:mod:`services.perception.objects`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

_MIN_POINTS = 30  # per camera
_OUTSIDE = 3.0  # a camera counts when its distance from the axis is at least this many radii


CENTRED_OFFSET = 0.25  # a silhouette centred further than this share of its radius from the axis is not whole


@dataclass(frozen=True)
class Silhouette:
    radius: float  # [m] sqrt(3) x the lateral standard deviation, pooled over the cameras
    offset: float  # [m] mean lateral coordinate from the given axis, pooled: ~0 for a whole silhouette

    @property
    def whole(self) -> bool:
        """Centred on the axis it was measured about (a partly hidden object's is off-centre): its radius holds."""
        return self.offset <= CENTRED_OFFSET * self.radius

    def agrees(self, radius: float, tolerance: float) -> bool:
        """Whether a depth fit's ``radius`` [m] is this one within ``tolerance`` of it plus AGREEMENT_SLACK."""
        return abs(radius - self.radius) <= tolerance * self.radius + AGREEMENT_SLACK


AGREEMENT_SLACK = 0.002  # [m] added to a silhouette's tolerance when a depth fit is compared with it


_FEW_VIEWS = 8  # up to this many cameras their rows are found by comparison, not by sorting every row


def camera_views(o: np.ndarray, decimals: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """The distinct ray origins of (N, 3) ``o`` rounded to ``decimals`` (the millimetre), (V, 3) in
    lexicographic order, and which of them each row is, (N,). A few cameras (the usual case: one, or two
    vehicles fused) are found one at a time, each by one comparison over the rows left, without sorting them."""
    n = o.shape[0]
    if n and bool((o == o[0]).all()):
        return np.round(o[:1], decimals), np.zeros(n, dtype=np.int64)
    r = np.round(o, decimals)
    which = np.full(n, -1, dtype=np.int64)
    found: list[np.ndarray] = []
    left = np.arange(n)
    while left.size and len(found) < _FEW_VIEWS:
        same = (r[left] == r[left[0]]).all(axis=1)
        which[left[same]] = len(found)
        found.append(r[left[0]])
        left = left[~same]
    if left.size:  # many cameras: sort them all
        views, inverse = np.unique(r, axis=0, return_inverse=True)
        return views, inverse.reshape(-1)
    V = np.array(found).reshape(-1, 3)
    order = np.lexsort(V.T[::-1])  # the first column decides first, as np.unique orders rows
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return V[order], rank[which]


def lateral_coordinates(c: np.ndarray, d: np.ndarray, p: np.ndarray, o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) signed distances of points ``p`` from the axis point ``c`` across their lines of sight from ``o``
    (along d x ray), and (N,) |d x ray| (~0 for a ray along the axis)."""
    w = np.cross(d, p - o)
    norm = np.linalg.norm(w, axis=1)
    return np.einsum("ij,ij->i", p - c, w) / np.maximum(norm, 1e-12), norm


def silhouette(c: np.ndarray, d: np.ndarray, r: float, p: np.ndarray, o: np.ndarray) -> Silhouette | None:
    """What (N, 3) points ``p`` seen from ray origins ``o`` (N, 3) show across their lines of sight about the
    axis (c, d) of a cylinder of radius about ``r``; None when no camera sees at least 30 points from outside it
    (a camera in a bore sees no silhouette)."""
    if p.shape[0] < _MIN_POINTS:
        return None
    views, which = camera_views(o)
    lateral, norm = lateral_coordinates(c, d, p, o)
    spread = shift = 0.0
    count = 0
    for k, view in enumerate(views):
        mine = (which == k) & (norm > 1e-9)
        q = view - c
        if mine.sum() < _MIN_POINTS or np.linalg.norm(q - (q @ d) * d) < _OUTSIDE * r:
            continue
        s = lateral[mine]
        spread += float(np.sum((s - s.mean()) ** 2))
        shift += float(s.sum())
        count += s.size
    if count == 0:
        return None
    return Silhouette(float(np.sqrt(3.0 * spread / count)), abs(shift) / count)


_PIXEL_RAYS = 2000  # rays per camera whose nearest neighbours measure its pixel angle


def pixel_angles(p: np.ndarray, o: np.ndarray, ray_step: float = 1.0) -> np.ndarray:
    """(N,) the angle between neighbouring pixels' rays [rad] of the camera that saw each of (N, 3) points from
    (N, 3) origins ``o``, read off the rays themselves: an image's rays sit on a grid whatever the surface's
    slant, so the median angle from a ray to its nearest neighbour among its camera's rays is one pixel
    (through holes in the depth too: most rays keep an adjacent one). Measured on one patch per camera, the
    ``_PIXEL_RAYS`` rays nearest its mean ray (every ray in the patch keeps its neighbours, unlike a random
    subset's). 0 for a camera with fewer than 3 rays. ``ray_step``: the points are every ray_step-th pixel of
    their images (a thinned cloud), so the angle between neighbouring rays is divided by it."""
    views, which = camera_views(o)
    out = np.zeros(p.shape[0])
    for k in range(views.shape[0]):
        idx = np.flatnonzero(which == k)
        if idx.size < 3:
            continue
        v = p[idx] - o[idx]
        u = v / np.maximum(np.linalg.norm(v, axis=1), 1e-12)[:, None]
        if u.shape[0] > _PIXEL_RAYS:
            mean = u.mean(axis=0)
            u = u[np.argpartition(-(u @ mean), _PIXEL_RAYS - 1)[:_PIXEL_RAYS]]
        dist, _ = cKDTree(u).query(u, k=2)
        out[idx] = float(np.median(dist[:, 1])) / ray_step
    return out
